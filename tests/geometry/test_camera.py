"""Camera model: projection, DLT, decomposition, against OpenCV and the VGG Merton College data."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from planner3d.errors import DegenerateConfigurationError, PlannerError
from planner3d.geometry.camera import (
    decompose_projection,
    dlt_camera,
    normalising_transform,
    project,
    projection_from_krc,
)


def random_camera(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A well-conditioned random finite camera looking at the origin from 500-1500 mm."""
    f = rng.uniform(800, 4000)
    K = np.array(
        [
            [f, rng.uniform(-5, 5), rng.uniform(400, 900)],
            [0, f * rng.uniform(0.9, 1.1), rng.uniform(300, 700)],
            [0, 0, 1],
        ]
    )
    R, _ = cv2.Rodrigues(rng.normal(size=3) * 0.8)
    C = -R.T @ np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(500, 1500)])
    return K, R, C


def test_project_matches_cv2_projectpoints():
    rng = np.random.default_rng(1)
    for _ in range(20):
        K, R, C = random_camera(rng)
        K[0, 1] = 0.0  # cv2.projectPoints has no skew term
        X = rng.uniform(-100, 100, (50, 3))
        expected, _ = cv2.projectPoints(X, cv2.Rodrigues(R)[0], -R @ C, K, None)
        got = project(projection_from_krc(K, R, C), X)
        np.testing.assert_allclose(got, expected[:, 0], rtol=1e-9, atol=1e-9)


def test_decomposition_matches_cv2_and_sign_conventions():
    rng = np.random.default_rng(2)
    for _ in range(20):
        K, R, C = random_camera(rng)
        P = projection_from_krc(K, R, C) * rng.choice([-1, 1]) * rng.uniform(1e-3, 1e3)
        K2, R2, C2 = decompose_projection(P)
        k_cv, r_cv, c_cv, *_ = cv2.decomposeProjectionMatrix(P)
        np.testing.assert_allclose(C2, (c_cv[:3] / c_cv[3])[:, 0], rtol=1e-6, atol=1e-6)
        # OpenCV's K may carry negative diagonal entries for a negatively scaled P; ours never
        signs = np.sign(np.diag(k_cv))
        np.testing.assert_allclose(K2, (k_cv * signs) / (k_cv[2, 2] * signs[2]), rtol=1e-6, atol=1e-6)
        assert np.all(np.diag(K2) > 0) and np.linalg.det(R2) == pytest.approx(1.0)
        np.testing.assert_allclose(K2, K, rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(R2, R, atol=1e-9)


def test_dlt_recovers_exact_camera():
    rng = np.random.default_rng(3)
    K, R, C = random_camera(rng)
    P = projection_from_krc(K, R, C)
    X = rng.uniform(-80, 80, (35, 3))
    P_est = dlt_camera(X, project(P, X))
    np.testing.assert_allclose(P_est / P_est[2, 3], P / P[2, 3], rtol=1e-6)


def test_normalisation_meets_hartley_conditions():
    rng = np.random.default_rng(4)
    for d in (2, 3):
        pts = rng.uniform(0, 1000, (40, d))
        T = normalising_transform(pts)
        n = (np.c_[pts, np.ones(40)] @ T.T)[:, :d]
        np.testing.assert_allclose(n.mean(axis=0), 0, atol=1e-9)
        assert np.linalg.norm(n, axis=1).mean() == pytest.approx(np.sqrt(d))


def test_dlt_refuses_too_few_points():
    with pytest.raises(PlannerError, match="at least 6 points"):
        dlt_camera(np.random.rand(5, 3), np.random.rand(5, 2))


def test_dlt_refuses_coplanar_points():
    rng = np.random.default_rng(5)
    X = np.c_[rng.uniform(-50, 50, (20, 2)), np.zeros(20)]
    with pytest.raises(DegenerateConfigurationError, match="coplanar"):
        dlt_camera(X, rng.uniform(0, 1000, (20, 2)))


def test_dlt_refuses_collinear_points():
    t = np.linspace(0, 1, 10)[:, None]
    with pytest.raises(DegenerateConfigurationError, match="collinear"):
        dlt_camera(t * [1.0, 2.0, 3.0], np.random.rand(10, 2))


def test_dlt_refuses_mismatched_counts():
    with pytest.raises(PlannerError, match="one to one"):
        dlt_camera(np.random.rand(8, 3), np.random.rand(7, 2))


@pytest.mark.parametrize("view", [0, 1, 2])
def test_dlt_fits_merton_college_within_0_3_px(merton, view):
    """Real data no one here made: DLT from each view's 3D/2D correspondences."""
    seen = merton.matches[:, view] >= 0
    X = merton.points[seen]
    x = merton.corners[view][merton.matches[seen, view]]
    rms_ours = np.sqrt(np.mean(np.sum((project(dlt_camera(X, x), X) - x) ** 2, axis=1)))
    rms_published = np.sqrt(np.mean(np.sum((project(merton.P[view], X) - x) ** 2, axis=1)))
    assert rms_published < 0.2  # the data's own figure (0.15-0.19 px)
    assert rms_ours < 0.3
    assert rms_ours < 1.1 * rms_published  # the algebraic DLT comes within 10% of the published (geometric) fit


def test_a_zero_left_3x3_is_singular_not_a_linalg_error() -> None:
    """A forged cache camera with P[:, :3] = 0 passed ``det < tol * |M|^3`` (0 < 0) and died in solve."""
    from planner3d.errors import DegenerateConfigurationError
    from planner3d.geometry.camera import decompose_projection

    P = np.hstack([np.zeros((3, 3)), np.ones((3, 1))])
    with pytest.raises(DegenerateConfigurationError, match="singular"):
        decompose_projection(P)
