"""Planning simulated cases end to end against the simulator's ground truth (thesis 5, 6.2)."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.detection.wrist_markers import label_wrist_markers
from planner3d.errors import PlannerError
from planner3d.geometry.transforms import invert_rigid, transform_points
from planner3d.io.case import ViewSelection, load_case
from planner3d.workflow.calibrate import calibrate_case
from planner3d.workflow.case_plan import marker_candidates_of, plan_case
from planner3d.workflow.plan import plan_from_picks

SEEDS = (31, 41)


def set_needle_miss(case, theta_deg) -> tuple[float, float]:
    """Distances of the true target and entry from the needle line the arm really makes when set
    to ``theta_deg``: the true base pose (ground truth) and the DH forward kinematics."""
    T = case.ground_truth.T_world_base @ forward_kinematics(load_arm(case.arm_path()), theta_deg)
    origin, direction = T[:3, 3], -T[:3, 0]

    def distance(p):
        v = p - origin
        return float(np.linalg.norm(v - (v @ direction) * direction))

    return distance(case.ground_truth.target_world_mm), distance(case.ground_truth.entry_world_mm)


@pytest.fixture(scope="module", params=SEEDS)
def planned(request, simulated_case):
    case = load_case(simulated_case("phantom1", request.param, washer_mm=8.0))
    calibration = calibrate_case(case)
    return case, calibration, plan_case(case, calibration, snap=False)


def test_the_set_needle_passes_through_both_8_mm_washers(planned):
    """Success as in thesis 7.2: the set needle line within the washers' inner radius (4 mm) at
    both; with the LCD-rounded angles as the surgeon sets them."""
    case, _, plan = planned
    assert plan.reachable, plan.reasons
    miss_target, miss_entry = set_needle_miss(case, plan.joint_angles_display)
    assert miss_target < 2.0 and miss_entry < 2.0  # far inside 4 mm; the accuracy bench has the statistics


def test_the_target_in_the_wrist_frame_matches_the_truth(planned):
    """Whatever the C-arm's re-positioning does to the world frame, the target relative to the
    wrist (what the arm acts on) must be right: compare it with the truth's."""
    case, _, plan = planned
    arm = load_arm(case.arm_path())
    T_world_wrist_true = case.ground_truth.T_world_base @ forward_kinematics(arm, case.ground_truth.joint_angles_deg)
    ours = transform_points(invert_rigid(plan.T_world_wrist), plan.target_world_mm)
    truth = transform_points(invert_rigid(T_world_wrist_true), case.ground_truth.target_world_mm)
    offset = ours - truth  # wrist frame: x along the needle (depth), y and z across it (what makes a miss)
    assert np.linalg.norm(offset[1:]) < 1.0 and abs(offset[0]) < 4.0


def test_thesis_registration_agrees_with_the_rigid_fit(planned):
    """Both register the same triangulated markers (the default, refined registration also moves
    view 2, and so the points, by up to a few mm in depth: it is compared with the truth above)."""
    case, calibration, _ = planned
    thesis = plan_case(case, calibration, snap=False, registration="thesis")
    rigid = plan_case(case, calibration, snap=False, registration="rigid")
    ours = transform_points(invert_rigid(rigid.T_world_wrist), rigid.target_world_mm)
    theirs = transform_points(invert_rigid(thesis.T_world_wrist), thesis.target_world_mm)
    assert np.linalg.norm(ours - theirs) < 3.0


def test_the_plan_is_consistent_with_forward_kinematics(planned):
    case, _, plan = planned
    T = forward_kinematics(load_arm(case.arm_path()), plan.joint_angles_deg)
    np.testing.assert_allclose(T[:3, 3], plan.requested_gyro_centre_base_mm, atol=1e-6)
    np.testing.assert_allclose(-T[:3, 0], plan.requested_needle_direction_base, atol=1e-9)
    assert plan.requested_insertion_depth_mm == pytest.approx(
        case.gyro_offset_mm + np.linalg.norm(plan.target_world_mm - plan.entry_world_mm), rel=1e-6
    )


def test_the_lcd_setting_is_on_the_grid_near_ik_and_described_exactly(planned):
    """The readings to set lie on the LCD grid the imaging angles were read from, near IK's
    angles; the JSON's gyro-centre, direction and depth are those of the arm set exactly to them
    (forward kinematics); the line passes no farther from the points than plain rounding's."""
    case, _, plan = planned
    step, zero = np.asarray(case.joint_step_deg), np.asarray(case.joint_angles_deg)
    counts = (plan.joint_angles_display - zero) / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.all(
        np.abs(plan.joint_angles_display - plan.joint_angles_deg) <= 3.0
    )  # a 10 mm gyro move turns joints ~2°
    data = plan.to_dict()
    T = forward_kinematics(load_arm(case.arm_path()), data["joint_angles_deg"])
    np.testing.assert_allclose(T[:3, 3], data["gyro_centre_base_mm"], atol=1e-6)
    np.testing.assert_allclose(-T[:3, 0], data["needle_direction_base"], atol=1e-9)
    target_base = transform_points(invert_rigid(plan.T_world_base), plan.target_world_mm)
    foot = T[:3, 3] - data["insertion_depth_mm"] * T[:3, 0]
    assert np.linalg.norm(np.cross(target_base - T[:3, 3], -T[:3, 0])) == pytest.approx(
        plan.setting.target_miss_mm, abs=1e-6
    )
    assert np.linalg.norm(foot - target_base) == pytest.approx(plan.setting.target_miss_mm, abs=1e-6)
    assert abs(plan.setting.gyro_offset_mm - case.gyro_offset_mm) <= 10.5
    assert (
        max(plan.setting.entry_miss_mm, plan.setting.target_miss_mm)
        <= max(plan.rounding.entry_miss_mm, plan.rounding.target_miss_mm) + 1e-6
    )


def test_true_imaging_angles_with_the_lcds_reading_keep_the_setting_on_the_lcd_grid(planned):
    """An error budget plans with the true (off-grid) imaging angles: the readings to set must still
    lie on the LCD's grid, fixed by its reading (``lcd_grid_deg``), not on one through the true angles."""
    case, calibration, plan = planned
    step, reading = np.asarray(case.joint_step_deg), np.asarray(case.joint_angles_deg)
    true = np.asarray(case.ground_truth.joint_angles_deg)
    args = (
        calibration.views,
        plan.picks,
        case.load_wrist_markers(),
        true,
        case.gyro_offset_mm,
        step,
        load_arm(case.arm_path()),
    )
    for grid, on in ((reading, reading), (None, true)):
        counts = (plan_from_picks(*args, lcd_grid_deg=grid).joint_angles_display - on) / step
        np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    off = (true - reading) / step
    assert np.max(np.abs(off - np.round(off))) > 0.05  # the true angles are not on the LCD's grid


def test_wrist_markers_are_labelled_automatically(simulated_case):
    case = load_case(simulated_case("phantom1", SEEDS[0], washer_mm=8.0))
    calibration = calibrate_case(case)
    markers = case.load_wrist_markers()
    candidates = {v.name: marker_candidates_of(case, case.load_image(v.name, "target"), markers) for v in case.views}
    labelling = label_wrist_markers(candidates, calibration.views, markers)
    for view, pixels in labelling.pixels.items():
        truth = case.ground_truth.views[view].marker_centres_px
        for i, marker_id in enumerate(markers.ids):
            assert np.linalg.norm(pixels[marker_id] - truth[i]) < 1.5, (view, marker_id)
    assert labelling.rms_mm < 0.5


def test_an_unreachable_target_is_reported_with_reasons(planned):
    case, calibration, _ = planned
    far = replace(case, gyro_offset_mm=900.0)
    plan = plan_case(far, calibration, snap=False)
    assert not plan.reachable
    assert any("far" in reason for reason in plan.reasons)


def test_missing_picks_are_refused(planned):
    case, calibration, _ = planned
    selections = dict(case.selections)
    first = next(iter(selections))
    selections[first] = ViewSelection(
        {k: v for k, v in selections[first].wrist_markers.items() if k != "M3"},
        selections[first].entry,
        selections[first].target,
    )
    with pytest.raises(PlannerError, match="M3"):
        plan_case(case, calibration, selections=selections)


def test_cli_plan_json_contract(simulated_case):
    folder = simulated_case("phantom1", SEEDS[0], washer_mm=8.0)
    run = subprocess.run(
        [sys.executable, "-m", "planner3d", "plan", str(folder), "--json", "--no-snap"], capture_output=True, text=True
    )
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert len(data["joint_angles_deg"]) == 5 and data["reachable"] is True and data["reasons"] == []
    assert len(data["gyro_centre_base_mm"]) == 3
    assert np.linalg.norm(data["needle_direction_base"]) == pytest.approx(1.0)
    assert data["insertion_depth_mm"] > 0


def test_cli_plan_refuses_a_case_without_picks():
    from planner3d.paths import assets_dir

    run = subprocess.run(
        [sys.executable, "-m", "planner3d", "plan", str(assets_dir() / "cases" / "rep1-run1-trainee"), "--json"],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 2 and run.stdout == ""
    assert "no recorded selections" in run.stderr
