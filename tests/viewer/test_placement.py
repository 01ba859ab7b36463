"""Images on their detector planes, clicks to pixels, and the viewer camera's screen projection.

Oracle: OpenCV's projectPoints (through K, R, t from the view's P), not our own projection.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from planner3d.geometry.transforms import matrix_from_wxyz, wxyz_from_matrix
from planner3d.viewer.placement import (
    detector_image,
    look_from,
    pixel_from_ray,
    screen_from_world,
    world_from_pixel,
)

from .conftest import HEIGHT, WIDTH, project_opencv


@pytest.fixture(params=["0deg", "20deg"])
def view(request, stereo):
    return stereo.views[request.param]


def test_ray_from_the_source_through_a_world_point_hits_its_projected_pixel(view, stereo):
    image = detector_image(view.P, (WIDTH, HEIGHT), 1000.0)
    X = np.array(list(stereo.points_world.values()))
    expected = project_opencv(view.P, X)
    for x_world, px in zip(X, expected):
        hit = pixel_from_ray(image, image.source_mm, x_world - image.source_mm)
        np.testing.assert_allclose(hit, px, atol=1e-6)


def test_pixel_world_round_trip_and_plane_depth(view):
    image = detector_image(view.P, (WIDTH, HEIGHT), 980.0)
    pixels = np.array([[0.0, 0.0], [WIDTH - 1.0, HEIGHT - 1.0], [123.4, 321.5]])
    world = world_from_pixel(image, pixels)
    depth = (world - image.source_mm) @ image.R_world_image[:, 2]
    np.testing.assert_allclose(depth, 980.0, atol=1e-9)
    for w, px in zip(world, pixels):
        origin = image.source_mm + 0.3 * (w - image.source_mm)
        np.testing.assert_allclose(pixel_from_ray(image, origin, w - origin), px, atol=1e-8)
    # An image 1000 mm from the source, 0.61 mm/px: its rectangle is 640 x 512 px of 0.61 mm.
    assert detector_image(view.P, (WIDTH, HEIGHT), 1000.0).render_width_mm == pytest.approx(WIDTH * 0.61)


def test_rays_that_miss_the_image_give_no_pixel(view):
    image = detector_image(view.P, (WIDTH, HEIGHT), 1000.0)
    corner = world_from_pixel(image, [[-3.0, 10.0]])[0]  # left of the first column
    assert pixel_from_ray(image, image.source_mm, corner - image.source_mm) is None
    centre = world_from_pixel(image, [[320.0, 256.0]])[0]
    assert pixel_from_ray(image, image.source_mm, image.source_mm - centre) is None  # pointing away
    side = image.R_world_image[:, 0]
    assert pixel_from_ray(image, image.source_mm, side) is None  # parallel to the plane


def test_screen_projection_matches_opencv_with_the_same_field_of_view():
    rng = np.random.default_rng(5)
    position, wxyz = look_from([300.0, -200.0, 900.0], [0.0, 0.0, 0.0], [0.0, 0.0, -1.0])
    width, height, fov = 1280, 720, np.radians(50.0)
    f = (height / 2) / np.tan(fov / 2)
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])
    R = matrix_from_wxyz(wxyz).T
    X = rng.normal(0.0, 80.0, (10, 3))
    oracle, _ = cv2.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(R)[0], -R @ position, K, None)
    ours = screen_from_world(position, wxyz, fov, width / height, X) * [width, height]
    np.testing.assert_allclose(ours, oracle.reshape(-1, 2), atol=1e-6)
    np.testing.assert_allclose(
        screen_from_world(position, wxyz, fov, 16 / 9, [[0.0, 0.0, 0.0]]), [[0.5, 0.5]], atol=1e-12
    )


def test_quaternion_round_trip():
    R = cv2.Rodrigues(np.array([0.3, -1.2, 2.0]))[0]
    q = wxyz_from_matrix(R)
    assert q[0] >= 0 and np.linalg.norm(q) == pytest.approx(1.0)
    np.testing.assert_allclose(matrix_from_wxyz(q), R, atol=1e-12)


def test_uploaded_calibration_image_makes_a_new_case_and_leaves_the_original(case_folder, tmp_path):
    from planner3d.io.case import load_case
    from planner3d.io.images import read_image_bytes
    from planner3d.viewer.uploads import case_with_calibration_image

    case = load_case(case_folder)
    original = case.load_image("20deg", "calibration")
    flipped = np.ascontiguousarray(original[:, ::-1])
    ok, png = cv2.imencode(".png", flipped)
    copy = case_with_calibration_image(
        case, "20deg", read_image_bytes(png.tobytes(), "upload.png")[0], tmp_path / "uploaded"
    )
    np.testing.assert_array_equal(copy.load_image("20deg", "calibration"), flipped)
    np.testing.assert_array_equal(copy.load_image("0deg", "calibration"), case.load_image("0deg", "calibration"))
    np.testing.assert_array_equal(load_case(case_folder).load_image("20deg", "calibration"), original)


def test_labels_never_overlap_on_the_bundled_cases_picks_at_fit_zoom_and_at_x4():
    """Every bundled case with picks (the expert's, and the truth's 'true entry' / 'true target' as
    after a score), each view, at fit zoom and at x4 about the target: no two label boxes overlap,
    and no label covers a pick's mark."""
    from itertools import combinations

    from planner3d.io.case import load_case
    from planner3d.simulate.library import library_dir, list_cases
    from planner3d.viewer.placement import boxes_overlap, label_size, place_labels
    from planner3d.viewer.tab import LABEL_CLEARANCE, PICK_LABEL_HEIGHT, PLANE_WIDTH, TEXTURE_WIDTH
    from planner3d.viewer.viewport import fitted_viewport

    checked = 0
    for summary in list_cases():
        if not summary.has_selections or summary.scene in ("real", "pre-calibrated"):
            continue
        case = load_case(library_dir() / summary.name, check_images=False)
        for view, selection in case.selections.items():
            points = {**selection.wrist_markers, "entry": selection.entry, "target": selection.target}
            truth = case.ground_truth.views[view]
            points |= {"true entry": truth.entry_px, "true target": truth.target_px}
            size = case.carm.image_size_px or (1280, 1024)
            fit = fitted_viewport(tuple(size), PLANE_WIDTH, TEXTURE_WIDTH)
            for v in (fit, fit.zoomed(4.0, selection.target)):
                px = np.array([points[k] for k in points], dtype=np.float64)
                keep = v.inside(px)
                names = [k for k, inside in zip(points, keep) if inside]
                anchors = v.local_from_pixel(px[keep])
                sizes = np.array([label_size(k, PICK_LABEL_HEIGHT) for k in names])
                centres = place_labels(anchors, sizes, LABEL_CLEARANCE)
                for i, j in combinations(range(len(names)), 2):
                    assert not boxes_overlap(centres[i], sizes[i], centres[j], sizes[j]), (
                        summary.name,
                        view,
                        names[i],
                        names[j],
                    )
                marks = np.full(2, 2 * LABEL_CLEARANCE)
                for i in range(len(names)):
                    assert not any(boxes_overlap(centres[i], sizes[i], a, marks) for a in anchors), (
                        summary.name,
                        names[i],
                    )
                    assert np.linalg.norm(centres[i] - anchors[i]) < 12 * PICK_LABEL_HEIGHT  # near its mark
                checked += 1
    assert checked >= 4 * 16


def test_place_labels_keeps_a_free_label_beside_its_mark_and_moves_a_crowded_one_away():
    from planner3d.viewer.placement import boxes_overlap, place_labels

    anchors = np.array([[0.0, 0.0], [3.0, 1.0], [500.0, 500.0]])  # two marks nearly on top of each other
    sizes = np.array([[60.0, 20.0], [60.0, 20.0], [60.0, 20.0]])
    centres = place_labels(anchors, sizes, clearance=10.0)
    np.testing.assert_allclose(centres[2], [500.0 + 10.0 + 30.0, 500.0])  # alone: right beside its mark
    assert not boxes_overlap(centres[0], sizes[0], centres[1], sizes[1])
    with pytest.raises(Exception, match="anchors"):
        place_labels(np.zeros((2, 3)), sizes[:2], 10.0)


def test_image_corners_are_the_outer_pixel_edges_on_the_detector_plane(view):
    from planner3d.viewer.placement import image_corners

    image = detector_image(view.P, (WIDTH, HEIGHT), 1000.0)
    edges = np.array([[-0.5, -0.5], [WIDTH - 0.5, -0.5], [WIDTH - 0.5, HEIGHT - 0.5], [-0.5, HEIGHT - 0.5]])
    np.testing.assert_allclose(image_corners(image), world_from_pixel(image, edges), atol=1e-9)
    # each corner images (OpenCV's projection, the oracle) at the pixel edge it stands for
    np.testing.assert_allclose(project_opencv(view.P, image_corners(image)), edges, atol=1e-6)
