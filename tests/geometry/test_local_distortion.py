"""The local residual spline against SciPy's RBFInterpolator and brute-force leave-one-out, and as a DistortionModel."""

from __future__ import annotations

import json

import numpy as np
from scipy.interpolate import RBFInterpolator

from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.geometry.local_distortion import (
    LocalResidualSpline,
    _basis,
    fit_local_residual,
    loo_residuals,
    model_from_dict,
    smoothing_spline,
)

RNG = np.random.default_rng(12)
BASE = IntensifierDistortion((641.0, 509.0), 500.0, (0.04, 0.004, 0.0), (0.004, 0.001), (0.3, -0.2))


def smooth_field(x: np.ndarray) -> np.ndarray:
    """A smooth 0.3 px local field over the image (the oracle the spline should recover), (N, 2)."""
    u = (x - 640.0) / 200.0
    return 0.3 * np.column_stack([np.sin(u[:, 0] + 0.5 * u[:, 1]), np.cos(0.7 * u[:, 0] - u[:, 1])])


def sphere_like_points(n: int = 35) -> np.ndarray:
    angle, radius = RNG.uniform(0, 2 * np.pi, n), 460.0 * np.sqrt(RNG.uniform(0, 1, n))
    return np.column_stack([640.0 + radius * np.cos(angle), 512.0 + radius * np.sin(angle)])


def test_spline_and_hat_matrix_match_scipy_and_brute_force_leave_one_out() -> None:
    u = RNG.uniform(-1, 1, (30, 2))
    y = RNG.normal(0, 0.3, (30, 2))
    for smoothing in (1e-4, 1e-2, 1.0):
        w, a, H = smoothing_spline(u, y, smoothing)
        q = RNG.uniform(-1.2, 1.2, (50, 2))
        K, P = _basis(q, u)
        expected = RBFInterpolator(u, y, kernel="thin_plate_spline", smoothing=smoothing, degree=1)(q)
        np.testing.assert_allclose(K @ w + P @ a, expected, atol=1e-9)
        loo = loo_residuals(y, H)
        for i in (0, 7, 29):
            keep = np.arange(30) != i
            held = RBFInterpolator(u[keep], y[keep], kernel="thin_plate_spline", smoothing=smoothing, degree=1)(
                u[i : i + 1]
            )[0]
            np.testing.assert_allclose(loo[i], y[i] - held, atol=1e-8)


def test_fit_recovers_a_smooth_local_field_and_round_trips_through_json() -> None:
    corrected = sphere_like_points()
    measured = BASE.to_raw(corrected) + smooth_field(corrected) + RNG.normal(0, 0.03, corrected.shape)
    model = fit_local_residual(BASE, corrected, BASE.to_raw(corrected) - measured, 500.0)
    assert isinstance(model, LocalResidualSpline)
    assert model.loo_rms_px < 0.5 * model.loo_rms_base_px
    check = sphere_like_points(200)
    truth = BASE.to_raw(check) + smooth_field(check)
    inside = np.linalg.norm(check - [640, 512], axis=1) < 400  # interpolation, not extrapolation
    error = np.linalg.norm(model.to_raw(check) - truth, axis=1)[inside]
    assert np.sqrt(np.mean(error**2)) < 0.1  # the field is 0.3 px: most of it is recovered
    raw = model.to_raw(check)
    np.testing.assert_allclose(model.to_corrected(raw), check, atol=1e-8)
    rebuilt = model_from_dict(json.loads(json.dumps(model.to_dict())))
    assert rebuilt == model
    np.testing.assert_allclose(rebuilt.to_raw(check), raw, atol=1e-12)


def test_pure_noise_gets_no_local_model() -> None:
    """Residuals that are detection noise only: no smoothing predicts held-out points better than nothing."""
    corrected = sphere_like_points()
    noise = RNG.normal(0, 0.05, corrected.shape)
    model = fit_local_residual(BASE, corrected, noise - noise.mean(axis=0), 500.0)
    if isinstance(model, LocalResidualSpline):  # a very smooth spline may still win by a hair
        assert model.loo_rms_px > 0.95 * model.loo_rms_base_px
