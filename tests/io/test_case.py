"""Recorded cases: a valid case round-trips; every malformed case is refused with its own reason."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from planner3d.arm.readout_mapping import joint_step_deg
from planner3d.errors import PlannerError
from planner3d.io.case import (
    DEFAULT_JOINT_STEP_DEG,
    CArmNominal,
    CaseError,
    CaseView,
    GroundTruth,
    RecordedCase,
    ViewSelection,
    ViewTruth,
    case_files,
    load_case,
    trainee_copy,
    write_case,
)

W, H = 64, 48


def _image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (H, W), dtype=np.uint8)


def _case(**changes) -> RecordedCase:
    views = (
        CaseView("0deg", 0.0, 0.0, "cal_0.png", "tgt_0.png"),
        CaseView("20deg", 20.0, 40.0, "cal_20.png", "tgt_20.png"),
    )
    selections = {
        "0deg": ViewSelection({"M1": (10.5, 12.0), "M2": (20.0, 30.25)}, (30.0, 20.0), (31.0, 25.0)),
        "20deg": ViewSelection({"M3": (1.0, 2.0)}, (33.0, 21.0), None),
    }
    truth = GroundTruth(
        np.array([1.0, 2.0, -50.0]),
        np.array([1.5, 2.5, -60.0]),
        joint_angles_deg=np.array([1.0, 2.0, 3.0, 4.0, 5.0]),
        T_world_base=np.eye(4),
        views={
            "0deg": ViewTruth(
                target_P=np.arange(12.0).reshape(3, 4),
                entry_px=np.array([30.1, 19.9]),
                target_distortion={"model": "x", "k": 1.0},
            )
        },
        scene={"kind": "phantom1", "washer_inner_diameter_mm": 8.0},
    )
    case = RecordedCase(
        title="phantom 1, test",
        carm=CArmNominal(1000.0, 610.0, 0.305, (W, H)),
        views=views,
        joint_angles_deg=(12.3, 35.1, -71.8, 4.2, -10.5),
        gyro_offset_mm=40.0,
        selections=selections,
        ground_truth=truth,
        extra={"note": "kept"},
    )
    from dataclasses import replace

    return replace(case, **changes)


def _files(hardware_dir: Path) -> dict:
    return {
        "calibration_object.csv": hardware_dir / "calibration_object.csv",
        "wrist_markers.csv": hardware_dir / "wrist_markers.csv",
        "cal_0.png": _image(0),
        "cal_20.png": _image(1),
        "tgt_0.png": _image(2),
        "tgt_20.png": _image(3),
    }


@pytest.fixture()
def good_case(tmp_path: Path, hardware_dir: Path) -> Path:
    write_case(_case(), tmp_path / "good", _files(hardware_dir))
    return tmp_path / "good"


def test_written_case_reads_back_equal(good_case: Path, hardware_dir: Path) -> None:
    case = load_case(good_case)
    assert case == _case()
    assert case.joint_step_deg == DEFAULT_JOINT_STEP_DEG
    assert np.array_equal(case.load_image("20deg", "target"), _image(3))
    assert case.load_calibration_object().ids[0] == "0"
    assert json.loads((good_case / "case.json").read_text())["note"] == "kept"


def test_unknown_ground_truth_fields_are_kept(good_case: Path, tmp_path: Path) -> None:
    copy = tmp_path / "copy"
    shutil.copytree(good_case, copy)
    _edit(copy, _set("ground_truth.measured_by", "CMM, 2026-03-02"))
    case = load_case(copy)
    assert case.ground_truth.extra == {"measured_by": "CMM, 2026-03-02"}
    assert case.to_json()["ground_truth"]["measured_by"] == "CMM, 2026-03-02"


def test_ground_truth_equality_sees_a_change(good_case: Path) -> None:
    from dataclasses import replace

    case = load_case(good_case)
    moved = replace(case.ground_truth, target_world_mm=case.ground_truth.target_world_mm + [0, 0, 1e-3])
    assert replace(case, ground_truth=moved) != case


def test_write_refuses_to_overwrite_then_overwrites_when_asked(good_case: Path, hardware_dir: Path) -> None:
    with pytest.raises(PlannerError, match="refusing to overwrite"):
        write_case(_case(), good_case, _files(hardware_dir))
    write_case(_case(title="second"), good_case, _files(hardware_dir), overwrite=True)
    assert load_case(good_case).title == "second"
    assert [p.name for p in good_case.parent.iterdir()] == ["good"]  # no temporary leftovers


def test_write_of_an_invalid_case_leaves_nothing(tmp_path: Path, hardware_dir: Path) -> None:
    files = _files(hardware_dir)
    del files["tgt_20.png"]
    with pytest.raises(CaseError, match="tgt_20.png' not found"):
        write_case(_case(), tmp_path / "bad", files)
    assert list(tmp_path.iterdir()) == []


def test_gyro_offset_range_is_optional_and_round_trips(good_case: Path, tmp_path: Path, hardware_dir: Path) -> None:
    assert load_case(good_case).gyro_offset_range_mm is None
    edited = tmp_path / "edited"
    shutil.copytree(good_case, edited)
    _edit(edited, _set("gyro_offset_range_mm", 5.0))
    case = load_case(edited)
    assert case.gyro_offset_range_mm == 5.0
    again = tmp_path / "again"
    write_case(case, again, case_files(case))
    assert load_case(again).gyro_offset_range_mm == 5.0


def test_joint_step_default_is_ten_bit() -> None:
    assert DEFAULT_JOINT_STEP_DEG[0] == pytest.approx(0.264, abs=1e-3)
    assert DEFAULT_JOINT_STEP_DEG[4] == pytest.approx(0.352, abs=1e-3)
    assert joint_step_deg(12)[0] == pytest.approx(270 / 4095)


def _edit(folder: Path, edit) -> None:
    data = json.loads((folder / "case.json").read_text())
    edit(data)
    (folder / "case.json").write_text(json.dumps(data))


def _set(path: str, value):
    def edit(data):
        keys = path.split(".")
        node = data
        for k in keys[:-1]:
            node = node[int(k)] if isinstance(node, list) else node[k]
        if value is _DELETE:
            del node[keys[-1]]
        else:
            node[keys[-1]] = value

    return edit


_DELETE = object()

MALFORMED = {
    "wrong format": (_set("format", "other"), "'format': must be 'planner3d-case'"),
    "future version": (_set("version", 2), "'version': must be 1"),
    "four angles": (_set("joint_angles_deg", [1, 2, 3, 4]), "'joint_angles_deg': must be a list of 5 numbers"),
    "missing angles": (_set("joint_angles_deg", _DELETE), "'joint_angles_deg': missing"),
    "non-numeric angle": (_set("joint_angles_deg", [1, 2, "x", 4, 5]), "'joint_angles_deg': must hold 5 finite"),
    "unknown marker": (
        _set("selections.0deg.wrist_markers.M9", [1, 2]),
        "'selections.0deg.wrist_markers.M9': names no marker",
    ),
    "unknown view in selections": (_set("selections.45deg", {}), "'selections.45deg': names no view"),
    "pick outside image": (
        _set("selections.0deg.entry", [100, 10]),
        "'selections.0deg.entry': pixel (100.0, 10.0) lies outside",
    ),
    "path leaves folder": (_set("views.0.target_image", "../elsewhere.png"), "leaves the case folder"),
    "absolute path": (_set("calibration_object", "/etc/passwd"), "leaves the case folder"),
    "missing image file": (_set("views.1.calibration_image", "nothere.png"), "'views[1].calibration_image': file"),
    "negative sid": (_set("carm.sid_mm", -1), "'carm.sid_mm': must be a number > 0"),
    "one view": (lambda d: d["views"].pop(), "'views': must be a list of at least 2 views"),
    "bad ground truth": (
        _set("ground_truth.target_world_mm", [1, 2]),
        "'ground_truth.target_world_mm': must be a 3 array",
    ),
    "bad P": (_set("ground_truth.views.0deg.target_P", [[1, 2]]), "target_P': must be a 3 x 4 array"),
    "missing gyro offset": (_set("gyro_offset_mm", _DELETE), "'gyro_offset_mm': missing"),
    "negative gyro offset range": (
        _set("gyro_offset_range_mm", -1),
        "'gyro_offset_range_mm': must be a number from 0 to",
    ),
    "huge gyro offset range": (_set("gyro_offset_range_mm", 1e6), "'gyro_offset_range_mm': must be a number from 0 to"),
    "calibration_from not a sibling": (_set("calibration_from", "../x"), "'calibration_from': must name a sibling"),
}


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_malformed_case_is_refused_with_its_reason(name: str, good_case: Path, tmp_path: Path) -> None:
    edit, reason = MALFORMED[name]
    bad = tmp_path / "bad"
    shutil.copytree(good_case, bad)
    _edit(bad, edit)
    with pytest.raises(CaseError) as info:
        load_case(bad)
    assert any(reason in problem for problem in info.value.problems), info.value.problems


def test_file_level_problems_are_reported(good_case: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(good_case, bad)
    (bad / "cal_0.png").write_bytes(b"not a png")
    big = np.zeros((H + 2, W), np.uint8)
    import cv2

    cv2.imwrite(str(bad / "tgt_20.png"), big)
    (bad / "wrist_markers.csv").write_text("id,x_mm\nM1,0\n")
    with pytest.raises(CaseError) as info:
        load_case(bad)
    problems = " | ".join(info.value.problems)
    assert "unreadable image" in problems and "cal_0.png" in problems
    assert f"20deg target image is {W}x{H + 2} px, expected {W}x{H} px" in problems
    assert "'wrist_markers'" in problems and "lacks column" in problems
    assert len(info.value.problems) == 3  # all three reported at once


def test_field_and_file_problems_are_reported_together(good_case: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad"
    shutil.copytree(good_case, bad)
    (bad / "tgt_0.png").unlink()

    def edit(data):
        data["joint_angles_deg"] = [1, 2, 3]
        data["carm"]["pixel_mm"] = "small"
        data["views"][1]["calibration_image"] = "../../outside.png"
        data["selections"]["0deg"]["wrist_markers"]["M7"] = [3, 4]

    _edit(bad, edit)
    with pytest.raises(CaseError) as info:
        load_case(bad)
    problems = " | ".join(info.value.problems)
    for reason in (
        "'joint_angles_deg': must be a list of 5",
        "'carm.pixel_mm': must be a number > 0",
        "leaves the case folder",
        "'views[0].target_image': file",
        "wrist_markers.M7': names no marker",
    ):
        assert reason in problems, problems
    assert len(info.value.problems) == 5


def test_not_a_case(tmp_path: Path) -> None:
    with pytest.raises(CaseError, match="case folder not found"):
        load_case(tmp_path / "none")
    (tmp_path / "x").mkdir()
    with pytest.raises(CaseError, match="case.json: not found"):
        load_case(tmp_path / "x")
    (tmp_path / "x" / "case.json").write_text("{broken")
    with pytest.raises(CaseError, match="not valid JSON"):
        load_case(tmp_path / "x")


def test_trainee_copy_drops_selections_keeps_truth_and_shares_calibration(good_case: Path) -> None:
    copy = trainee_copy(good_case, good_case.parent / "good-trainee")
    expert = load_case(good_case)
    assert copy.selections is None and copy.ground_truth == expert.ground_truth
    assert copy.title == expert.title + " (trainee copy)"
    assert copy.calibration_from == "good"
    assert all(v.calibration_image is None for v in copy.views)
    assert not (good_case.parent / "good-trainee" / "cal_0.png").exists()
    assert np.array_equal(copy.load_image("0deg", "calibration"), expert.load_image("0deg", "calibration"))
    assert np.array_equal(copy.load_image("0deg", "target"), expert.load_image("0deg", "target"))


def test_borrowed_calibration_must_not_carry_its_own(good_case: Path, tmp_path: Path) -> None:
    trainee_copy(good_case, good_case.parent / "t")
    _edit(good_case.parent / "t", _set("views.0.calibration_image", "cal_0.png"))
    with pytest.raises(CaseError, match="must be absent"):
        load_case(good_case.parent / "t")


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


def test_any_corrupted_field_gives_a_case_error_never_a_crash(good_case: Path, tmp_path: Path) -> None:
    """Replace one value anywhere in case.json by junk: loading either succeeds or raises CaseError."""
    original = json.loads((good_case / "case.json").read_text())
    paths = [p for p in _paths(original) if p]
    junk = [None, "x", -1, 0, [], {}, [1, 2], {"a": 1}, True, 1e300, "../x.png"]
    rng = np.random.default_rng(5)
    bad = tmp_path / "bad"
    shutil.copytree(good_case, bad)
    for _ in range(150):
        data = json.loads(json.dumps(original))
        path = paths[rng.integers(len(paths))]
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = junk[rng.integers(len(junk))]
        (bad / "case.json").write_text(json.dumps(data))
        try:
            load_case(bad, check_images=False)
        except CaseError as exc:
            assert exc.problems and all(str(bad) in p for p in exc.problems), (path, exc.problems)


def test_a_case_without_joint_step_takes_one_10_bit_count_of_its_own_arm_file(tmp_path, hardware_dir):
    """The spec: absent ``joint_step_deg`` means 10-bit; the pots' travel is the arm description's."""
    from planner3d.arm.description import prototype_arm_path
    from planner3d.io.case import CASE_FILE

    arm = json.loads(prototype_arm_path().read_text())
    ranges = [300.0, 300.0, 200.0, 340.0, 350.0]
    for joint, span in zip(arm["readout"]["joints"], ranges):
        joint["range_deg"] = span
    files = _files(hardware_dir) | {"arm.json": json.dumps(arm).encode()}
    folder = tmp_path / "own-arm"
    write_case(_case(arm="arm.json"), folder, files)
    data = json.loads((folder / CASE_FILE).read_text())
    data.pop("joint_step_deg", None)
    (folder / CASE_FILE).write_text(json.dumps(data))
    np.testing.assert_allclose(load_case(folder).joint_step_deg, np.array(ranges) / 1023)
    np.testing.assert_allclose(DEFAULT_JOINT_STEP_DEG, [270 / 1023] * 3 + [360 / 1023] * 2)


def test_a_wrist_marker_file_on_one_line_is_refused_by_name(tmp_path) -> None:
    from planner3d.io.marker_files import read_wrist_markers

    path = tmp_path / "wrist_markers.csv"
    path.write_text("id,x_mm,y_mm,z_mm,diameter_mm,line\nM1,0,0,0,8,a\nM2,0,0,10,8,a\nM3,0,0,20,8,b\nM4,0,0,35,8,b\n")
    with pytest.raises(PlannerError, match=r"wrist_markers.csv: the markers M1, M2, M3, M4 are collinear"):
        read_wrist_markers(path)
    path.write_text("id,x_mm,y_mm,z_mm,diameter_mm,line\nM1,0,0,0,8,a\nM2,0,0,10,8,a\nM3,0,5,20,8,b\nM4,8,0,35,8,b\n")
    assert len(read_wrist_markers(path)) == 4


def test_three_wrist_markers_on_one_line_are_refused_by_name(tmp_path) -> None:
    """With one marker missed in an image the other three fix the wrist frame: on one line they
    cannot (this reached ``rigid_fit: the source points are collinear``, naming nothing)."""
    from planner3d.io.marker_files import read_wrist_markers

    path = tmp_path / "wrist_markers.csv"
    path.write_text("id,x_mm,y_mm,z_mm,diameter_mm,line\nM1,0,0,0,8,a\nM2,0,0,10,8,a\nM3,0,5,20,8,b\nM4,0,0,35,8,b\n")
    with pytest.raises(PlannerError, match=r"wrist_markers.csv: field 'x_mm, y_mm, z_mm': the markers M1, M2, M4 are"):
        read_wrist_markers(path)
