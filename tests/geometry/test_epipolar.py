"""Epipolar geometry against OpenCV, the VGG data, and the distortion model."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import camera_centre, project, to_homogeneous
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.geometry.epipolar import (
    epipolar_curve,
    epipolar_lines,
    epipoles,
    fundamental_from_projections,
    point_line_distance,
    symmetric_epipolar_distance,
)
from planner3d.geometry.stereo import epipolar_curve_of_pick, snap_to_epipolar_line


def test_lines_match_cv2_compute_correspond_epilines(carm_views):
    P1, P2 = carm_views
    F = fundamental_from_projections(P1, P2)
    x1 = project(P1, np.random.default_rng(20).uniform(-80, 80, (40, 3)))
    ours = epipolar_lines(F, x1)
    theirs = cv2.computeCorrespondEpilines(x1.reshape(-1, 1, 2), 1, F).reshape(-1, 3)
    theirs *= np.sign(np.sum(ours * theirs, axis=1, keepdims=True))
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-9)
    ours_back = epipolar_lines(F.T, project(P2, np.zeros((1, 3))))
    theirs_back = cv2.computeCorrespondEpilines(project(P2, np.zeros((1, 3))).reshape(-1, 1, 2), 2, F).reshape(-1, 3)
    np.testing.assert_allclose(np.abs(ours_back), np.abs(theirs_back), rtol=1e-6, atol=1e-9)


def test_corresponding_points_satisfy_the_epipolar_constraint(carm_views):
    P1, P2 = carm_views
    X = np.random.default_rng(21).uniform(-80, 80, (100, 3))
    F = fundamental_from_projections(P1, P2)
    assert np.abs(symmetric_epipolar_distance(F, project(P1, X), project(P2, X))).max() < 1e-8
    assert np.linalg.matrix_rank(F, tol=1e-9) == 2


def test_epipoles_are_the_images_of_the_other_source(carm_views):
    P1, P2 = carm_views
    e1, e2 = epipoles(fundamental_from_projections(P1, P2))
    for e, P, C in ((e2, P2, camera_centre(P1)), (e1, P1, camera_centre(P2))):
        image_of_source = P @ to_homogeneous(C[None])[0]
        np.testing.assert_allclose(np.cross(e, image_of_source / np.linalg.norm(image_of_source)), 0, atol=1e-9)


def test_merton_college_corners_lie_on_their_epipolar_lines(merton):
    """F from two published P's puts corresponding corners within 1 px RMS of their lines."""
    F = fundamental_from_projections(merton.P[0], merton.P[1])
    both = (merton.matches[:, 0] >= 0) & (merton.matches[:, 1] >= 0)
    x1 = merton.corners[0][merton.matches[both, 0]]
    x2 = merton.corners[1][merton.matches[both, 1]]
    distances = point_line_distance(epipolar_lines(F, x1), x2)
    assert np.sqrt(np.mean(distances**2)) < 1.0
    # convention test: the transposed F (views swapped) must not explain the matches
    swapped = point_line_distance(epipolar_lines(F.T, x1), x2)
    assert np.sqrt(np.mean(swapped**2)) > 10 * np.sqrt(np.mean(distances**2))


def view_with_distortion(P: np.ndarray) -> ViewCalibration:
    model = IntensifierDistortion((645.0, 505.0), 500.0, (0.05, 0.01, 0.0), (0.03, 0.01), (0.4, -0.3))
    return ViewCalibration(P, model, np.zeros((0, 2)), "test")


def test_epipolar_curve_is_the_distorted_line(carm_views):
    P1, P2 = carm_views
    view1, view2 = view_with_distortion(P1), view_with_distortion(P2)
    X = np.array([[15.0, -25.0, -70.0]])
    pick_raw = view1.project_raw(X)[0]
    curve = epipolar_curve_of_pick(view1, view2, pick_raw, (1280, 1024), samples=2000)
    assert len(curve) > 100
    line = epipolar_lines(fundamental_from_projections(P1, P2), view1.distortion.to_corrected(pick_raw[None]))[0]
    on_line = point_line_distance(np.repeat(line[None], len(curve), 0), view2.distortion.to_corrected(curve))
    assert np.abs(on_line).max() < 1e-6
    # the true corresponding raw point lies on the (densely sampled) curve
    true_raw = view2.project_raw(X)[0]
    assert np.min(np.linalg.norm(curve - true_raw, axis=1)) < 0.5
    # and the curve really is curved: its raw points leave the straight chord
    chord = curve[-1] - curve[0]
    normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
    assert np.abs((curve - curve[0]) @ normal).max() > 1.0
    assert np.all((curve >= -0.5) & (curve <= [1279.5, 1023.5]))


def test_epipolar_curve_missing_the_image_is_empty():
    curve = epipolar_curve(np.array([0.0, 1.0, 5000.0]), view_with_distortion(np.eye(3, 4)).distortion, (1280, 1024))
    assert curve.shape == (0, 2)


def test_snap_moves_a_click_onto_the_curve(carm_views):
    P1, P2 = carm_views
    view1, view2 = view_with_distortion(P1), view_with_distortion(P2)
    X = np.array([[-30.0, 10.0, -100.0]])
    pick = view1.project_raw(X)[0]
    truth = view2.project_raw(X)[0]
    snapped, distance = snap_to_epipolar_line(view1, view2, pick, truth + [3.0, -4.0])
    line = epipolar_lines(fundamental_from_projections(P1, P2), view1.distortion.to_corrected(pick[None]))
    assert abs(point_line_distance(line, view2.distortion.to_corrected(snapped[None]))[0]) < 1e-8
    assert distance == pytest.approx(
        abs(point_line_distance(line, view2.distortion.to_corrected((truth + [3.0, -4.0])[None]))[0])
    )
    assert np.linalg.norm(snapped - truth) < 5.0
