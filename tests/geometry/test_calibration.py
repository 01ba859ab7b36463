"""One-view calibration: the thesis loop, the joint refinement, and the models against each other."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.geometry.calibration import calibrate_thesis_loop, calibrate_view
from planner3d.geometry.camera import project
from planner3d.geometry.distortion import ThesisRadial

CENTRE = (639.5, 511.5)


def intensifier_truth(corrected: np.ndarray) -> np.ndarray:
    """A distortion neither model contains: pincushion of a spherical input screen (tan law),
    an S-curve rotation growing with r^3, and a centre 10 px off the image centre."""
    c = np.array([647.0, 505.0])
    d = corrected - c
    r = np.linalg.norm(d, axis=1, keepdims=True)
    screen = 1300.0
    r_raw = screen * np.tan(r / screen)
    phi = 0.035 * (r[:, 0] / 500.0) ** 3
    rotated = np.stack(
        [np.cos(phi) * d[:, 0] - np.sin(phi) * d[:, 1], np.sin(phi) * d[:, 0] + np.cos(phi) * d[:, 1]], axis=1
    )
    return c + rotated * np.divide(r_raw, r, out=np.ones_like(r), where=r > 0)


def held_out_points(n: int = 400) -> np.ndarray:
    """Points filling the calibration object's volume (a 160 mm cube under the top level)."""
    return np.random.default_rng(99).uniform([-75, -75, -165], [75, 75, 5], (n, 3))


def held_out_rms(calibration, P_true, truth, X_object=None) -> float:
    """RMS raw-image error on held-out points of the object's volume that image inside the
    region the calibration spheres cover (no extrapolation beyond the outermost sphere)."""
    X = held_out_points()
    if X_object is not None:
        reach = np.linalg.norm(project(P_true, X_object) - CENTRE, axis=1).max()
        X = X[np.linalg.norm(project(P_true, X) - CENTRE, axis=1) <= reach]
    return float(np.sqrt(np.mean(np.sum((calibration.project_raw(X) - truth(project(P_true, X))) ** 2, axis=1))))


@pytest.mark.parametrize("view", [0, 1])
def test_richer_model_beats_the_thesis_model_on_intensifier_distortion(carm_views, object_points, view):
    P = carm_views[view]
    rng = np.random.default_rng(30 + view)
    raw = intensifier_truth(project(P, object_points)) + rng.normal(0, 0.1, (35, 2))
    thesis = calibrate_view(object_points, raw, CENTRE, model="thesis_radial")
    richer = calibrate_view(object_points, raw, CENTRE, model="intensifier")
    e_thesis = held_out_rms(thesis, P, intensifier_truth, object_points)
    e_richer = held_out_rms(richer, P, intensifier_truth, object_points)
    # measured: thesis model 1.8 px (0 deg) and 2.6 px (20 deg), richer model 0.08-0.13 px
    assert e_richer < 0.2 * e_thesis
    assert e_richer < 0.2  # px, across the region the calibration spheres cover
    assert richer.rms_px < thesis.rms_px


def test_thesis_loop_recovers_a_thesis_radial_distortion(carm_views, object_points):
    P = carm_views[0]
    truth = ThesisRadial(CENTRE, -3.0e-5, -1.1e-7)
    raw = truth.to_raw(project(P, object_points))
    fitted = calibrate_thesis_loop(object_points, raw, CENTRE)
    assert fitted.rms_px < 1e-4
    X = held_out_points()
    np.testing.assert_allclose(fitted.project_raw(X), truth.to_raw(project(P, X)), atol=1e-3)


def test_joint_refinement_improves_on_the_thesis_loop_with_noise(carm_views, object_points):
    """The loop fits P to corrected points (biased by the noise's passage through the model);
    refining in the raw image, where the noise is, must not be worse on held-out points."""
    P = carm_views[1]
    truth = ThesisRadial(CENTRE, -3.0e-5, -1.1e-7)
    errors_loop, errors_refined = [], []
    for seed in range(5):
        raw = truth.to_raw(project(P, object_points)) + np.random.default_rng(seed).normal(0, 0.3, (35, 2))
        loop = calibrate_thesis_loop(object_points, raw, CENTRE)
        refined = calibrate_view(object_points, raw, CENTRE, model="thesis_radial")
        errors_loop.append(held_out_rms(loop, P, truth.to_raw, object_points))
        errors_refined.append(held_out_rms(refined, P, truth.to_raw, object_points))
    assert np.mean(errors_refined) <= np.mean(errors_loop) * 1.02


def test_robust_loss_resists_a_misdetected_sphere(carm_views, object_points):
    P = carm_views[0]
    raw = intensifier_truth(project(P, object_points)) + np.random.default_rng(40).normal(0, 0.1, (35, 2))
    raw[7] += [6.0, -4.0]  # one centre pulled off by a neighbouring blob
    robust = calibrate_view(object_points, raw, CENTRE, loss="soft_l1", loss_scale_px=0.5)
    plain = calibrate_view(object_points, raw, CENTRE, loss="linear")
    assert held_out_rms(robust, P, intensifier_truth, object_points) < held_out_rms(
        plain, P, intensifier_truth, object_points
    )
    assert np.linalg.norm(robust.residuals_px[7]) > 4.0  # the outlier stays visible in the residuals


def test_calibration_refuses_bad_input(object_points):
    with pytest.raises(PlannerError, match="unknown distortion model"):
        calibrate_view(object_points, np.zeros((35, 2)), CENTRE, model="fisheye")
    with pytest.raises(PlannerError, match="one to one"):
        calibrate_view(object_points, np.zeros((34, 2)), CENTRE)
    with pytest.raises(PlannerError, match="at least 6"):
        calibrate_view(object_points[:5], np.zeros((5, 2)), CENTRE)


def _brute_force_held_out(X, x, local: bool) -> np.ndarray:
    """(N, 2) each sphere's residual with the view refitted without it: the oracle of the closed form."""
    out = []
    for i in range(len(X)):
        keep = np.arange(len(X)) != i
        view = calibrate_view(X[keep], x[keep], CENTRE, local_residual=local)
        out.append(view.project_raw(X[i : i + 1])[0] - x[i])
    return np.array(out)


def test_held_out_residuals_match_refitting_without_each_sphere(carm_views, object_points):
    """The closed-form leave-one-out residuals of the parametric fit against N refits (linearised:
    within a hundredth of a pixel), and well above the in-fit residuals."""
    P = carm_views[1]
    raw = intensifier_truth(project(P, object_points)) + np.random.default_rng(5).normal(0, 0.15, (35, 2))
    view = calibrate_view(object_points, raw, CENTRE, local_residual=False)
    brute = _brute_force_held_out(object_points, raw, False)
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    assert rms(view.held_out_residuals_px - brute) < 0.01
    assert view.held_out_rms_px > 1.2 * view.rms_px


def test_held_out_residuals_with_the_local_spline_track_refitting(carm_views, object_points):
    """With a local field the spline fits the spheres to a few hundredths in sample; its closed-form
    held-out RMS (r_i / (1 - H_ii) composed with the refinement's hat) is within 30 % of N refits."""
    P = carm_views[0]
    corrected = project(P, object_points)
    local = 0.3 * np.column_stack([np.sin(corrected[:, 0] / 90.0), np.cos(corrected[:, 1] / 110.0)])
    raw = intensifier_truth(corrected) + local + np.random.default_rng(6).normal(0, 0.05, (35, 2))
    view = calibrate_view(object_points, raw, CENTRE)
    assert type(view.distortion).__name__ == "LocalResidualSpline"
    brute = _brute_force_held_out(object_points, raw, True)
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    assert abs(view.held_out_rms_px - rms(brute)) < 0.3 * rms(brute)
    assert view.held_out_rms_px > 2 * view.rms_px
