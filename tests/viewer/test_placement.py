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
