"""Wrist registration: Kabsch fit, the thesis's construction, image-space gyro-centre, world -> base."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pytransform3d import transformations as pt
from pytransform3d.transform_manager import TransformManager
from scipy.spatial.transform import Rotation

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.errors import DegenerateConfigurationError, PlannerError
from planner3d.geometry.camera import camera_looking_at
from planner3d.geometry.markers import wrist_marker_centres
from planner3d.geometry.transforms import rigid_fit, transform_points
from planner3d.io.marker_files import read_wrist_markers
from planner3d.targeting.registration import (
    THESIS_TILT_DEG,
    T_base_world,
    line_intersection_2d,
    marker_tilt_deg,
    thesis_wrist_frame,
)


def _random_rigid(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-300, 300, 3)
    return T


@pytest.fixture(scope="module")
def markers(hardware_dir):
    return read_wrist_markers(hardware_dir / "wrist_markers.csv")


def _rotation_angle_deg(R_a, R_b):
    return float(np.degrees(Rotation.from_matrix(R_a.T @ R_b).magnitude()))


def test_rigid_fit_recovers_a_random_transform_noise_free():
    rng = np.random.default_rng(41)
    for _ in range(50):
        src = rng.uniform(-50, 50, size=(rng.integers(3, 12), 3))
        T_true = _random_rigid(rng)
        T, rms = rigid_fit(src, transform_points(T_true, src))
        np.testing.assert_allclose(T, T_true, atol=1e-9)
        assert rms < 1e-9
        pt.check_transform(T)  # pytransform3d: a valid rigid transform (orthonormal, det +1)


def test_rigid_fit_rotation_matches_scipy_align_vectors_with_noise():
    rng = np.random.default_rng(42)
    for _ in range(20):
        src = rng.uniform(-30, 30, size=(4, 3))
        dst = transform_points(_random_rigid(rng), src) + rng.normal(0, 0.2, size=(4, 3))
        T, rms = rigid_fit(src, dst)
        R_oracle, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
        assert _rotation_angle_deg(T[:3, :3], R_oracle.as_matrix()) < 1e-7
        residual = np.linalg.norm(transform_points(T, src) - dst, axis=1)
        assert rms == pytest.approx(np.sqrt(np.mean(residual**2)))
        assert 0 < rms < 1.0


def test_rigid_fit_never_returns_a_reflection():
    src = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10.0]])
    T, rms = rigid_fit(src, src * [1, 1, -1])  # a mirror image: no rotation fits it
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    assert rms > 1.0


def test_rigid_fit_bad_input():
    with pytest.raises(DegenerateConfigurationError, match="collinear"):
        rigid_fit([[0, 0, 0], [1, 1, 1], [2, 2, 2]], [[0, 0, 0], [1, 1, 1], [2, 2, 2]])
    with pytest.raises(PlannerError, match="at least 3"):
        rigid_fit(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(PlannerError, match="one to one"):
        rigid_fit(np.eye(3), np.ones((4, 3)))


def test_tilt_from_marker_file_is_the_thesis_17_degrees(markers):
    # README: x' = l1 × l2 points along +x tilted 17° towards +z; rotating +17° about l2 gives x_wrist
    tilt = marker_tilt_deg(markers)
    assert tilt == pytest.approx(THESIS_TILT_DEG, abs=0.5)
    T = thesis_wrist_frame(wrist_marker_centres(markers), np.zeros(3), tilt)
    assert _rotation_angle_deg(T[:3, :3], np.eye(3)) < 0.05  # y = l2 is within 0.03° of the file's y
    mirrored = thesis_wrist_frame(wrist_marker_centres(markers), np.zeros(3), -tilt)
    assert _rotation_angle_deg(mirrored[:3, :3], np.eye(3)) > 30  # the sign convention matters


def _c_arm_views():
    """A 0° and a 20° view of a point near the world origin (nominal geometry of the hardware README)."""
    views = []
    for orbital in (0.0, 20.0):
        a = np.radians(orbital)
        beam = np.array([-np.sin(a), 0.0, np.cos(a)])
        source = np.array([0.0, 0.0, -135.0]) - 610.0 * beam
        views.append(camera_looking_at(source, source + beam, [0.0, 1.0, 0.0], 1000.0 / 0.305, [640.0, 512.0]))
    return views


def _thesis_gyro_centre(P1, P2, markers_world):
    """Thesis 5.2.2: intersect the two marker lines in each image, then triangulate (cv2 as the oracle)."""
    image_points = []
    for P in (P1, P2):
        x = cv2.convertPointsFromHomogeneous((P @ np.c_[markers_world, np.ones(4)].T).T).reshape(4, 2)
        image_points.append(line_intersection_2d(x[[2, 3]], x[[1, 0]]))
    X = cv2.triangulatePoints(P1, P2, image_points[0].reshape(2, 1), image_points[1].reshape(2, 1))
    return (X[:3] / X[3]).ravel()


def _image_line_angle_deg(P, markers_world):
    x = cv2.convertPointsFromHomogeneous((P @ np.c_[markers_world, np.ones(4)].T).T).reshape(4, 2)
    d1, d2 = x[3] - x[2], x[0] - x[1]
    return float(np.degrees(np.arcsin(abs(d1[0] * d2[1] - d1[1] * d2[0]) / np.linalg.norm(d1) / np.linalg.norm(d2))))


@pytest.mark.parametrize("noise_mm", [0.0, 0.05])
def test_thesis_construction_agrees_with_rigid_fit_on_the_real_markers(markers, noise_mm):
    """Measured: the rotation between the two wrist frames (deg) and their origins' distance (mm).

    Random wrist poses seen by a 0°/20° C-arm pair, kept when the two marker lines cross at 30° or
    more in both images (the wrist faces the beam; edge-on, the image intersection degrades to
    millimetres: up to ~20 mm below 5°). Noise-free the rotations differ by the file's l2 being
    0.03° off y (0.11° with the literal 17°); the origins by up to ~0.3 mm, because the two marker
    lines are skew by up to 0.1 mm, so the two images' intersections are not views of one point.
    With 0.05 mm of triangulation noise per marker both stay within the bounds below.
    """
    rng = np.random.default_rng(43)
    P1, P2 = _c_arm_views()
    M = wrist_marker_centres(markers)
    worst_deg = worst_mm = 0.0
    kept = 0
    while kept < 20:
        T_true = np.eye(4)
        T_true[:3, :3] = Rotation.random(random_state=rng).as_matrix()
        T_true[:3, 3] = rng.uniform(-40, 40, 3) + [0, 0, 60]
        world = transform_points(T_true, M) + rng.normal(0, noise_mm, size=(4, 3)) * (noise_mm > 0)
        if min(_image_line_angle_deg(P, world) for P in (P1, P2)) < 30.0:
            continue
        kept += 1
        T_fit, rms = rigid_fit(M, world)
        gyro = _thesis_gyro_centre(P1, P2, world)
        for tilt in (marker_tilt_deg(markers), THESIS_TILT_DEG):
            T_thesis = thesis_wrist_frame(world, gyro, tilt)
            worst_deg = max(worst_deg, _rotation_angle_deg(T_fit[:3, :3], T_thesis[:3, :3]))
            worst_mm = max(worst_mm, float(np.linalg.norm(T_fit[:3, 3] - T_thesis[:3, 3])))
        assert _rotation_angle_deg(T_fit[:3, :3], T_true[:3, :3]) < (1e-8 if noise_mm == 0 else 0.3)
        assert rms < 1e-9 + 3 * noise_mm
    assert worst_deg < 0.5
    assert worst_mm < 0.5 + 6 * noise_mm


def test_line_intersection_2d():
    np.testing.assert_allclose(line_intersection_2d([[0, 0], [2, 2]], [[0, 2], [2, 0]]), [1, 1], atol=1e-12)
    # nearly parallel lines still meet where they should (1e-3 rad apart, crossing at x = 500)
    p = line_intersection_2d([[0, 0], [1000, 0]], [[0, -0.5], [1000, 0.5]])
    np.testing.assert_allclose(p, [500.0, 0.0], atol=1e-6)
    with pytest.raises(DegenerateConfigurationError, match="parallel"):
        line_intersection_2d([[0, 0], [1, 0]], [[0, 1], [5, 1]])
    with pytest.raises(DegenerateConfigurationError, match="coincide"):
        line_intersection_2d([[3, 3], [3, 3]], [[0, 1], [5, 1]])
    with pytest.raises(PlannerError, match=r"\(2, 2\)"):
        line_intersection_2d([[0, 0, 0], [1, 0, 0]], [[0, 1], [5, 1]])


def test_world_point_to_base_matches_pytransform3d_transform_manager():
    rng = np.random.default_rng(44)
    arm = load_arm()
    T_base_wrist = forward_kinematics(arm, [10.0, 30.0, -70.0, 40.0, 20.0])
    T_world_wrist = _random_rigid(rng)
    manager = TransformManager()
    manager.add_transform("wrist", "world", T_world_wrist)  # wrist2world
    manager.add_transform("wrist", "base", T_base_wrist)  # wrist2base
    world_points = rng.uniform(-100, 100, size=(10, 3))
    np.testing.assert_allclose(
        transform_points(T_base_world(T_world_wrist, T_base_wrist), world_points),
        pt.transform(manager.get_transform("world", "base"), np.c_[world_points, np.ones(10)])[:, :3],
        atol=1e-9,
    )
    # the gyro-centre (wrist origin) registered in the world lands on the FK gyro-centre
    np.testing.assert_allclose(
        transform_points(T_base_world(T_world_wrist, T_base_wrist), T_world_wrist[:3, 3]),
        T_base_wrist[:3, 3],
        atol=1e-9,
    )
