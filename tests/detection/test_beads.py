"""The bead detector on simulated target images, against the simulator's true marker blob centres."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.detection.beads import detect_beads
from planner3d.io.case import load_case
from planner3d.paths import assets_dir


@pytest.mark.parametrize("name", ["rep1-run1", "phantom2-calyx2", "porcine-kidney"])
def test_wrist_markers_are_found_at_their_true_centres(name: str) -> None:
    case = load_case(assets_dir() / "cases" / name)
    diameter_mm = float(np.median(case.load_wrist_markers().diameters_mm))
    diameter_px = diameter_mm * case.carm.sid_mm / case.carm.sod_mm / case.carm.pixel_mm  # magnified at the isocentre
    for view in case.views:
        found = detect_beads(case.load_image(view.name, "target"), diameter_px)
        truth = case.ground_truth.views[view.name].marker_blob_centres_px
        error = np.min(np.linalg.norm(truth[:, None] - found.centres_px[None], axis=2), axis=1)
        assert np.all(error < 1.0), (view.name, error)
        assert len(found) <= len(truth) + 3  # a few other small round metal things at most (washers' edges are not)


def test_a_blank_image_has_no_beads() -> None:
    rng = np.random.default_rng(1)
    image = np.clip(rng.normal(180, 3, size=(400, 400)), 0, 255).astype(np.uint8)
    assert len(detect_beads(image, 5.0)) == 0
