"""The read-out-aware arm setting: LCD readings whose needle line passes closest (arm.readout_setting)."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_setting import readout_aware_setting, rounded_setting
from planner3d.errors import PlannerError

STEP_10BIT = np.array([270 / 1023] * 3 + [360 / 1023] * 2)


def requests(count: int, seed: int = 7):
    """Reachable needle requests from joint angles within the limits: (theta, entry, target)."""
    arm = load_arm()
    rng = np.random.default_rng(seed)
    lo, hi = arm.joint_limits_deg[:, 0], arm.joint_limits_deg[:, 1]
    out = []
    while len(out) < count:
        theta = lo + (hi - lo) * rng.uniform(0.2, 0.8, 5)
        T = forward_kinematics(arm, theta)
        gyro, tip = T[:3, 3], -T[:3, 0]
        entry = gyro + 40.0 * tip
        out.append((theta, entry, entry + rng.uniform(30, 90) * tip))
    return arm, out


def _miss(arm, theta, point):
    """Distance of ``point`` from the needle line at ``theta`` (cross-product form)."""
    T = forward_kinematics(arm, theta)
    return float(np.linalg.norm(np.cross(point - T[:3, 3], -T[:3, 0])))


def test_the_setting_is_on_the_grid_within_the_offset_range_and_never_worse_than_rounding():
    arm, cases = requests(20)
    grid = np.array([0.11, -0.07, 0.05, 0.13, -0.02])  # the LCD grid's shift per joint
    for theta, entry, target in cases:
        best = readout_aware_setting(arm, entry, target, 40.0, grid, STEP_10BIT, 10.0)
        plain = rounded_setting(arm, theta, grid, STEP_10BIT, entry, target)
        counts = (best.theta_deg - grid) / STEP_10BIT
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
        assert 29.5 <= best.gyro_offset_mm <= 50.5
        assert best.target_miss_mm == pytest.approx(_miss(arm, best.theta_deg, target), abs=1e-9)
        assert best.entry_miss_mm == pytest.approx(_miss(arm, best.theta_deg, entry), abs=1e-9)
        assert max(best.entry_miss_mm, best.target_miss_mm) <= max(plain.entry_miss_mm, plain.target_miss_mm) + 1e-6


def test_set_by_hand_within_the_counts_the_aware_setting_misses_less_than_rounding():
    """The surgeon's hand stops anywhere within each count (uniform): over many requests and
    settings, the read-out-aware readings give a smaller target miss than plain rounding."""
    arm, cases = requests(30, seed=11)
    rng = np.random.default_rng(3)
    grid = np.zeros(5)
    aware, plain = [], []
    for theta, entry, target in cases:
        best = readout_aware_setting(arm, entry, target, 40.0, grid, STEP_10BIT, 10.0)
        rounded = rounded_setting(arm, theta, grid, STEP_10BIT, entry, target)
        for readings, out in ((best.theta_deg, aware), (rounded.theta_deg, plain)):
            for _ in range(20):
                out.append(_miss(arm, readings + rng.uniform(-0.5, 0.5, 5) * STEP_10BIT, target))
    assert np.median(aware) < 0.85 * np.median(plain), (np.median(aware), np.median(plain))


def test_a_fine_read_out_reproduces_ik():
    arm, cases = requests(3, seed=5)
    for theta, entry, target in cases:
        best = readout_aware_setting(arm, entry, target, 40.0, np.zeros(5), np.full(5, 1e-6), 0.0)
        np.testing.assert_allclose(best.theta_deg, theta, atol=1e-4)
        assert best.target_miss_mm < 1e-4 and best.gyro_offset_mm == pytest.approx(40.0, abs=1e-4)


def test_unreachable_requests_give_none_and_bad_input_is_refused():
    arm, ((theta, entry, target),) = requests(1)
    far = entry + np.array([2000.0, 0, 0])
    assert readout_aware_setting(arm, far, far + (target - entry), 40.0, np.zeros(5), STEP_10BIT) is None
    with pytest.raises(PlannerError, match="coincide"):
        readout_aware_setting(arm, entry, entry, 40.0, np.zeros(5), STEP_10BIT)
    with pytest.raises(PlannerError, match="steps"):
        readout_aware_setting(arm, entry, target, 40.0, np.zeros(5), np.zeros(5))
