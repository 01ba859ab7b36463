"""A second calibration image per view, the object moved on the bed (issue 21.3), end to end on a
rendered simulated case: the format, the calibration, and the map against the simulator's true
map inside the calibrated volume, one placement against two on the same case."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from planner3d.bench.calibrate import hull_grid, map_error_px
from planner3d.errors import PlannerError
from planner3d.geometry.quality import AcceptanceThresholds
from planner3d.io.case import load_case
from planner3d.io.case.write import case_files
from planner3d.paths import assets_dir
from planner3d.simulate.families import family_settings
from planner3d.simulate.intensifier import IntensifierField
from planner3d.simulate.library import simulate_case
from planner3d.workflow.calibrate import calibrate_case
from planner3d.workflow.calibration_cache import calibration_key


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("second") / "local-mid-3"
    return simulate_case(folder, "calibration", 3, settings=family_settings("local-mid"), second_placement=True)


def one_placement(case):
    """The same case with its second images left out (same first images, same truth)."""
    return replace(case, views=tuple(replace(v, second_calibration_image=None) for v in case.views))


def test_the_case_names_its_second_images_and_they_travel_with_it(case) -> None:
    data = json.loads((case.folder / "case.json").read_text())
    names = [v["second_calibration_image"] for v in data["views"]]
    assert all((case.folder / n).is_file() for n in names)
    assert set(names) <= set(case_files(load_case(case.folder)))
    thresholds = AcceptanceThresholds()
    assert calibration_key(case, "intensifier", thresholds) != calibration_key(
        one_placement(case), "intensifier", thresholds
    )


def test_two_placements_map_the_volume_better_than_one(case) -> None:
    errors = {}
    for label, c in (("one", one_placement(case)), ("two", case)):
        calibration = calibrate_case(c)
        assert calibration.accepted, calibration.report.reasons
        grid = hull_grid(calibration.object.centres_mm)
        errors[label] = []
        for name, view in calibration.views.items():
            truth = case.ground_truth.views[name]
            field = IntensifierField.from_json(dict(truth.calibration_distortion))
            errors[label].append(map_error_px(view, np.asarray(truth.calibration_P), field, grid))
    rms = {k: [float(np.sqrt(np.mean(e**2))) for e in v] for k, v in errors.items()}
    assert all(two < one for one, two in zip(rms["one"], rms["two"])), rms
    pooled = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in errors.items()}
    assert pooled["two"] < 0.85 * pooled["one"], pooled


def test_a_second_image_on_a_view_without_its_own_calibration_image_is_refused(tmp_path) -> None:
    folder = tmp_path / "real"
    shutil.copytree(assets_dir() / "cases" / "real-wrist-0099", folder)
    data = json.loads((folder / "case.json").read_text())
    data["views"][0]["second_calibration_image"] = "cam01.tif"
    (folder / "case.json").write_text(json.dumps(data))
    with pytest.raises(PlannerError, match=r"views\[0\]\.second_calibration_image"):
        load_case(folder)


def test_a_missing_second_image_is_named(case, tmp_path) -> None:
    folder = tmp_path / "missing"
    shutil.copytree(case.folder, folder)
    (folder / case.views[1].second_calibration_image).unlink()
    with pytest.raises(PlannerError, match=r"views\[1\]\.second_calibration_image"):
        load_case(folder)


def test_a_case_borrowing_the_calibration_uses_the_second_images_too(case) -> None:
    """A sibling that takes its calibration from this case (``calibration_from``) finds its second
    images there (here its target images are stand-ins: the first calibration images)."""
    sibling = case.folder.parent / "borrower"
    sibling.mkdir()
    data = json.loads((case.folder / "case.json").read_text())
    for view in data["views"]:
        shutil.copy(case.folder / view["calibration_image"], sibling / f"tgt_{view['name']}.png")
        view["target_image"] = f"tgt_{view['name']}.png"
        del view["calibration_image"], view["second_calibration_image"]
    data["calibration_from"] = case.folder.name
    data.update(joint_angles_deg=[0.0] * 5, gyro_offset_mm=40.0)
    data.pop("ground_truth", None)
    for name in ("calibration_object.csv", "wrist_markers.csv"):
        shutil.copy(case.folder / name, sibling / name)
    (sibling / "case.json").write_text(json.dumps(data))
    borrower = load_case(sibling)
    for view in case.views:
        assert borrower.second_calibration_path(view.name) == case.folder / view.second_calibration_image
    thresholds = AcceptanceThresholds()
    assert calibration_key(borrower, "intensifier", thresholds) == calibration_key(case, "intensifier", thresholds)


def test_a_second_image_that_does_not_match_is_left_out_with_a_word(case, tmp_path) -> None:
    """A second image of something else (here the other view's first image, the object seen from
    20 degrees away): the view is calibrated from its first placement, and the progress says why."""
    folder = tmp_path / "foreign"
    shutil.copytree(case.folder, folder)
    first, other = case.views
    shutil.copy(folder / other.calibration_image, folder / first.second_calibration_image)
    said = []
    calibration = calibrate_case(load_case(folder), progress=lambda stage, fraction: said.append(stage))
    assert calibration.views[first.name].method != "two_placements"
    assert calibration.views[other.name].method == "two_placements"
    assert any("second calibration image is not used" in s for s in said)
