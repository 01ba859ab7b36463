"""Read-out error propagation: the Jacobian against finite differences, the figures against Monte Carlo on exact FK."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from planner3d.arm.description import load_arm
from planner3d.arm.error_propagation import jacobians, readout_error
from planner3d.arm.kinematics import forward_kinematics, gyro_centre, needle_direction
from planner3d.arm.readout_mapping import load_readout_mapping


@pytest.fixture(scope="module")
def arm():
    return load_arm()


def test_jacobian_matches_finite_differences(arm):
    rng = np.random.default_rng(21)
    lo, hi = arm.joint_limits_deg.T
    h = 1e-6  # degrees
    for theta in rng.uniform(lo, hi, size=(20, 5)):
        J_pos, J_dir = jacobians(arm, theta)
        plus = forward_kinematics(arm, theta + h * np.eye(5))
        minus = forward_kinematics(arm, theta - h * np.eye(5))
        fd_pos = (gyro_centre(plus) - gyro_centre(minus)).T / np.radians(2 * h)
        fd_dir = (needle_direction(plus) - needle_direction(minus)).T / np.radians(2 * h)
        np.testing.assert_allclose(J_pos, fd_pos, atol=1e-4)  # mm/rad
        np.testing.assert_allclose(J_dir, fd_dir, atol=1e-7)
    assert jacobians(arm, np.zeros((4, 3, 5)))[0].shape == (4, 3, 3, 5)


@pytest.mark.parametrize("depth_mm", [0.0, 100.0])
def test_worst_and_rms_match_monte_carlo_on_exact_fk(arm, depth_mm):
    theta = np.array([15.0, 30.0, -80.0, 20.0, 25.0])
    steps = dataclasses.replace(load_readout_mapping(), adc_bits=10).step_deg  # 0.26° / 0.35° (thesis 7.4.4)
    err = readout_error(arm, theta, steps, depth_mm=depth_mm)

    def point_and_dir(t):
        T = forward_kinematics(arm, t)
        return gyro_centre(T) + depth_mm * needle_direction(T), needle_direction(T)

    p0, n0 = point_and_dir(theta)
    corners = theta + np.array(list(itertools.product((-0.5, 0.5), repeat=5))) * steps
    pc, nc = point_and_dir(corners)
    assert np.linalg.norm(pc - p0, axis=1).max() == pytest.approx(err.worst_position_mm, rel=1e-3)
    worst_dir = np.degrees(np.arccos(np.clip(nc @ n0, -1, 1))).max()
    assert worst_dir == pytest.approx(err.worst_direction_deg, rel=1e-3)
    rng = np.random.default_rng(22)
    samples = theta + rng.uniform(-0.5, 0.5, size=(40_000, 5)) * steps
    ps, ns = point_and_dir(samples)
    assert np.sqrt(np.mean(np.sum((ps - p0) ** 2, axis=1))) == pytest.approx(err.rms_position_mm, rel=0.02)
    rms_dir = np.sqrt(np.mean(np.arctan2(np.linalg.norm(np.cross(ns, n0), axis=1), ns @ n0) ** 2))
    assert np.degrees(rms_dir) == pytest.approx(err.rms_direction_deg, rel=0.02)
    assert np.linalg.norm(ps - p0, axis=1).max() <= err.worst_position_mm * (1 + 1e-3)


def test_thesis_b11_joint3_estimate(arm):
    # thesis B.1.1: an error dθ in joint 3 moves the gyro-centre by l3·dθ
    steps = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    err = readout_error(arm, np.zeros(5), steps)
    assert 2 * err.per_joint_position_mm[2] == pytest.approx(112.0 * np.radians(1.0), rel=1e-12)
    assert err.per_joint_position_mm[[0, 1, 3, 4]].max() == 0.0
