"""The read-out's own spread of the miss (``arm.readout_spread``) against the physical process it stands for.

Oracle: the theatre simulated step by step in the world frame (a base somewhere on the bed, the
true imaging angles anywhere within the read counts, the wrist seen exactly, the base estimated
through the readings, the planned readings set anywhere within their counts), not the formula.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_mapping import joint_step_deg
from planner3d.arm.readout_setting import line_misses, readout_aware_setting
from planner3d.arm.readout_spread import readout_spread
from planner3d.geometry.transforms import invert_rigid, matrix_from_rotvec, transform_from, transform_points


@pytest.mark.parametrize("bits", [10, 12])
def test_the_spread_is_the_theatres_miss_with_perfect_vision(bits):
    arm = load_arm()
    rng = np.random.default_rng(11)
    step = np.asarray(joint_step_deg(bits))
    T_world_base = transform_from(matrix_from_rotvec([0.01, -0.02, 0.6]), [-420.0, 35.0, -60.0])
    aimed = forward_kinematics(arm, np.array([42.0, 18.0, -58.0, 12.0, 27.0]))  # a pose pointing at the target
    entry_world, target_world = transform_points(T_world_base, aimed[:3, 3] - np.outer([40.0, 85.0], aimed[:3, 0]))
    reading = (
        step * np.round(np.array([40.0, 20.0, -60.0, 10.0, 30.0]) / step) + 0.3 * step
    )  # an LCD grid with its zero offsets
    # what the images show (perfectly): the wrist and the two points, world frame
    T_world_wrist = T_world_base @ forward_kinematics(arm, reading + rng.uniform(-0.5, 0.5, 5) * step)
    # the planner: the base through the readings, the points in that frame, the readings to set
    T_base_world_est = forward_kinematics(arm, reading) @ invert_rigid(T_world_wrist)
    entry_b, target_b = transform_points(T_base_world_est, np.array([entry_world, target_world]))
    setting = readout_aware_setting(arm, entry_b, target_b, 40.0, reading, step)
    spread = readout_spread(arm, reading, setting.theta_deg, step, entry_b, target_b)
    # the theatre behind that one observation: any true imaging angles within the read counts (so
    # a base where the wrist is seen), any hand setting the readings
    misses = []
    for _ in range(3000):
        imaging = reading + rng.uniform(-0.5, 0.5, 5) * step
        T_world_base_true = T_world_wrist @ invert_rigid(forward_kinematics(arm, imaging))
        T_set = T_world_base_true @ forward_kinematics(arm, setting.theta_deg + rng.uniform(-0.5, 0.5, 5) * step)
        miss, _ = line_misses(T_set[None, :3, 3], -T_set[None, :3, 0], np.array([target_world]))
        misses.append(miss[0, 0])
    assert spread.target_median_mm == pytest.approx(np.median(misses), rel=0.12)
    assert spread.target_p95_mm == pytest.approx(np.percentile(misses, 95), rel=0.12)
    assert 0 < spread.target_median_mm < spread.target_p95_mm


def test_a_finer_read_out_leaves_proportionally_less():
    arm = load_arm()
    reading = np.array([30.0, 25.0, -55.0, 5.0, 20.0])
    T = forward_kinematics(arm, reading + 1.0)
    entry, target = T[:3, 3] - np.outer(
        [40.0, 85.0], T[:3, 0]
    )  # on the line the readings set, at their counts' centres
    coarse = readout_spread(arm, reading, reading + 1.0, np.asarray(joint_step_deg(10)), entry, target)
    fine = readout_spread(arm, reading, reading + 1.0, np.asarray(joint_step_deg(12)), entry, target)
    assert fine.target_median_mm == pytest.approx(coarse.target_median_mm / 4, rel=0.1)
