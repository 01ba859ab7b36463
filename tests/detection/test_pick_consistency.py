"""Picks against their images (issue 11 item 4) on projections through the C-arm's nominal views."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.detection.pick_consistency import (
    MISMATCH,
    clicks_without_marker,
    pick_image_problems,
    swapped_target_images,
)
from planner3d.detection.snap import SnapResult
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import project
from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_projection
from planner3d.geometry.distortion import ThesisRadial
from planner3d.io.marker_files import read_wrist_markers
from planner3d.paths import assets_dir

MARKERS = read_wrist_markers(assets_dir() / "hardware" / "wrist_markers.csv")
VIEWS = {
    name: ViewCalibration(
        carm_projection(CArmGeometry(), pose), ThesisRadial((639.5, 511.5)), np.zeros((1, 2)), "nominal"
    )
    for name, pose in {"0deg": CArmPose(0.0, 0.0), "20deg": CArmPose(20.0, 40.0)}.items()
}


@pytest.fixture(scope="module")
def candidates():
    """The markers' images, the wrist 60 mm above the object's centre, turned 30 deg about z."""
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    world = MARKERS.centres_mm @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + [10.0, -5.0, -20.0]
    return {name: project(view.P, world) for name, view in VIEWS.items()}


def snaps(feature: str, n: int = 6) -> dict:
    return {str(k): SnapResult((0.0, 0.0), (0.0, 0.0), feature, 0.0) for k in range(n)}


def clicks_on(points) -> dict:
    return {m: p + 1.0 for m, p in zip(MARKERS.ids, points)}  # a click 1.4 px off each centre


def test_clicks_count_against_the_snap_radius():
    assert (
        clicks_without_marker({"M1": [0, 0], "M2": [10, 0]}, np.array([[3.0, 4.0]])) == 1
    )  # 5.0 px snaps, 7.6 does not
    assert clicks_without_marker({"M1": [0, 0]}, np.zeros((0, 2))) == 1


def test_picks_on_their_own_images_pass(candidates):
    clicks = {name: clicks_on(points) for name, points in candidates.items()}
    assert pick_image_problems(clicks, candidates, {n: snaps("marker") for n in VIEWS}, VIEWS, MARKERS) == []


def test_picks_of_the_other_view_are_flagged(candidates):
    clicks = {"0deg": clicks_on(candidates["20deg"]), "20deg": clicks_on(candidates["0deg"])}
    problems = pick_image_problems(clicks, candidates, {n: snaps("none") for n in VIEWS}, VIEWS, MARKERS)
    assert problems and all(p.endswith(MISMATCH) for p in problems)
    assert "12 of 12 picks found no image feature under them" in problems[0]
    assert any(
        "view 0deg: its marker picks fit the 20deg image better (4 of 4 on a marker) than its own (0)" in p
        for p in problems
    )


def test_swapped_target_images_are_found_from_their_markers_alone(candidates):
    assert swapped_target_images(candidates, VIEWS, MARKERS) == []
    swapped = swapped_target_images({"0deg": candidates["20deg"], "20deg": candidates["0deg"]}, VIEWS, MARKERS)
    assert len(swapped) == 1 and swapped[0].startswith("the target images of views 0deg and 20deg look swapped")
    hidden = {"0deg": candidates["20deg"][:3], "20deg": candidates["0deg"]}  # one marker hidden in one view
    assert swapped_target_images(hidden, VIEWS, MARKERS)
