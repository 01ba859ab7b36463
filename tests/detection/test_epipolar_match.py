"""Patch matching along an epipolar curve: against OpenCV's TM_CCOEFF_NORMED and known blob positions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from planner3d.detection.epipolar_match import match_along_curve, patch_at, zncc
from planner3d.errors import PlannerError


def blob_image(shape, centres, sigmas, background=180.0, depth=120.0, seed=0):
    """A grey image with dark Gaussian blobs (metal markers in an X-ray), plus noise."""
    height, width = shape
    y, x = np.mgrid[0:height, 0:width].astype(np.float64)
    image = np.full(shape, background)
    for (cx, cy), s in zip(centres, sigmas):
        image -= depth * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * s**2))
    image += np.random.default_rng(seed).normal(0.0, 2.0, shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def test_zncc_equals_opencv_ccoeff_normed_at_integer_positions():
    rng = np.random.default_rng(1)
    image = cv2.GaussianBlur(rng.integers(0, 256, (80, 90)).astype(np.uint8), (5, 5), 1.5)
    r = 6
    template = patch_at(image, (40, 30), r)
    oracle = cv2.matchTemplate(image.astype(np.float32), template.astype(np.float32), cv2.TM_CCOEFF_NORMED)
    centres = [(20, 15), (40, 30), (55, 60), (70, 22)]
    patches = np.stack([patch_at(image, c, r) for c in centres])
    ours = zncc(template, patches)
    expected = [oracle[cy - r, cx - r] for cx, cy in centres]
    np.testing.assert_allclose(ours, expected, atol=1e-4)
    assert ours[1] == pytest.approx(1.0)


def test_match_finds_the_corresponding_blob_among_distractors_on_the_curve():
    # View A: one blob of sigma 3 at the pick. View B: along a slanted line, blobs of sigma 1.5,
    # 3 (the true correspondence, at a sub-pixel position) and 6.
    true_b = np.array([61.3, 52.7])
    direction = np.array([0.8, 0.6])
    image_a = blob_image((120, 140), [(50.0, 60.0)], [3.0], seed=2)
    distractors = [true_b - 30 * direction, true_b + 32 * direction]
    image_b = blob_image((120, 140), [distractors[0], true_b, distractors[1]], [1.5, 3.0, 6.0], seed=3)
    t = np.linspace(-60, 60, 241)[:, np.newaxis]
    curve = true_b + t * direction + np.array([0.0, 0.0])
    match = match_along_curve(image_a, (50.0, 60.0), image_b, curve, radius_px=8)
    assert np.linalg.norm(match.point_px - true_b) < 0.5
    assert match.score > 0.9
    assert np.isnan(match.scores[0]) or match.scores[0] < match.score


def test_samples_whose_patch_leaves_the_image_get_no_score():
    image = blob_image((60, 60), [(30.0, 30.0)], [3.0])
    curve = np.array([[2.0, 30.0], [30.0, 30.0], [58.0, 30.0]])
    match = match_along_curve(image, (30.0, 30.0), image, curve, radius_px=5)
    assert np.isnan(match.scores[0]) and np.isnan(match.scores[2])
    assert match.index == 1 and match.score == pytest.approx(1.0)


def test_flat_pick_patch_is_refused_with_a_reason():
    flat = np.full((50, 50), 100, np.uint8)
    with pytest.raises(PlannerError, match="flat"):
        match_along_curve(flat, (25.0, 25.0), flat, [[25.0, 25.0]], radius_px=5)


def test_pick_at_the_border_is_refused_with_a_reason():
    image = blob_image((50, 50), [(25.0, 25.0)], [3.0])
    with pytest.raises(PlannerError, match="border"):
        match_along_curve(image, (2.0, 25.0), image, [[25.0, 25.0]], radius_px=5)


def test_empty_curve_is_refused():
    image = blob_image((50, 50), [(25.0, 25.0)], [3.0])
    with pytest.raises(PlannerError, match="at least 1"):
        match_along_curve(image, (25.0, 25.0), image, np.zeros((0, 2)), radius_px=5)


@pytest.fixture(scope="module")
def porcine():
    """The bundled porcine-like kidney case, calibrated (its calyx is the target)."""
    from planner3d.io.case import load_case
    from planner3d.paths import assets_dir
    from planner3d.workflow.calibrate import calibrate_case

    case = load_case(assets_dir() / "cases" / "porcine-kidney")
    return case, calibrate_case(case)


def test_suggestion_on_simulated_x_rays_finds_the_true_correspondence(porcine):
    """Along a curve crossing the whole image, the match lands on the target's true pixel (ground truth)."""
    from planner3d.geometry.stereo import epipolar_curve_of_pick

    case, calibration = porcine
    truth = case.ground_truth.views
    images = {n: case.load_image(n, "target") for n in calibration.views}
    for a, b in (("0deg", "20deg"), ("20deg", "0deg")):
        pick = truth[a].target_px
        size = (images[b].shape[1], images[b].shape[0])
        curve = epipolar_curve_of_pick(calibration.views[a], calibration.views[b], pick, size, samples=400)
        assert np.linalg.norm(curve[-1] - curve[0]) > 500  # a long search, not a local one
        match = match_along_curve(images[a], pick, images[b], curve)
        assert np.linalg.norm(match.point_px - truth[b].target_px) < 2.0
