"""Triangulation against OpenCV, the VGG Merton College data, and noise."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner3d.geometry.camera import project
from planner3d.geometry.triangulation import (
    conditioning,
    reprojection_errors,
    triangulate_dlt,
    triangulate_optimal,
    triangulation_covariance,
)


def cv2_triangulate(P1, P2, x1, x2):
    h = cv2.triangulatePoints(P1, P2, x1.T.copy(), x2.T.copy())
    return (h[:3] / h[3]).T


def test_dlt_and_optimal_match_cv2_on_exact_data(carm_views):
    P1, P2 = carm_views
    X = np.random.default_rng(10).uniform(-90, 90, (500, 3))
    x1, x2 = project(P1, X), project(P2, X)
    expected = cv2_triangulate(P1, P2, x1, x2)
    for method in (triangulate_dlt, triangulate_optimal):
        got = method(P1, P2, x1, x2)
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6 * np.abs(X).max())
        np.testing.assert_allclose(got, X, atol=1e-8)


def test_dlt_is_the_homogeneous_svd_solution_on_noisy_data(carm_views):
    """With noise the DLT's answer depends on the coordinates; in our conditioned coordinates it
    must equal the SVD solution OpenCV computes for the same conditioned cameras and points."""
    P1, P2 = carm_views
    rng = np.random.default_rng(11)
    X = rng.uniform(-90, 90, (500, 3))
    x1 = project(P1, X) + rng.normal(0, 1.0, (500, 2))
    x2 = project(P2, X) + rng.normal(0, 1.0, (500, 2))
    Pn1, Pn2, Kinv1, Kinv2, centre, scale = conditioning(P1, P2)
    xn1 = x1 @ Kinv1[:2, :2].T + Kinv1[:2, 2]
    xn2 = x2 @ Kinv2[:2, :2].T + Kinv2[:2, 2]
    expected = centre + scale * cv2_triangulate(Pn1, Pn2, xn1, xn2)
    np.testing.assert_allclose(triangulate_dlt(P1, P2, x1, x2), expected, atol=1e-6)


def test_optimal_beats_dlt_in_reprojection_error_on_the_35_sphere_object(carm_views, object_points):
    """sigma = 0.5 px on the customer's object in the two nominal C-arm views."""
    P1, P2 = carm_views
    rng = np.random.default_rng(12)
    totals = {"dlt": 0.0, "optimal": 0.0, "cv2": 0.0}
    for _ in range(20):
        x1 = project(P1, object_points) + rng.normal(0, 0.5, (35, 2))
        x2 = project(P2, object_points) + rng.normal(0, 0.5, (35, 2))
        for name, X in (
            ("dlt", triangulate_dlt(P1, P2, x1, x2)),
            ("optimal", triangulate_optimal(P1, P2, x1, x2)),
            ("cv2", cv2_triangulate(P1, P2, x1, x2)),
        ):
            e1, e2 = reprojection_errors(P1, P2, x1, x2, X)
            totals[name] += np.sum(e1**2 + e2**2)
    assert totals["optimal"] < totals["dlt"]
    assert totals["optimal"] < totals["cv2"]


def test_optimal_is_a_minimum_of_the_reprojection_error(carm_views):
    P1, P2 = carm_views
    rng = np.random.default_rng(13)
    X = rng.uniform(-80, 80, (50, 3))
    x1 = project(P1, X) + rng.normal(0, 1.0, (50, 2))
    x2 = project(P2, X) + rng.normal(0, 1.0, (50, 2))
    best = triangulate_optimal(P1, P2, x1, x2)
    cost = lambda Y: sum(e**2 for e in reprojection_errors(P1, P2, x1, x2, Y))
    for _ in range(20):
        assert np.all(cost(best + rng.normal(0, 1e-3, best.shape)) >= cost(best) - 1e-12)


def test_covariance_matches_monte_carlo(carm_views):
    P1, P2 = carm_views
    rng = np.random.default_rng(14)
    X = np.array([[10.0, -20.0, -60.0]])
    sigma = 0.5
    samples = np.array(
        [
            triangulate_optimal(
                P1, P2, project(P1, X) + rng.normal(0, sigma, (1, 2)), project(P2, X) + rng.normal(0, sigma, (1, 2))
            )[0]
            for _ in range(3000)
        ]
    )
    predicted = triangulation_covariance(P1, P2, X, sigma)[0]
    empirical = np.cov(samples.T)
    np.testing.assert_allclose(np.sqrt(np.diag(empirical)), np.sqrt(np.diag(predicted)), rtol=0.08)


@pytest.mark.parametrize("a, b", [(0, 1), (0, 2), (1, 2)])
def test_merton_college_two_view_triangulation_reproduces_p3d(merton, a, b):
    """Published P's and matched corners of two views give back p3d within the data's own noise.

    "The data's own noise": the published P's reproject p3d with sigma ~0.12 px per axis; pushed
    through the triangulation covariance that predicts an RMS 3D scatter, and ours must not exceed
    it by more than 25%. Measured (optimal): views 1-2: 0.0283 units against 0.0293 predicted;
    1-3: 0.0187 vs 0.0176; 2-3: 0.0023 vs 0.0091 (the scene spans ~10-20 units)."""
    both = (merton.matches[:, a] >= 0) & (merton.matches[:, b] >= 0)
    x1 = merton.corners[a][merton.matches[both, a]]
    x2 = merton.corners[b][merton.matches[both, b]]
    X_true = merton.points[both]
    P1, P2 = merton.P[a], merton.P[b]
    residuals = np.concatenate([project(P1, X_true) - x1, project(P2, X_true) - x2])
    sigma_px = np.sqrt(np.mean(residuals**2))
    predicted_rms = np.sqrt(np.mean(np.trace(triangulation_covariance(P1, P2, X_true, sigma_px), axis1=1, axis2=2)))
    for method in (triangulate_optimal, triangulate_dlt):
        X = method(P1, P2, x1, x2)
        rms = np.sqrt(np.mean(np.sum((X - X_true) ** 2, axis=1)))
        assert rms < 1.25 * predicted_rms, method.__name__


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-90, 90), min_size=3, max_size=3))
def test_property_triangulate_of_project_is_identity(point):
    from tests.geometry.conftest import nominal_carm_projection

    P1, P2 = nominal_carm_projection(0, 0), nominal_carm_projection(20, 40)
    X = np.array([point])
    for method in (triangulate_dlt, triangulate_optimal):
        np.testing.assert_allclose(method(P1, P2, project(P1, X), project(P2, X)), X, atol=1e-7)
