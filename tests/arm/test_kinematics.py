"""Forward kinematics: the README's reference pose and an independent oracle (pytransform3d)."""

from __future__ import annotations

import numpy as np
import pytest
from pytransform3d import rotations as pr
from pytransform3d import transformations as pt

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import dh_transform, forward_kinematics, frame_poses, gyro_centre, needle_direction
from planner3d.errors import PlannerError


@pytest.fixture(scope="module")
def arm():
    return load_arm()


def test_zero_pose_matches_hardware_readme(arm):
    # README: at θ = 0 the gyro-centre is at (410, 0, 151) mm and the needle points straight down.
    T = forward_kinematics(arm, np.zeros(5))
    np.testing.assert_allclose(gyro_centre(T), [410.0, 0.0, 151.0], atol=1e-9)
    np.testing.assert_allclose(needle_direction(T), [0.0, 0.0, -1.0], atol=1e-12)


def test_theta1_swings_about_base_z(arm):
    T = forward_kinematics(arm, [90.0, 0, 0, 0, 0])
    np.testing.assert_allclose(gyro_centre(T), [0.0, 410.0, 151.0], atol=1e-9)


def _oracle_T_base_wrist(arm, theta_deg):
    """T_0_5 composed from pytransform3d primitives: Rot_z(θ) Trans_z(d) Trans_x(a) Rot_x(α)."""
    T = np.eye(4)
    for th, off, d, a, al in zip(theta_deg, arm.theta_offset_deg, arm.d_mm, arm.a_mm, arm.alpha_deg):
        rz = pt.transform_from(pr.active_matrix_from_angle(2, np.radians(th + off)), [0, 0, 0])
        tz = pt.transform_from(np.eye(3), [0, 0, d])
        tx = pt.transform_from(np.eye(3), [a, 0, 0])
        rx = pt.transform_from(pr.active_matrix_from_angle(0, np.radians(al)), [0, 0, 0])
        T = pt.concat(pt.concat(pt.concat(pt.concat(rx, tx), tz), rz), T)  # concat(A2B, B2C) = B2C·A2B
    return T


def test_fk_matches_pytransform3d_composition(arm):
    rng = np.random.default_rng(1)
    lo, hi = arm.joint_limits_deg.T
    thetas = rng.uniform(lo, hi, size=(200, 5))
    batch = forward_kinematics(arm, thetas)
    for theta, T in zip(thetas, batch):
        np.testing.assert_allclose(T, _oracle_T_base_wrist(arm, theta), atol=1e-9)


def test_frame_poses_shape_and_chain(arm):
    thetas = np.random.default_rng(2).uniform(-40, 40, size=(3, 4, 5))
    poses = frame_poses(arm, thetas)
    assert poses.shape == (3, 4, 6, 4, 4)
    np.testing.assert_allclose(poses[..., 0, :, :], np.broadcast_to(np.eye(4), (3, 4, 4, 4)))
    np.testing.assert_allclose(poses[..., 5, :, :], forward_kinematics(arm, thetas))


def test_dh_transform_is_rigid():
    T = dh_transform(np.linspace(-3, 3, 7), 12.0, 34.0, 0.7)
    R = T[..., :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)


def test_bad_angle_shape_is_reported(arm):
    with pytest.raises(PlannerError, match=r"shape \(\.\.\., 5\)"):
        forward_kinematics(arm, np.zeros(4))
