"""Viewing circle and sphere detection on the simulator's images, against its ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from planner3d.detection.spheres import detect_spheres, detect_spheres_thesis, elliptical_closing
from planner3d.detection.viewing_circle import find_viewing_circle
from planner3d.errors import PlannerError
from planner3d.io.case import load_case
from planner3d.paths import resolve_case
from planner3d.workflow.calibrate import expected_radius_px

SEEDS = (11, 12, 13)


def nearest_errors(found: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per true centre the distance to the nearest detection; per detection to the nearest truth."""
    d = np.linalg.norm(truth[:, None] - found[None], axis=2)
    return d.min(axis=1), d.min(axis=0)


@pytest.fixture(scope="module", params=SEEDS)
def calibration_case(request, simulated_case):
    return load_case(simulated_case("calibration", request.param))


def test_viewing_circle_is_the_field(calibration_case):
    for view in calibration_case.views:
        image = calibration_case.load_image(view.name, "calibration")
        circle = find_viewing_circle(image)
        # the field stop is ~1000 px across, centred (hardware README); the simulator adds no offset
        # larger than a few px
        assert circle.radius_px == pytest.approx(500.0, abs=3.0)
        assert np.hypot(circle.centre_px[0] - 639.5, circle.centre_px[1] - 511.5) < 5.0
        # every pixel outside the found circle (beyond 2 px) is black: text aside, nothing is lost
        outside = ~circle.mask(image.shape, margin_px=-2.0)
        assert np.percentile(image[outside], 90) < 20


def test_sphere_detection_precision_recall_and_centre_error(calibration_case):
    """All 35 spheres found, nothing else, centres within 0.15 px RMS of the true blob centres."""
    objects = calibration_case.load_calibration_object()
    radius_range = expected_radius_px(calibration_case, 5.0)
    for view in calibration_case.views:
        image = calibration_case.load_image(view.name, "calibration")
        truth = calibration_case.ground_truth.views[view.name].sphere_blob_centres_px
        found = detect_spheres(image, find_viewing_circle(image), radius_range)
        recall_err, precision_err = nearest_errors(found.centres_px, truth)
        assert len(found) == len(objects) and np.all(recall_err < 1.0) and np.all(precision_err < 1.0)
        assert np.sqrt(np.mean(recall_err**2)) <= 0.15


BUNDLED_WITH_CALIBRATION = (
    "rep1-run1",
    "rep1-run2",
    "rep1-run3",
    "rep2-pos1",
    "accuracy-7mm",
    "phantom2-calyx1",
    "porcine-kidney",
)


@pytest.mark.parametrize("name", BUNDLED_WITH_CALIBRATION)
def test_bundled_cases_have_no_miss_and_no_false_sphere(name):
    from planner3d.paths import assets_dir

    case = load_case(assets_dir() / "cases" / name)
    radius_range = expected_radius_px(case, 5.0)
    for view in case.views:
        image = case.load_image(view.name, "calibration")
        truth = case.ground_truth.views[view.name].sphere_blob_centres_px
        found = detect_spheres(image, find_viewing_circle(image), radius_range)
        recall_err, precision_err = nearest_errors(found.centres_px, truth)
        assert len(found) == len(truth) and recall_err.max() < 1.0 and precision_err.max() < 1.0
        assert np.sqrt(np.mean(recall_err**2)) <= 0.15


def test_our_centres_beat_the_thesis_baseline(simulated_case):
    case = load_case(simulated_case("calibration", SEEDS[0]))
    radius_range = expected_radius_px(case, 5.0)
    image = case.load_image("0deg", "calibration")
    circle = find_viewing_circle(image)
    truth = case.ground_truth.views["0deg"].sphere_blob_centres_px
    ours, _ = nearest_errors(detect_spheres(image, circle, radius_range).centres_px, truth)
    thesis, _ = nearest_errors(detect_spheres_thesis(image, circle, radius_range).centres_px, truth)
    hit = thesis < 3.0
    assert hit.sum() >= 30
    assert np.sqrt(np.mean(ours**2)) < 0.5 * np.sqrt(np.mean(thesis[hit] ** 2))


def test_wrist_markers_are_found_on_the_yoke(simulated_case):
    case = load_case(simulated_case("phantom1", SEEDS[0]))
    radius_range = expected_radius_px(case, 3.0)
    for view in case.views:
        image = case.load_image(view.name, "target")
        found = detect_spheres(image, find_viewing_circle(image), radius_range)
        errors, _ = nearest_errors(found.centres_px, case.ground_truth.views[view.name].marker_centres_px)
        assert np.sum(errors < 0.5) >= 3  # one may hide on a washer ring (the click then stays as clicked)
        assert np.sqrt(np.mean(errors[errors < 0.5] ** 2)) < 0.3


def test_an_image_without_a_circular_field_is_refused():
    grey = np.full((1024, 1280), 180, np.uint8)
    with pytest.raises(PlannerError, match="no circular field"):
        find_viewing_circle(grey, "plain.png")
    with pytest.raises(PlannerError, match="black"):
        find_viewing_circle(np.zeros((1024, 1280), np.uint8), "black.png")


@pytest.mark.parametrize("size", [1, 3, 9, 27, 105, 131])
def test_elliptical_closing_is_opencvs(size):
    """The closing by rows gives OpenCV's values exactly: on noise and on a blurred image, a window
    narrower than the element among them, and a window of a bundled X-ray."""
    rng = np.random.default_rng(size)
    images = [(rng.random((h, w)) * 4000 + 1).astype(np.float32) for h, w in ((171, 171), (40, 230), (7, 300))]
    images.append(cv2.GaussianBlur(images[0], (0, 0), 3.0))
    case = load_case(resolve_case("rep1-run1"))
    xray = case.load_image(case.views[1].name, "target").astype(np.float32) + 1.0
    images.append(np.ascontiguousarray(xray[400:571, 500:671]))
    element = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    for image in images:
        expected = cv2.morphologyEx(image, cv2.MORPH_CLOSE, element)
        assert np.array_equal(elliptical_closing(image, size), expected), (image.shape, size)
