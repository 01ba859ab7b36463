"""Pre-calibrated views in the case format (spec): loading, refusals, and what the case is for."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from planner3d.cli import main
from planner3d.errors import PlannerError
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.io.calibration_files import MayaCam, read_mayacam, write_dlt11, write_mayacam
from planner3d.io.case import CaseError, load_case
from planner3d.paths import assets_dir
from planner3d.workflow.precalibrated import precalibrated_views

_INTENSIFIER = IntensifierDistortion((880.0, 880.0), 800.0, (0.0, 0.0, 0.0), (0.0, 0.0), (0.0, 0.0)).to_dict()
REAL = assets_dir() / "cases" / "real-wrist-0002"


def copy_case(tmp_path: Path, edit=None) -> Path:
    """The real case copied into tmp_path, its case.json passed through ``edit``."""
    folder = tmp_path / "case"
    shutil.copytree(REAL, folder)
    if edit is not None:
        data = json.loads((folder / "case.json").read_text())
        edit(data)
        (folder / "case.json").write_text(json.dumps(data))
    return folder


def test_the_real_cases_load_as_pre_calibrated_picking_cases() -> None:
    for name in ("real-wrist-0002", "real-wrist-0099"):
        case = load_case(assets_dir() / "cases" / name)
        assert case.precalibrated and not case.has_arm
        assert case.carm is None and case.calibration_object == "" and case.wrist_markers == ""
        assert (
            (assets_dir() / "cases" / name / "LICENSE").read_text().startswith("Copyright (c) 2011, Brown University")
        )


def test_plan_refuses_a_picking_and_triangulation_case(capsys) -> None:
    assert main(["plan", str(REAL)]) == 2
    assert "picking-and-triangulation case" in capsys.readouterr().err


def test_calibrate_refuses_pre_calibrated_views(capsys) -> None:
    assert main(["calibrate", str(REAL)]) == 2
    assert "pre-calibrated" in capsys.readouterr().err


def test_case_json_round_trips(tmp_path: Path) -> None:
    case = load_case(REAL)
    data = case.to_json()
    assert "carm" not in data and "calibration_object" not in data and "joint_step_deg" not in data
    assert data["views"][0]["calibration"] == {"format": "mayacam2", "file": "xr_calib_wrist_cam01.txt"}
    folder = copy_case(tmp_path, lambda d: d.update(case.to_json()))
    assert load_case(folder) == case


def test_image_size_must_match_the_calibration(tmp_path: Path) -> None:
    folder = copy_case(tmp_path)
    path = folder / "xr_calib_wrist_cam02.txt"
    path.write_text(path.read_text().replace("1760,1760", "1024,1024"))
    with pytest.raises(
        CaseError,
        match=r"xr_calib_wrist_cam02.txt is for 1024x1024 px images, but the target image cam02.tif is 1760x1760",
    ):
        load_case(folder)


def test_malformed_calibration_file_is_refused_with_its_line(tmp_path: Path) -> None:
    folder = copy_case(tmp_path)
    path = folder / "xr_calib_wrist_cam01.txt"
    path.write_text(path.read_text().replace("0,6165.63244754,865.698104164", "0;6165.6;865.7"))
    with pytest.raises(CaseError, match=r"views\[0\].calibration.file.*line 6: expected camera-matrix row 2"):
        load_case(folder)


def test_views_that_see_nothing_in_common_are_refused(tmp_path: Path) -> None:
    folder = copy_case(tmp_path)
    cam = read_mayacam(folder / "xr_calib_wrist_cam02.txt")
    flip = np.diag([-1.0, 1.0, -1.0])  # turned about its y axis: looks the other way from its source
    write_mayacam(folder / "xr_calib_wrist_cam02.txt", MayaCam(cam.image_size_px, cam.K, flip @ cam.R, flip @ cam.t))
    with pytest.raises(CaseError, match="look at nothing in common"):
        load_case(folder)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["views"][0]["calibration"].update(format="xmalab"), r"calibration.format.*'mayacam2', 'dlt11'"),
        (lambda d: d["views"][0]["calibration"].update(file="../x.txt"), r"leaves the case folder"),
        (lambda d: d["views"][0]["calibration"].update(file="none.txt"), r"calibration file not found"),
        (lambda d: d["views"][0].update(distortion={"model": "fisheye"}), r"distortion.model.*must be one of"),
        (
            lambda d: d["views"][0].update(distortion={**_INTENSIFIER, "centre_px": "ab"}),
            r"field 'views\[0\].distortion.centre_px': must be a list of 2 numbers",
        ),
        (
            lambda d: d["views"][0].update(distortion={**_INTENSIFIER, "centre_px": [1, 2, 3]}),
            r"distortion.centre_px': must be a list of 2 numbers",
        ),
        (
            lambda d: d["views"][0].update(distortion={**_INTENSIFIER, "radial_k1_k2_k3": [0.1, 0.2]}),
            r"distortion.radial_k1_k2_k3': must be a list of 3 numbers",
        ),
        (lambda d: d["views"][0].update(calibration_image="cam01.tif"), r"calibration_image.*must be absent"),
        (
            lambda d: (
                d["views"][1].pop("calibration")
                and d["views"][1].update(orbital_deg=0, lateral_mm=0, calibration_image="cam02.tif")
            ),
            r"either every view carries a 'calibration' file",
        ),
        (lambda d: d["views"][0].pop("target_image"), r"a pre-calibrated view needs its target image"),
    ],
)
def test_bad_pre_calibration_fields_are_refused(tmp_path: Path, edit, message: str) -> None:
    with pytest.raises(CaseError, match=message):
        load_case(copy_case(tmp_path, edit))


def test_a_dlt11_case_gives_the_same_cameras(tmp_path: Path) -> None:
    folder = copy_case(tmp_path)
    for n in ("cam01", "cam02"):
        write_dlt11(folder / f"{n}.dlt", read_mayacam(folder / f"xr_calib_wrist_{n}.txt").P, 1760)
    data = json.loads((folder / "case.json").read_text())
    for view in data["views"]:
        view["calibration"] = {"format": "dlt11", "file": f"{view['name']}.dlt"}
    (folder / "case.json").write_text(json.dumps(data))
    ours, theirs = precalibrated_views(load_case(folder)), precalibrated_views(load_case(REAL))
    for n in ours:
        np.testing.assert_allclose(ours[n].P, theirs[n].P, atol=1e-12)


def test_a_distortion_block_is_applied(tmp_path: Path) -> None:
    model = IntensifierDistortion((880.0, 880.0), 800.0, (0.02, 0.0, 0.0))
    folder = copy_case(tmp_path, lambda d: d["views"][0].update(distortion=model.to_dict()))
    views = precalibrated_views(load_case(folder))
    raw = np.array([[100.0, 200.0]])
    np.testing.assert_allclose(views["cam01"].distortion.to_corrected(raw), model.to_corrected(raw))
    np.testing.assert_allclose(views["cam02"].distortion.to_corrected(raw), raw)  # no block: already corrected


def test_precalibrated_views_refuses_a_case_with_calibration_images() -> None:
    with pytest.raises(PlannerError, match="run `planner3d calibrate`"):
        precalibrated_views(load_case(assets_dir() / "cases" / "rep1-run1", check_images=False))


def test_a_dlt11_case_loads_without_reading_its_images(tmp_path: Path) -> None:
    folder = copy_case(tmp_path)
    write_dlt11(folder / "cam01.dlt", read_mayacam(folder / "xr_calib_wrist_cam01.txt").P, 1760)
    (folder / "cam02.dlt").write_text("1\n" * 10)
    data = json.loads((folder / "case.json").read_text())
    for view in data["views"]:
        view["calibration"] = {"format": "dlt11", "file": f"{view['name']}.dlt"}
    (folder / "case.json").write_text(json.dumps(data))
    with pytest.raises(CaseError, match=r"views\[1\].calibration.file.*got 10") as refused:
        load_case(folder, check_images=False)
    assert len(refused.value.problems) == 1


def test_score_on_a_picking_and_triangulation_case_says_what_it_means(tmp_path: Path, capsys) -> None:
    picks = tmp_path / "picks.json"
    picks.write_text(json.dumps({"cam01": {"wrist_markers": {}, "entry": [10, 10], "target": [20, 20]}}))
    assert main(["score", str(REAL), "--picks", str(picks)]) == 2
    err = capsys.readouterr().err
    assert "picking-and-triangulation case (no arm)" in err and "field 'joint_angles_deg'" in err
    assert "not a regular file" not in err


def test_a_calibration_file_linked_out_of_the_case_is_one_problem(tmp_path: Path) -> None:
    folder = copy_case(tmp_path)
    outside = tmp_path / "outside.txt"
    shutil.move(folder / "xr_calib_wrist_cam01.txt", outside)
    (folder / "xr_calib_wrist_cam01.txt").symlink_to(outside)
    with pytest.raises(CaseError) as refused:
        load_case(folder)
    assert len(refused.value.problems) == 1 and "views[0].calibration.file" in refused.value.problems[0]
    (folder / "xr_calib_wrist_cam01.txt").unlink()
    shutil.copy(outside, folder / "inside.txt")
    (folder / "xr_calib_wrist_cam01.txt").symlink_to("inside.txt")  # a link inside the case: fine
    assert load_case(folder).precalibrated


def test_a_distortion_block_that_breaks_on_the_image_is_named(tmp_path: Path, capsys) -> None:
    wild = {
        **_INTENSIFIER,
        "radius_px": 1.0,
        "radial_k1_k2_k3": [1000.0, 1000.0, 1000.0],
        "s_curve_rad_s1_s2": [1000.0, 0.0],
    }
    folder = copy_case(tmp_path, lambda d: d["views"][0].update(distortion=wild))
    assert main(["markers", str(folder), "--json"]) == 2
    err = capsys.readouterr().err
    assert "case.json: field 'views[0].distortion'" in err and "RuntimeWarning" not in err


@pytest.mark.parametrize(
    "change",
    [
        {"radius_px": 1.0, "radial_k1_k2_k3": [1000.0, 1000.0, 1000.0], "s_curve_rad_s1_s2": [1000.0, 0.0]},
        {"s_curve_rad_s1_s2": [1000.0, 1000.0]},
    ],
)
def test_a_distortion_to_non_finite_pixels_says_what_was_expected(tmp_path: Path, capsys, change) -> None:
    folder = copy_case(tmp_path, lambda d: d["views"][0].update(distortion={**_INTENSIFIER, **change}))
    assert main(["markers", str(folder), "--json"]) == 2
    err = capsys.readouterr().err
    assert "case.json: field 'views[0].distortion': expected a map that takes every pixel" in err
    assert "contains non-finite values" not in err and "RuntimeWarning" not in err
