"""The bundled case library (assets/cases): complete, valid, within budget, reachable, and re-makeable."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.cli import main
from planner3d.io.case import load_case
from planner3d.simulate.library import (
    GYRO_OFFSET_MM,
    TRAINEE_SUFFIX,
    library_dir,
    library_plan,
    list_cases,
    make_scene,
)
from planner3d.simulate.theatre import calibration_shots, draw_session, pointing_pose, targeting

LIBRARY = library_dir()
PLAN = {p.name: p for p in library_plan()}


@pytest.fixture(scope="module")
def summaries():
    return {
        c.name: c for c in list_cases(LIBRARY, validate=True) if c.scene != "real"
    }  # real-wrist-*: tests/io/test_real_cases.py


def test_library_holds_the_thesis_campaign_and_trainee_copies(summaries) -> None:
    assert set(summaries) == set(PLAN) | {name + TRAINEE_SUFFIX for name in PLAN}
    rep1 = [n for n in PLAN if n.startswith("rep1-")]
    assert len(rep1) == 3 and all(summaries[n].calibration_from is None for n in rep1)  # three full runs
    rep2 = [n for n in PLAN if n.startswith("rep2-")]
    assert len(rep2) == 5 and sum(summaries[n].calibration_from == "rep2-pos1" for n in rep2) == 4
    assert {n for n in PLAN if n.startswith("accuracy-")} == {
        "accuracy-7mm",
        "accuracy-5mm",
        "accuracy-4mm",
        "accuracy-3mm",
    }
    assert {summaries[n].scene for n in PLAN} == {"phantom1", "phantom2", "porcine"}
    for name in PLAN:
        assert summaries[name].has_selections and summaries[name].has_ground_truth
        trainee = summaries[name + TRAINEE_SUFFIX]
        assert not trainee.has_selections and trainee.has_ground_truth and trainee.calibration_from is not None


def test_library_fits_its_size_budget() -> None:
    files = [p for p in LIBRARY.rglob("*") if p.is_file() and not p.relative_to(LIBRARY).parts[0].startswith("real-")]
    total = sum(p.stat().st_size for p in files)
    assert total < 20e6, f"{total / 1e6:.1f} MB"
    assert all(p.suffix in (".png", ".json", ".csv", ".md") for p in files)


def test_scene_records_match_the_plan() -> None:
    for name, planned in PLAN.items():
        truth = load_case(LIBRARY / name, check_images=False).ground_truth
        phantom = truth.scene["phantom"]
        if planned.kind == "phantom1":
            assert phantom["washer_inner_mm"] == planned.washer_mm
            border = np.hypot(*phantom["centre_bed_mm"][:2])
            assert border > 60 if name in ("rep2-pos2", "rep2-pos3", "rep2-pos4", "rep2-pos5") else border < 1
        if planned.kind == "phantom2":
            assert phantom["calyx"] == planned.calyx


def test_every_target_is_reachable_and_the_wrist_in_view() -> None:
    arm = load_arm()
    lo, hi = arm.joint_limits_deg.T
    for name in PLAN:
        case = load_case(LIBRARY / name, check_images=False)
        truth = case.ground_truth
        assert np.all((truth.joint_angles_deg >= lo) & (truth.joint_angles_deg <= hi))
        entry, target = truth.entry_world_mm, truth.target_world_mm
        u = (target - entry) / np.linalg.norm(target - entry)
        T_base_world = np.linalg.inv(truth.T_world_base)
        gyro = T_base_world[:3, :3] @ (entry - case.gyro_offset_mm * u) + T_base_world[:3, 3]
        theta = pointing_pose(arm, gyro, T_base_world[:3, :3] @ u)
        assert theta is not None, name
        T = forward_kinematics(arm, theta)
        np.testing.assert_allclose(T[:3, 3], gyro, atol=1e-3)
        for vt in truth.views.values():
            r = np.hypot(*(np.vstack([vt.marker_centres_px, vt.entry_px, vt.target_px]) - [639.5, 511.5]).T)
            assert np.all(r < 480), name


def test_cli_lists_the_library(capsys) -> None:
    assert main(["cases", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert {c["name"] for c in listed} >= set(PLAN)
    assert main(["cases"]) == 0
    assert "rep1-run1" in capsys.readouterr().out


def test_library_is_remade_from_its_seed() -> None:
    """Re-render the first case from the plan: the same truth and (up to rounding on another CPU) the same pixels."""
    planned = PLAN["rep1-run1"]
    session = draw_session(planned.session_seed)
    shots = calibration_shots(session)
    target = targeting(session, make_scene(planned.kind, session), planned.index, GYRO_OFFSET_MM[planned.kind])
    bundled = load_case(LIBRARY / planned.name)
    np.testing.assert_allclose(target.theta_true_deg, bundled.ground_truth.joint_angles_deg, atol=1e-9)
    for view in ("0deg", "20deg"):
        for made, kind in ((shots[view].image, "calibration"), (target.shots[view].image, "target")):
            diff = np.abs(made.astype(int) - bundled.load_image(view, kind))
            assert diff.max() <= 1 and diff.mean() < 1e-3, (view, kind)


def test_expert_picks_triangulate_onto_the_truth() -> None:
    """OpenCV triangulation of the recorded picks through the true P and undistortion: about 1 px of clicks
    gives well under a millimetre; through the calibration images' P the re-positioning error shows."""
    import cv2

    from planner3d.simulate.intensifier import IntensifierField

    true_errors, calibration_errors = [], []
    for name in PLAN:
        case = load_case(LIBRARY / name, check_images=False)
        truth = case.ground_truth
        for key, world in (("entry", truth.entry_world_mm), ("target", truth.target_world_mm)):
            ideal = []
            for view in ("0deg", "20deg"):
                vt = truth.views[view]
                field = IntensifierField.from_json(dict(vt.target_distortion))
                ideal.append(field.undistort(np.array(getattr(case.selections[view], key), dtype=float)))
            for Ps, errors in (("target_P", true_errors), ("calibration_P", calibration_errors)):
                P0, P1 = (getattr(truth.views[v], Ps) for v in ("0deg", "20deg"))
                X = cv2.triangulatePoints(P0, P1, ideal[0].reshape(2, 1), ideal[1].reshape(2, 1))
                errors.append(np.linalg.norm(X[:3, 0] / X[3, 0] - world))
    assert np.median(true_errors) < 0.6 and max(true_errors) < 2.0
    assert np.median(calibration_errors) > np.median(true_errors)  # re-positioning adds error
    assert np.median(calibration_errors) < 4.0  # "a fraction of a degree, about a millimetre"


def test_the_verified_case_and_its_trainee_carry_a_verification_pair_true_to_the_simulator(bundled_calibration):
    """The verify pair's LCD reading lies on the read-out grid within half a count of the true angles
    as set, and the verification's predicted miss (entry and target re-picked in the verify pair)
    agrees with the simulator's true miss of the arm as set (ground truth: base pose and angles)."""
    from planner3d.arm.readout_mapping import joint_step_deg
    from planner3d.simulate.library import VERIFIED_CASE
    from planner3d.targeting.miss import miss_distance, set_needle_line
    from planner3d.workflow.case_plan import plan_case
    from planner3d.workflow.verify import parse_verify, verify_case

    expert, trainee = (load_case(LIBRARY / n) for n in (VERIFIED_CASE, VERIFIED_CASE + TRAINEE_SUFFIX))
    assert trainee.selections is None and trainee.calibration_from == VERIFIED_CASE
    block = parse_verify(expert)
    assert parse_verify(trainee) == block and block.has_entry_target
    for case in (expert, trainee):
        assert all((case.folder / path).is_file() for path in block.images.values())
    truth = expert.ground_truth
    read, true = np.array(block.joint_angles_deg), np.array(block.true_joint_angles_deg)
    assert np.all(np.abs(read - true) <= 0.5 * np.array(joint_step_deg(10)) + 1e-4)
    calibration = bundled_calibration(expert)
    plan = plan_case(expert, calibration)
    verification = verify_case(expert, calibration, plan, block=block)
    true_line = set_needle_line(load_arm(expert.arm_path()), truth.T_world_base, true)
    true_target_miss = float(miss_distance(true_line, truth.target_world_mm))
    assert abs(verification.miss_target_repicked_mm - true_target_miss) < 0.6, (
        verification.miss_target_repicked_mm,
        true_target_miss,
    )
