"""Verification before insertion on a simulated case: the verify pair's predicted miss against the ground truth."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from planner3d.arm.readout_mapping import nearest_on_grid
from planner3d.bench.surgeon import SET_STREAM, set_arm, verify_shots, write_verify_case
from planner3d.errors import PlannerError
from planner3d.io.case import CASE_FILE, load_case, write_case
from planner3d.simulate.library import GYRO_OFFSET_MM, make_scene
from planner3d.simulate.theatre import calibration_shots, draw_session, make_case, stream, targeting
from planner3d.targeting.miss import miss_distance, set_needle_line
from planner3d.workflow.calibrate import calibrate_case
from planner3d.workflow.case_plan import plan_case
from planner3d.workflow.verify import parse_verify, second_round_advice, verify_case

SEED = 4242
#: |predicted - true| miss allowed, mm, measured over 16 sessions by ``planner3d bench accuracy``
#: (section "Verification before insertion", 10-bit, snap off, commit a17a56a): at the entry and
#: target re-picked in the verify pair median 0.13, max 0.41 mm; at the planned points median 1.2,
#: max 3.0 mm (the verify pair's C-arm re-positioning differs from the target pair's).
PLANNED_TOLERANCE_MM = 3.2
REPICKED_TOLERANCE_MM = 0.5


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    """A simulated 5 mm case, planned (snap off), the arm set by its LCD, the verify pair rendered and written."""
    root = tmp_path_factory.mktemp("verify")
    session = draw_session(SEED)
    scene = make_scene("phantom1", session, washer_mm=5.0)
    target = targeting(session, scene, 0, GYRO_OFFSET_MM["phantom1"])
    case, files = make_case(session, "verify test", calibration_shots(session), target)
    case = write_case(case, root / "planned", files)
    source_json = (root / "planned" / CASE_FILE).read_bytes()
    calibration = calibrate_case(case)
    plan = plan_case(case, calibration, snap=False)
    step = np.asarray(case.joint_step_deg)
    theta_set = set_arm(plan.joint_angles_display, session.readout_zero_deg, step, stream(SEED, SET_STREAM, 0))
    shots, selections = verify_shots(session, target, theta_set)
    reading = nearest_on_grid(theta_set, session.readout_zero_deg, step)
    verify = write_verify_case(case, root / "verify", shots, selections, reading, theta_set)
    verify = load_case(verify.folder)
    result = verify_case(verify, calibration, plan, snap=False)
    true_line = set_needle_line(session.arm, target.T_world_base, theta_set)
    true_miss = miss_distance(true_line, np.array([target.target_world_mm, target.entry_world_mm]))
    return dict(
        root=root,
        case=case,
        verify=verify,
        plan=plan,
        result=result,
        true_line=true_line,
        true_miss=true_miss,
        theta_set=theta_set,
        reading=reading,
        source_json=source_json,
        calibration=calibration,
    )


def test_predicted_miss_agrees_with_the_true_miss(verified):
    r, (true_target, true_entry) = verified["result"], verified["true_miss"]
    assert abs(r.miss_target_mm - true_target) < PLANNED_TOLERANCE_MM
    assert abs(r.miss_entry_mm - true_entry) < PLANNED_TOLERANCE_MM
    assert abs(r.miss_target_repicked_mm - true_target) < REPICKED_TOLERANCE_MM
    assert abs(r.miss_entry_repicked_mm - true_entry) < REPICKED_TOLERANCE_MM
    # the measured line itself: the gyro-centre and the needle direction of the arm as really set
    true_line = verified["true_line"]
    assert (
        np.linalg.norm(r.line.origin_mm - true_line.origin_mm) < 8.0
    )  # the verify pair's re-positioning shifts the world
    assert np.degrees(np.arccos(np.clip(r.line.direction @ true_line.direction, -1, 1))) < 1.0
    assert r.registration_rms_mm < 0.5


def test_second_round_is_a_small_correction_from_the_angles_read(verified):
    r = verified["result"]
    assert r.second_round is not None and r.second_round.reachable
    assert np.all(np.abs(r.correction_deg) < 4.0)
    np.testing.assert_allclose(
        r.correction_deg, r.second_round.joint_angles_display - verified["reading"], atol=1e-4
    )  # the block keeps 4 decimals


def test_the_source_case_is_left_alone_and_the_block_round_trips(verified):
    root = verified["root"]
    assert (root / "planned" / CASE_FILE).read_bytes() == verified["source_json"]
    assert not list(root.glob(".*tmp"))
    block = parse_verify(verified["verify"])
    assert block.images == {"0deg": "verify_0.png", "20deg": "verify_20.png"}
    np.testing.assert_allclose(block.joint_angles_deg, verified["reading"], atol=1e-4)
    np.testing.assert_allclose(block.true_joint_angles_deg, verified["theta_set"], atol=1e-12)
    assert block.has_entry_target
    assert parse_verify(verified["case"]) is None


def _with_block(verified, tmp_path: Path, edit) -> Path:
    folder = tmp_path / "edited"
    shutil.copytree(verified["verify"].folder, folder)
    data = json.loads((folder / CASE_FILE).read_text())
    edit(data["verify"])
    (folder / CASE_FILE).write_text(json.dumps(data))
    return folder


def _drop(key):
    return lambda block: block.pop(key)


@pytest.mark.parametrize(
    ("edit", "field", "reason"),
    [
        (
            lambda b: b["views"]["0deg"].update(target_image="../outside.png"),
            "verify.views.0deg.target_image",
            "leaves the case folder",
        ),
        (lambda b: b["views"]["20deg"].update(target_image="nope.png"), "verify.views.20deg.target_image", "not found"),
        (lambda b: b["views"].pop("20deg"), "verify.views", "no verify image for view '20deg'"),
        (
            lambda b: b.update(joint_angles_deg=[1.0, 2.0, 3.0, 4.0]),
            "verify.joint_angles_deg",
            "must be a list of 5 numbers",
        ),
        (_drop("joint_angles_deg"), "verify.joint_angles_deg", "missing (expected 5 numbers)"),
        (
            lambda b: b["selections"]["0deg"]["wrist_markers"].update(M9=[1.0, 2.0]),
            "verify.selections.0deg.wrist_markers.M9",
            "unknown marker",
        ),
        (
            lambda b: b["selections"]["0deg"]["wrist_markers"].pop("M3"),
            "verify.selections.0deg.wrist_markers",
            "missing M3",
        ),
        (
            lambda b: b["selections"]["20deg"]["wrist_markers"].update(M1=[1.0]),
            "verify.selections.20deg.wrist_markers.M1",
            "pixel [x, y]",
        ),
        (
            lambda b: b["selections"]["0deg"].pop("target"),
            "verify.selections.0deg",
            "both 'entry' and 'target' or neither",
        ),
        (lambda b: b.update(lateral="x"), "verify", "unknown key(s) lateral"),
        (lambda b: b["selections"].update(side={"wrist_markers": {}}), "verify.selections.side", "names no view"),
    ],
)
def test_a_malformed_block_is_refused_with_its_reason(verified, tmp_path, edit, field, reason):
    case = load_case(_with_block(verified, tmp_path, edit))
    with pytest.raises(PlannerError) as info:
        parse_verify(case)
    message = str(info.value)
    assert str(case.folder / CASE_FILE) in message
    assert f"field '{field}'" in message
    assert reason in message


def test_a_block_that_is_not_an_object_and_a_case_without_one_are_refused(verified, tmp_path):
    folder = tmp_path / "not-an-object"
    shutil.copytree(verified["verify"].folder, folder)
    data = json.loads((folder / CASE_FILE).read_text())
    data["verify"] = ["verify_0.png"]
    (folder / CASE_FILE).write_text(json.dumps(data))
    with pytest.raises(PlannerError, match="field 'verify': must be an object"):
        parse_verify(load_case(folder))
    with pytest.raises(PlannerError, match="field 'verify': missing"):
        verify_case(verified["case"], verified["calibration"], verified["plan"])


def test_a_marker_click_far_from_any_marker_is_refused(verified, tmp_path):
    folder = _with_block(verified, tmp_path, lambda b: b["selections"]["0deg"]["wrist_markers"].update(M2=[5.0, 5.0]))
    with pytest.raises(PlannerError, match="no wrist-marker blob within reach of the M2 click"):
        verify_case(load_case(folder), verified["calibration"], verified["plan"], snap=False)


def test_plan_command_prints_the_verification_next_to_the_contract(verified, capsys):
    from planner3d.cli import main

    assert main(["plan", str(verified["verify"].folder), "--json", "--no-snap"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in (
        "joint_angles_deg",
        "reachable",
        "reasons",
        "gyro_centre_base_mm",
        "needle_direction_base",
        "insertion_depth_mm",
    ):
        assert key in data
    np.testing.assert_allclose(data["joint_angles_deg"], verified["plan"].joint_angles_display, atol=1e-9)
    assert data["verify"]["miss_target_mm"] == pytest.approx(verified["result"].miss_target_mm, abs=1e-9)
    assert len(data["verify"]["correction_deg"]) == 5
    assert main(["plan", str(verified["verify"].folder), "--no-snap"]) == 0
    text = capsys.readouterr().out
    assert "predicted miss at the target" in text and "a second targeting round would set" in text


def test_a_second_round_is_advised_when_the_arm_was_set_wrong_and_it_then_helps(verified, tmp_path):
    """A joint set four counts off (a slip of the hand): the verification must see the miss, advise
    the second round and that round must bring the needle back (the true arm is the oracle)."""
    r = verified["result"]
    assert second_round_advice(r)[1]  # a reason either way
    session = draw_session(SEED)
    target = targeting(session, make_scene("phantom1", session, washer_mm=5.0), 0, GYRO_OFFSET_MM["phantom1"])
    step = np.asarray(verified["case"].joint_step_deg)
    slipped = verified["theta_set"] + np.array([4.0, 0.0, 0.0, 0.0, 0.0]) * step
    shots, selections = verify_shots(session, target, slipped)
    reading = nearest_on_grid(slipped, session.readout_zero_deg, step)
    case = load_case(
        write_verify_case(verified["case"], tmp_path / "slipped", shots, selections, reading, slipped).folder
    )
    result = verify_case(case, verified["calibration"], verified["plan"], snap=False)
    first = miss_distance(
        set_needle_line(session.arm, target.T_world_base, slipped), np.array([target.target_world_mm])
    )[0]
    advised, why = second_round_advice(result)
    assert first > 2.0 and advised, (first, why)
    second = set_arm(
        result.second_round.joint_angles_display, session.readout_zero_deg, step, stream(SEED, SET_STREAM, 1)
    )
    after = miss_distance(
        set_needle_line(session.arm, target.T_world_base, second), np.array([target.target_world_mm])
    )[0]
    assert after < 0.5 * first, (first, after)
