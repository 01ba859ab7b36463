"""A case calibrated here, exported as MayaCam 2.0 / DLT11, read back as a pre-calibrated case: the same cameras.

The round trip goes calibrate -> export -> a new pre-calibrated case (the calibration images as
its target images, each view's distortion block beside its file) -> ``markers``; the oracle for
the triangulated spheres is the calibration object's own CMM file, not our output.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from planner3d.cli import main
from planner3d.geometry.stereo import triangulate_raw
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.workflow.calibrate import calibrate_case
from planner3d.workflow.markers import find_markers
from planner3d.workflow.precalibrated import precalibrated_views

SOURCE = assets_dir() / "cases" / "rep1-run1"


@pytest.fixture(scope="module")
def original():
    case = load_case(SOURCE)
    return case, calibrate_case(case)


def exported_case(tmp_path, fmt: str):
    """calibrate --export-FMT into a folder, then a pre-calibrated case made of it and the calibration images."""
    folder = tmp_path / f"exported-{fmt}"
    assert main(["calibrate", str(SOURCE), f"--export-{'mayacam' if fmt == 'mayacam2' else fmt}", str(folder)]) == 0
    views = json.loads((folder / "views.json").read_text())["views"]
    case = load_case(SOURCE)
    for view in views:
        image = case.view(view["name"]).calibration_image
        shutil.copyfile(SOURCE / image, folder / image)
        view["target_image"] = image
    data = {"format": "planner3d-case", "version": 1, "title": f"{SOURCE.name} exported as {fmt}", "views": views}
    (folder / "case.json").write_text(json.dumps(data))
    return load_case(folder)


@pytest.mark.parametrize("fmt", ["mayacam2", "dlt11"])
def test_exported_calibration_gives_the_same_cameras_and_points(tmp_path, original, fmt: str) -> None:
    _, calibration = original
    case = exported_case(tmp_path, fmt)
    views = precalibrated_views(case)
    names = list(calibration.views)
    assert list(views) == names
    for n in names:
        np.testing.assert_allclose(views[n].P, calibration.views[n].P, atol=1e-9)
        probe = np.array([[100.0, 80.0], [640.0, 512.0], [1200.0, 1000.0]])
        np.testing.assert_allclose(
            views[n].distortion.to_corrected(probe), calibration.views[n].distortion.to_corrected(probe), atol=1e-9
        )
    x = [calibration.detections_raw[n] for n in names]
    np.testing.assert_allclose(
        triangulate_raw(views[names[0]], views[names[1]], *x),
        triangulate_raw(calibration.views[names[0]], calibration.views[names[1]], *x),
        atol=1e-6,
    )


def test_markers_on_the_exported_case_find_the_calibration_object(tmp_path, original) -> None:
    source, calibration = original
    objects = source.load_calibration_object()
    case = exported_case(tmp_path, "mayacam2")
    # the object's own images: the calibration fits them to ~0.1 px, so a tight gate leaves fewer
    # spheres ambiguous (a 20-degree pair lines many of the object's spheres up on common lines)
    result = find_markers(case, diameter_mm=float(np.median(objects.diameters_mm)), gate_px=0.5)
    X = np.array([m.world_mm for m in result.matched])
    assert len(X) >= 20
    d = np.min(np.linalg.norm(X[:, None] - objects.centres_mm[None], axis=2), axis=1)
    assert np.median(d) < 0.1 and np.all(d < 0.3), np.round(d, 2)
