"""The target-view refinement against a known re-positioning of the second view."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import project
from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_projection
from planner3d.geometry.distortion import ThesisRadial
from planner3d.geometry.markers import wrist_marker_centres
from planner3d.geometry.transforms import invert_rigid, rigid_fit, transform_points
from planner3d.geometry.triangulation import triangulate_optimal
from planner3d.io.marker_files import read_wrist_markers
from planner3d.targeting.view_refinement import refine_target_views


def moved(P: np.ndarray, rotation_deg: np.ndarray, translation_mm: np.ndarray) -> np.ndarray:
    """P of a camera whose world is moved rigidly (what re-positioning the C does)."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.radians(rotation_deg))[0]
    T[:3, 3] = translation_mm
    return P @ T


def test_refinement_removes_most_of_a_relative_repositioning_error(hardware_dir):
    markers = wrist_marker_centres(read_wrist_markers(hardware_dir / "wrist_markers.csv"))
    geometry = CArmGeometry()
    P1, P2 = carm_projection(geometry, CArmPose(0.0, 0.0)), carm_projection(geometry, CArmPose(20.0, 40.0))
    calibrated = [ViewCalibration(P, ThesisRadial((639.5, 511.5)), np.zeros((0, 2)), "test") for P in (P1, P2)]
    rng = np.random.default_rng(1)
    lateral_plain, lateral_refined = [], []
    for _ in range(10):
        T_world_wrist = np.eye(4)
        T_world_wrist[:3, :3] = cv2.Rodrigues(rng.normal(0, 0.3, 3))[0]
        T_world_wrist[:3, 3] = rng.uniform(-30, 30, 3) + [0, 0, 40]
        points = transform_points(
            T_world_wrist, np.array([[-40.0, 0.0, 0.0], [-50.0, 1.0, 3.0]])
        )  # entry, target along -x
        markers_world = transform_points(T_world_wrist, markers)
        true_P2 = moved(P2, rng.normal(0, 0.5, 3), rng.normal(0, 1.0, 3))
        m1, m2 = project(P1, markers_world), project(true_P2, markers_world)
        p1, p2 = project(P1, points), project(true_P2, points)
        X_markers = triangulate_optimal(P1, P2, m1, m2)
        X_points = triangulate_optimal(P1, P2, p1, p2)
        T_plain, _ = rigid_fit(markers, X_markers)
        refined = refine_target_views(*calibrated, markers, m1, m2, p1, p2, X_points, X_markers)
        truth = transform_points(invert_rigid(T_world_wrist), points)
        plain = transform_points(invert_rigid(T_plain), X_points)
        ours = transform_points(invert_rigid(refined.T_world_wrist), refined.points_world_mm)
        lateral_plain.append(np.linalg.norm((plain - truth)[:, 1:], axis=1).max())  # across the needle (wrist y, z)
        lateral_refined.append(np.linalg.norm((ours - truth)[:, 1:], axis=1).max())
        assert refined.marker_rms_px < 0.5
    assert np.mean(lateral_refined) < 0.5 * np.mean(lateral_plain)


def test_whitening_is_the_square_root_of_the_picks_inverse_covariance():
    """Detection noise on the diagonal plus the calibration's error, correlated between picks close
    together (a smooth misfit moves them together) and not between picks far apart."""
    from planner3d.targeting.view_refinement import (
        CALIBRATION_CORRELATION_PX,
        WEIGHTINGS,
        calibration_sigma_px,
        whitening,
    )

    P = carm_projection(CArmGeometry(), CArmPose(0.0, 0.0))
    view = ViewCalibration(P, ThesisRadial((639.5, 511.5)), np.random.default_rng(4).normal(0.0, 0.25, (35, 2)), "test")
    picks = np.array([[600.0, 500.0], [610.0, 505.0], [900.0, 300.0], [605.0, 495.0], [650.0, 520.0]])
    w = WEIGHTINGS["refined"]
    C = np.linalg.inv(whitening(w, view, picks, 4).T @ whitening(w, view, picks, 4))
    sigma = calibration_sigma_px(view)
    assert 0.15 < sigma < 0.35  # about the residuals' RMS per coordinate, inflated for the fitted parameters
    np.testing.assert_allclose(
        np.diag(C), [w.marker_sigma_px**2 + sigma**2] * 4 + [w.point_sigma_px**2 + sigma**2], rtol=1e-9
    )
    d = np.linalg.norm(picks[0] - picks[1])
    np.testing.assert_allclose(C[0, 1], sigma**2 * np.exp(-0.5 * d**2 / CALIBRATION_CORRELATION_PX**2), rtol=1e-9)
    assert C[0, 2] < 0.02 * sigma**2  # 360 px apart: nearly independent
    W = whitening(replace(w, correlation_px=None), view, picks, 4)
    np.testing.assert_allclose(np.linalg.inv(W.T @ W), np.diag(np.diag(C)), atol=1e-12)  # independent errors


def test_the_calibrations_predicted_error_is_its_held_out_figure():
    """With held-out residuals (issue 21.2) the predicted error is their RMS per coordinate, not
    the in-fit residuals' (here 0.1 px in the fit, 0.4 px held out, as a spline that fits the
    spheres closely but not the field between them)."""
    from planner3d.targeting.view_refinement import calibration_sigma_px

    P = carm_projection(CArmGeometry(), CArmPose(0.0, 0.0))
    rng = np.random.default_rng(5)
    in_fit, held = rng.normal(0.0, 0.1, (35, 2)), rng.normal(0.0, 0.4, (35, 2))
    view = ViewCalibration(P, ThesisRadial((639.5, 511.5)), in_fit, "test", held)
    np.testing.assert_allclose(calibration_sigma_px(view), np.sqrt(np.mean(np.sum(held**2, axis=1)) / 2), rtol=1e-12)
    assert calibration_sigma_px(replace(view, held_out_residuals_px=None)) < 0.15  # the in-fit figure, inflated
