"""Calibration of one C-arm view from a calibration object (thesis Sections 3.2.5, 6.1.3-6.1.4).

Two stages:

1. ``calibrate_thesis_loop``: the thesis's loop (Van der Merwe's algorithm, Section 3.2.5): the
   radial coefficients (k1, k2) are optimised by least squares; each evaluation corrects the
   measured centres, fits P by the normalised DLT and measures the back-projection error.
2. ``refine_view``: a joint non-linear refinement of P (as K, R, C) and the distortion
   parameters together, minimising the reprojection error in the *raw* image (where the
   measurement noise lives) with a robust loss, started from stage 1.
3. ``local_distortion.fit_local_residual``: a smoothing thin-plate spline over the spheres'
   remaining residuals (the intensifier's local distortion), its smoothing chosen by
   leave-one-out cross-validation.

``calibrate_view`` runs both and is what the planner uses.

Held-out residuals: each sphere's back-projection as it would be predicted with that sphere left
out of the fit, without refitting: for a linear(ised) smoother x_hat = H x of the measured raw
centres, deleting sphere i's two coordinates gives the held-out residual (I - H_ii)^-1 e_i (H_ii
its 2 x 2 diagonal block, e_i its in-fit residual; Cook & Weisberg 1982). H is the joint
refinement's Gauss-Newton hat matrix J (J^T W J)^-1 J^T W (W the robust loss's weights at the
solution), composed with the local spline's smoothing matrix S as H + S (I - H).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.optimize

from planner3d.errors import PlannerError
from planner3d.geometry.camera import (
    decompose_projection,
    dlt_camera,
    from_homogeneous,
    normalise_projection,
    project,
    to_homogeneous,
)
from planner3d.geometry.checks import check_points, check_same_count
from planner3d.geometry.distortion import DistortionModel, IntensifierDistortion, ThesisRadial
from planner3d.geometry.local_distortion import (
    DEFAULT_CRITERION,
    LocalResidualSpline,
    fit_local_residual,
    spline_hat_matrix,
)
from planner3d.geometry.optimise import require_converged
from planner3d.geometry.transforms import matrix_from_rotvec, rotvec_from_matrix

Array = npt.NDArray[np.float64]

#: Distortion models ``calibrate_view`` can fit, by name.
MODELS = (ThesisRadial.name, IntensifierDistortion.name)

#: Prior on the free distortion centre: its distance from the nominal centre, 1 sigma, px.
CENTRE_PRIOR_SIGMA_PX = 40.0


@dataclass(frozen=True, eq=False)
class ViewCalibration:
    """One calibrated view.

    Attributes:
        P: shape (3, 4), world (mm) -> corrected pixels, unit norm, det(P[:, :3]) > 0.
        distortion: the raw <-> corrected pixel map.
        residuals_px: shape (N, 2), reprojection residual in the raw image, predicted - measured.
        method: how it was obtained (``"thesis_loop"`` or ``"joint_refinement"``).
        held_out_residuals_px: shape (N, 2), each sphere's residual with it held out of the fit
            (module docstring), predicted - measured, px; None where not measured.
    """

    P: Array
    distortion: DistortionModel
    residuals_px: Array
    method: str
    held_out_residuals_px: Array | None = None

    @property
    def held_out_rms_px(self) -> float | None:
        """Root-mean-square held-out residual in the raw image, px (None where not measured)."""
        if self.held_out_residuals_px is None:
            return None
        return float(np.sqrt(np.mean(np.sum(self.held_out_residuals_px**2, axis=1))))

    @property
    def rms_px(self) -> float:
        """Root-mean-square reprojection error in the raw image, px."""
        return float(np.sqrt(np.mean(np.sum(self.residuals_px**2, axis=1))))

    def project_raw(self, X_world: npt.ArrayLike) -> Array:
        """World points (N, 3) mm -> raw (distorted) pixels (N, 2)."""
        return self.distortion.to_raw(project(self.P, X_world))


def calibrate_view(
    X_world: npt.ArrayLike,
    x_raw: npt.ArrayLike,
    centre_px: npt.ArrayLike,
    model: str = IntensifierDistortion.name,
    radius_px: float = 500.0,
    loss: str = "soft_l1",
    loss_scale_px: float = 1.0,
    local_residual: bool | None = None,
    local_criterion: str = DEFAULT_CRITERION,
) -> ViewCalibration:
    """Calibrate one view: the thesis loop, the joint refinement with the chosen model, then the
    local residual spline (``local_distortion``).

    Args:
        X_world: shape (N, 3), N >= 6, sphere centres from the object file, mm.
        x_raw: shape (N, 2), their detected centres in the raw image, px.
        centre_px: shape (2,), the nominal distortion centre (the viewing circle's centre), px.
        model: ``"thesis_radial"`` or ``"intensifier"``.
        radius_px: the viewing circle's radius, px (normalises the intensifier model's radius).
        loss: a ``scipy.optimize.least_squares`` loss (``"linear"``, ``"soft_l1"``, ``"huber"``...).
        loss_scale_px: the robust loss's inlier scale, px.
        local_residual: add the local residual spline (default: for the intensifier model; the
            thesis's radial model stays as the thesis has it).
        local_criterion: how the spline's smoothing is chosen (``local_distortion.CRITERIA``).
    """
    if model not in MODELS:
        raise PlannerError(f"unknown distortion model {model!r} (expected one of {', '.join(MODELS)})")
    X_world = check_points(X_world, 3, "X_world", min_count=6)
    x_raw = check_points(x_raw, 2, "x_raw", min_count=6)
    check_same_count(X_world, x_raw, "X_world", "x_raw")
    start = calibrate_thesis_loop(X_world, x_raw, centre_px, radius_px)
    if model == IntensifierDistortion.name:
        start = ViewCalibration(
            start.P, intensifier_from_thesis(start.distortion, radius_px), start.residuals_px, start.method
        )
    refined, hat = _refine(X_world, x_raw, start, loss=loss, loss_scale_px=loss_scale_px)
    if not (model == IntensifierDistortion.name if local_residual is None else local_residual):
        return refined
    corrected = project(refined.P, X_world)
    distortion = fit_local_residual(
        refined.distortion, corrected, refined.residuals_px, radius_px, criterion=local_criterion
    )
    residuals = distortion.to_raw(corrected) - x_raw
    if isinstance(distortion, LocalResidualSpline):
        S = np.kron(spline_hat_matrix(distortion), np.eye(2))  # the spline acts on x and y alike
        hat = hat + S @ (np.eye(len(hat)) - hat)
    return ViewCalibration(refined.P, distortion, residuals, refined.method, held_out_residuals(residuals, hat))


def held_out_residuals(residuals_px: Array, hat: Array) -> Array:
    """(N, 2) held-out residuals from in-fit ones (N, 2) and the hat matrix (2N, 2N) of the
    measured coordinates, interleaved x0, y0, x1, ... (module docstring): (I - H_ii)^-1 e_i."""
    n = len(residuals_px)
    blocks = hat.reshape(n, 2, n, 2)[np.arange(n), :, np.arange(n), :]  # (n, 2, 2) diagonal blocks
    return np.linalg.solve(np.eye(2) - blocks, residuals_px[..., None])[..., 0]


def robust_weights(residuals: Array, loss: str, scale: float) -> Array:
    """The IRLS weights rho'(z) (same shape) of ``least_squares``'s robust losses at the residuals, z = (r/scale)^2."""
    z = (residuals / scale) ** 2
    if loss == "linear":
        return np.ones_like(z)
    if loss == "soft_l1":
        return 1.0 / np.sqrt(1.0 + z)
    if loss == "huber":
        return np.where(z <= 1.0, 1.0, 1.0 / np.sqrt(np.maximum(z, 1.0)))
    if loss == "cauchy":
        return 1.0 / (1.0 + z)
    if loss == "arctan":
        return 1.0 / (1.0 + z**2)
    raise PlannerError(f"unknown robust loss {loss!r}")


def calibrate_thesis_loop(
    X_world: Array, x_raw: Array, centre_px: npt.ArrayLike, radius_px: float = 500.0
) -> ViewCalibration:
    """The thesis's calibration loop (Section 3.2.5): (k1, k2) around a DLT, by least squares.

    Steps 1-6 of Van der Merwe's algorithm: correct the measured points with the current
    coefficients, fit P by DLT to the corrected points, back-project the world points, and let
    ``least_squares`` adjust the coefficients to minimise the back-projection error.

    Args:
        X_world: shape (N, 3), mm.  x_raw: shape (N, 2), px.
        centre_px: shape (2,), fixed distortion centre (the thesis used the image centre).
        radius_px: scale of the coefficients during the search (k1 r0 and k2 r0^2 are O(1e-2)).

    Returns:
        ViewCalibration with a ThesisRadial model; residuals in the raw image.
    """
    centre = tuple(float(v) for v in np.asarray(centre_px, dtype=np.float64))
    base = ThesisRadial(centre)
    scales = np.array([1.0 / radius_px, 1.0 / radius_px**2])

    def backprojection_residuals(k_scaled: Array) -> Array:
        model = base.with_parameters(k_scaled * scales)
        corrected = model.to_corrected(x_raw)
        return (project(dlt_camera(X_world, corrected), X_world) - corrected).ravel()

    fit = require_converged(
        scipy.optimize.least_squares(backprojection_residuals, np.zeros(2), method="lm"),
        "the thesis loop's distortion fit (k1, k2)",
    )
    model = base.with_parameters(fit.x * scales)
    P = dlt_camera(X_world, model.to_corrected(x_raw))
    return ViewCalibration(P, model, model.to_raw(project(P, X_world)) - x_raw, "thesis_loop")


def intensifier_from_thesis(model: ThesisRadial, radius_px: float, samples: int = 50) -> IntensifierDistortion:
    """The intensifier model closest to a thesis radial model (a start for the refinement).

    The thesis model is radial about the same centre, so only L(rho) = |raw - c| / |corrected - c|
    has to be matched: a linear least-squares fit of (k1, k2, k3) on radii up to 1.1 r0.
    """
    r_raw = np.linspace(0.05, 1.1, samples) * radius_px
    raw = np.column_stack([model.centre_px[0] + r_raw, np.full(samples, model.centre_px[1])])
    r_corrected = model.to_corrected(raw)[:, 0] - model.centre_px[0]
    rho2 = (r_corrected / radius_px) ** 2
    A = np.column_stack([rho2, rho2**2, rho2**3])
    k, *_ = np.linalg.lstsq(A, r_raw / r_corrected - 1.0, rcond=None)
    return IntensifierDistortion(model.centre_px, radius_px, tuple(float(v) for v in k))


#: The relative forward-difference step of ``refine_view``'s Jacobian: scipy's ``"2-point"`` (sqrt(eps)).
FORWARD_STEP = float(np.sqrt(np.finfo(np.float64).eps))


def refine_view(
    X_world: Array,
    x_raw: Array,
    start: ViewCalibration,
    loss: str = "soft_l1",
    loss_scale_px: float = 1.0,
) -> ViewCalibration:
    """Joint non-linear refinement of P and the distortion, in the raw image (robust loss), with
    its held-out residuals (module docstring).

    P is parametrised as K (fx, fy, skew, cx, cy), R (rotation vector) and C (mm): 11 parameters,
    so no gauge freedom is left. A free distortion centre gets a weak prior (``CENTRE_PRIOR_SIGMA_PX``)
    towards its starting value, since centre and decentring terms are nearly interchangeable.
    """
    return _refine(X_world, x_raw, start, loss, loss_scale_px)[0]


def _refine(
    X_world: Array, x_raw: Array, start: ViewCalibration, loss: str = "soft_l1", loss_scale_px: float = 1.0
) -> tuple[ViewCalibration, Array]:
    """``refine_view`` and the hat matrix (2N, 2N) of its measured coordinates (module docstring)."""
    K, R, C = decompose_projection(start.P)
    camera0 = np.concatenate([[K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]], rotvec_from_matrix(R), C])
    distortion0 = start.distortion.parameters()
    free_centre = isinstance(start.distortion, IntensifierDistortion)
    centre0 = np.asarray(start.distortion.centre_px)
    X_h = to_homogeneous(X_world)
    prior_weight = loss_scale_px / CENTRE_PRIOR_SIGMA_PX

    def camera(params: Array) -> Array:
        fx, fy, skew, cx, cy = params[:5]
        K_ = np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        R_ = matrix_from_rotvec(params[5:8])
        return K_ @ np.hstack([R_, -(R_ @ params[8:11])[:, np.newaxis]])

    def residuals_with(params: Array, corrected: Array) -> Array:
        r = (start.distortion.to_raw_with(params[11:], corrected) - x_raw).ravel()
        if free_centre:
            r = np.concatenate([r, (params[11:13] - centre0) * prior_weight])
        return r

    def residuals(params: Array) -> Array:
        return residuals_with(params, from_homogeneous(X_h @ camera(params).T))

    def jacobian(params: Array) -> Array:
        """Forward differences with the steps of scipy's ``"2-point"`` (the same Jacobian), in two
        evaluations of the distortion model: the points of the 11 stepped cameras stacked, and the
        points repeated once per distortion parameter, each copy with that parameter stepped (the
        model maps each point on its own, with its own parameters: ``DistortionModel.to_raw_with``)."""
        h = FORWARD_STEP * np.where(params >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(params))
        stepped = np.tile(params, (params.size, 1))
        stepped[np.diag_indices(params.size)] += h
        dx = np.diag(stepped) - params
        corrected = from_homogeneous(X_h @ camera(params).T)
        f0 = residuals_with(params, corrected)
        n = 2 * len(X_h)
        J = np.empty((f0.size, params.size))
        moved = np.vstack([from_homogeneous(X_h @ camera(x).T) for x in stepped[:11]])
        raw = start.distortion.to_raw_with(params[11:], moved).reshape(11, n) - x_raw.ravel()
        J[:n, :11] = ((raw - f0[:n]) / dx[:11, None]).T
        J[n:, :11] = 0.0  # the centre prior does not depend on the camera
        k = params.size - 11  # the distortion columns: one evaluation, each point with its column's parameters
        per_point = np.repeat(stepped[11:, 11:], len(X_h), axis=0).T
        raw = start.distortion.to_raw_with(per_point, np.tile(corrected, (k, 1))).reshape(k, n) - x_raw.ravel()
        J[:n, 11:] = ((raw - f0[:n]) / dx[11:, None]).T
        if free_centre:
            prior = (stepped[11:, 11:13] - centre0) * prior_weight  # (k, 2)
            J[n:, 11:] = ((prior - f0[n:]) / dx[11:, None]).T
        return J

    fit = require_converged(
        scipy.optimize.least_squares(
            residuals,
            np.concatenate([camera0, distortion0]),
            jac=jacobian,
            loss=loss,
            f_scale=loss_scale_px,
            x_scale="jac",
            method="trf",
        ),
        "the joint refinement of the camera and distortion",
    )
    P = normalise_projection(camera(fit.x))
    model = start.distortion.with_parameters(fit.x[11:])
    residuals = model.to_raw(project(P, X_world)) - x_raw
    # Gauss-Newton hat matrix of the measured coordinates (the prior's rows take part in the fit, not in H)
    J = jacobian(fit.x)
    w = robust_weights(residuals_with(fit.x, from_homogeneous(X_h @ camera(fit.x).T)), loss, loss_scale_px)
    n = 2 * len(X_h)
    normal = J.T @ (w[:, None] * J)
    hat = J[:n] @ np.linalg.lstsq(normal, (w[:n, None] * J[:n]).T, rcond=None)[0]
    calibration = ViewCalibration(P, model, residuals, "joint_refinement", held_out_residuals(residuals, hat))
    return calibration, hat
