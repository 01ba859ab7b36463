"""A local residual model on top of a parametric distortion model: a smoothing thin-plate spline.

An image intensifier bends its image locally by a few tenths of a pixel (input-screen shape,
non-uniform electron optics, the magnetic field's non-uniformity) in ways no low-order global
model captures; XMALab corrects it with a local weighted-mean grid (beyond the thesis, whose
Section 3.2.4 model is radial only). After the joint refinement (``calibration.refine_view``)
the spheres' residuals hold that local part plus detection noise. A smoothing thin-plate spline
s over the corrected image, fitted to them, is added to the parametric model:

    raw = D(x_c) + s(x_c),   s(u) = sum_i w_i phi(|u - u_i|) + a0 + a1 u_x + a2 u_y,
    phi(r) = r^2 ln r,  u = (x_c - origin) / scale,

(weights w_i (px) with sum w_i = 0 and sum w_i u_i = 0). Its smoothing lambda (the thin-plate
bending energy's weight, ``scipy.interpolate.RBFInterpolator``'s ``smoothing``) is chosen by
cross-validation in closed form: for a linear smoother y_hat = H y the held-out residual of point
i is (y_i - y_hat_i) / (1 - H_ii) (Craven & Wahba 1979), so 35 spheres cannot be over-fitted. By
default (``"gcv-held-out"``) lambda minimises the generalised cross-validation score, and the
spline is kept only if the whole calibration's held-out residuals with it (the joint refinement's
hat matrix H_p composed with the spline's S, H_p + S (I - H_p), block formula per sphere) beat
H_p's alone (no local model). The former rule (``"loo"``: the spline's leave-one-out with the
base held, against the base's *in-sample* residual) refused the spline where it halved the map
error (a field of 0.4 px at 120 px correlation: 0.29 px left instead of 0.15). The composed model
is a ``DistortionModel`` (defined corrected -> raw), so every user of the raw <-> corrected map
gets it.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.geometry.checks import check_points
from planner3d.geometry.distortion import DistortionModel, IntensifierDistortion, ThesisRadial, invert_map

Array = npt.NDArray[np.float64]

#: Smoothing values tried by leave-one-out (u in units of ``scale``, residuals in px).
SMOOTHING_GRID = tuple(float(v) for v in np.logspace(-5.0, 1.0, 25))
#: A smoother spline is preferred while its leave-one-out RMS is within this factor of the best.
LOO_TOLERANCE = 1.02
#: How the smoothing is chosen: ``"loo"`` (the smoothest within ``LOO_TOLERANCE`` of the least
#: leave-one-out RMS) or ``"gcv"`` (the least generalised cross-validation score, Craven & Wahba
#: 1979: N |(I - H) y|^2 / tr(I - H)^2, the leave-one-out score with every H_ii replaced by their mean).
#: ``"held-out"``: the composite's held-out residuals (the parametric fit's hat H composed with
#: the spline's S, ``held_out_from_hat``) against the parametric fit's own, both in closed form, so
#: that "no local model" is judged on the same footing (the smoothest within ``LOO_TOLERANCE``).
CRITERIA = ("loo", "gcv", "held-out", "gcv-held-out")
#: ``"gcv-held-out"``: lambda by GCV, and the spline kept only if the composite's held-out RMS at
#: that lambda beats the parametric fit's (the default: ``bench calibrate`` figures in its commit).
DEFAULT_CRITERION = "gcv-held-out"


def tps_kernel(r2: Array) -> Array:
    """phi = r^2 ln r = r^2 ln(r^2) / 2 (0 at r = 0) of squared distances r2; shape as r2."""
    return np.where(r2 > 0, 0.5 * r2 * np.log(np.maximum(r2, 1e-300)), 0.0)


def _basis(u: Array, control: Array) -> tuple[Array, Array]:
    """Kernel (M, N) and affine (M, 3) design matrices of points u (M, 2) for control points (N, 2)."""
    dx, dy = u[:, None, 0] - control[None, :, 0], u[:, None, 1] - control[None, :, 1]
    return tps_kernel(dx * dx + dy * dy), np.column_stack([np.ones(len(u)), u])


def smoothing_spline(u: Array, y: Array, smoothing: float) -> tuple[Array, Array, Array]:
    """Fit a smoothing thin-plate spline to values y (N, C) at points u (N, 2).

    Solves [[K + lambda I, P], [P^T, 0]] [w; a] = [y; 0] (as ``RBFInterpolator`` does).

    Returns:
        weights (N, C), affine coefficients (3, C), hat matrix H (N, N) with y_hat = H y.
    """
    n = len(u)
    K, P = _basis(u, u)
    A = np.zeros((n + 3, n + 3))
    A[:n, :n] = K + smoothing * np.eye(n)
    A[:n, n:], A[n:, :n] = P, P.T
    inverse = np.linalg.solve(A, np.eye(n + 3)[:, :n])  # (n + 3, n): [w; a] = inverse @ y
    coefficients = inverse @ y
    H = np.hstack([K, P]) @ inverse
    return coefficients[:n], coefficients[n:], H


def gcv_score(y: Array, H: Array) -> float:
    """Generalised cross-validation score N |(I - H) y|^2 / tr(I - H)^2 of a linear smoother (px^2)."""
    n = len(y)
    return float(n * np.sum((y - H @ y) ** 2) / (n - np.trace(H)) ** 2)


def held_out_from_hat(residuals_px: Array, hat: Array) -> Array:
    """(N, 2) held-out residuals from in-fit ones (N, 2) and the hat matrix (2N, 2N) of the
    measured coordinates, interleaved x0, y0, x1, ...: (I - H_ii)^-1 e_i (H_ii the 2 x 2 block)."""
    n = len(residuals_px)
    blocks = hat.reshape(n, 2, n, 2)[np.arange(n), :, np.arange(n), :]
    return np.linalg.solve(np.eye(2) - blocks, residuals_px[..., None])[..., 0]


def loo_residuals(y: Array, H: Array) -> Array:
    """Leave-one-out residuals (N, C) of a linear smoother y_hat = H y: (y - y_hat) / (1 - diag H)."""
    return (y - H @ y) / (1.0 - np.diag(H))[:, None]


@dataclass(frozen=True)
class LocalResidualSpline:
    """A parametric model plus a smoothing thin-plate spline over the corrected image (module docstring).

    Attributes:
        base: the parametric model D.
        origin_px: (2,) origin of u, px.  scale_px: unit of u, px.
        control_px: (N, 2) control points (the spheres' corrected positions), px.
        weights_px: (N, 2) w_i, px.
        affine_px: (3, 2) a0, a1, a2 (rows), px.
        smoothing: lambda (u in ``scale_px`` units, px^2 of residual).
        loo_rms_px: held-out RMS of the spheres' residuals with the spline (by the criterion it
            was chosen with, module docstring), px.
        loo_rms_base_px: the same without it (``"held-out"``, ``"gcv-held-out"``: the parametric fit's held-out
            residual; ``"loo"``, ``"gcv"``: its in-sample residual), px.
    """

    base: DistortionModel
    origin_px: tuple[float, float]
    scale_px: float
    control_px: tuple[tuple[float, float], ...]
    weights_px: tuple[tuple[float, float], ...]
    affine_px: tuple[tuple[float, float], ...]
    smoothing: float
    loo_rms_px: float
    loo_rms_base_px: float

    name: ClassVar[str] = "local_spline"
    direction: ClassVar[str] = "corrected_to_raw"

    @property
    def centre_px(self) -> tuple[float, float]:
        return self.base.centre_px

    def local_offset(self, corrected: Array) -> Array:
        """s(x_c) (M, 2), px, of corrected pixels (M, 2)."""
        origin = np.asarray(self.origin_px)
        u = (corrected - origin) / self.scale_px
        K, P = _basis(u, (np.asarray(self.control_px) - origin) / self.scale_px)
        return K @ np.asarray(self.weights_px) + P @ np.asarray(self.affine_px)

    def to_raw(self, corrected_px: npt.ArrayLike) -> Array:
        """Corrected pixels (N, 2) -> raw pixels (N, 2), analytic in the spline."""
        corrected = check_points(corrected_px, 2, "corrected_px")
        return self.base.to_raw(corrected) + self.local_offset(corrected)

    def to_raw_with(self, params: Array, corrected: Array) -> Array:
        """``to_raw`` with other parameters of the base model (the spline held) and no input checks."""
        return self.base.to_raw_with(params, corrected) + self.local_offset(corrected)

    def to_corrected(self, raw_px: npt.ArrayLike) -> Array:
        """Raw pixels (N, 2) -> corrected pixels (N, 2), by Newton on the 2D map."""
        return invert_map(self.to_raw, check_points(raw_px, 2, "raw_px"))

    def parameters(self) -> Array:
        """The base model's parameters (the spline is fitted after it, not with it)."""
        return self.base.parameters()

    def with_parameters(self, values: Array) -> LocalResidualSpline:
        return replace(self, base=self.base.with_parameters(values))

    def to_dict(self) -> dict:
        return {
            "model": self.name,
            "direction": self.direction,
            "centre_px": [float(v) for v in self.centre_px],
            "base": self.base.to_dict(),
            "origin_px": list(self.origin_px),
            "scale_px": self.scale_px,
            "control_points_px": [list(p) for p in self.control_px],
            "weights_px": [list(w) for w in self.weights_px],
            "affine_px": [list(a) for a in self.affine_px],
            "smoothing": self.smoothing,
            "loo_rms_px": self.loo_rms_px,
            "loo_rms_base_px": self.loo_rms_base_px,
            "equation": (
                "raw = base.to_raw(corrected) + s(corrected); s = sum_i w_i phi(|u - u_i|) + a0 + a1 u_x + a2 u_y, "
                "phi(r) = r^2 ln r, u = (corrected - origin_px)/scale_px, "
                "u_i = (control_points_px[i] - origin_px)/scale_px; w_i and a rows in px (x, y)"
            ),
        }

    @classmethod
    def from_dict(cls, data: dict, base: DistortionModel) -> LocalResidualSpline:
        pairs = lambda rows: tuple((float(x), float(y)) for x, y in rows)
        return cls(
            base,
            tuple(float(v) for v in data["origin_px"]),
            float(data["scale_px"]),
            pairs(data["control_points_px"]),
            pairs(data["weights_px"]),
            pairs(data["affine_px"]),
            float(data["smoothing"]),
            float(data["loo_rms_px"]),
            float(data["loo_rms_base_px"]),
        )


def spline_hat_matrix(model: LocalResidualSpline) -> Array:
    """The smoothing matrix H (N, N) of a fitted spline's control points: s(u_i) = (H y)_i."""
    origin = np.asarray(model.origin_px)
    u = (np.asarray(model.control_px) - origin) / model.scale_px
    return smoothing_spline(u, np.zeros((len(u), 1)), model.smoothing)[2]


def fit_local_residual(
    base: DistortionModel,
    corrected_px: Array,
    residuals_px: Array,
    scale_px: float,
    smoothing_grid: tuple[float, ...] = SMOOTHING_GRID,
    criterion: str = DEFAULT_CRITERION,
    parametric_hat: Array | None = None,
) -> DistortionModel:
    """The base model with the local spline that best predicts held-out spheres, or the base alone.

    Args:
        base: the fitted parametric model.
        corrected_px: (N, 2) the spheres' projections through P (corrected px).
        residuals_px: (N, 2) their reprojection residuals through ``base``, predicted - measured raw, px.
        scale_px: the unit of u (about the viewing circle's radius), px.
        smoothing_grid: the lambda values tried.
        criterion: how lambda is chosen among them (``CRITERIA``).
        parametric_hat: (2N, 2N) the base fit's hat matrix of the measured coordinates (needed
            by ``"held-out"``; ``calibration.refine_view``).

    Returns:
        a ``LocalResidualSpline`` if its leave-one-out RMS beats no correction, else ``base``.
    """
    if len(corrected_px) < 10:
        return base
    y = -np.asarray(residuals_px, dtype=np.float64)  # the spline adds what the base model misses
    origin = np.asarray(base.centre_px, dtype=np.float64)
    u = (np.asarray(corrected_px) - origin) / scale_px
    loo_base = float(np.sqrt(np.mean(np.sum(y**2, axis=1))))
    if criterion not in CRITERIA:
        raise ValueError(f"unknown smoothing criterion {criterion!r} (expected one of {', '.join(CRITERIA)})")
    if criterion in ("held-out", "gcv-held-out") and parametric_hat is None:
        criterion = "loo"  # without the base fit's hat matrix only the spline's own leave-one-out is known
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
    if criterion in ("held-out", "gcv-held-out"):
        residuals = np.asarray(residuals_px, dtype=np.float64)
        loo_base = rms(held_out_from_hat(residuals, parametric_hat))
    fits = []
    for smoothing in smoothing_grid:
        weights, affine, H = smoothing_spline(u, y, smoothing)
        if criterion in ("held-out", "gcv-held-out"):
            S = np.kron(H, np.eye(2))
            composite = parametric_hat + S @ (np.eye(len(S)) - parametric_hat)
            loo = rms(held_out_from_hat(residuals - (H @ residuals), composite))
        else:
            loo = rms(loo_residuals(y, H))
        fits.append((loo, smoothing, weights, affine, gcv_score(y, H)))
    if criterion == "held-out":
        # "no local model" is the smoothest candidate of all: kept while within the tolerance of the best
        least = min(f[0] for f in fits)
        if loo_base <= least * LOO_TOLERANCE:
            return base
        loo, smoothing, weights, affine, _ = max((f for f in fits if f[0] <= least * LOO_TOLERANCE), key=lambda f: f[1])
    elif criterion == "gcv-held-out":
        loo, smoothing, weights, affine, _ = min(fits, key=lambda f: f[4])
        if loo_base <= loo:
            return base
    elif criterion == "gcv":
        loo, smoothing, weights, affine, _ = min(fits, key=lambda f: f[4])
    else:
        # the smoothest spline within LOO_TOLERANCE of the best (the LOO curve is flat towards
        # interpolation when detection noise is small; the smoother fit is the more robust one)
        least = min(f[0] for f in fits)
        loo, smoothing, weights, affine, _ = max((f for f in fits if f[0] <= least * LOO_TOLERANCE), key=lambda f: f[1])
    if loo >= loo_base:
        return base
    pairs = lambda a: tuple((float(r[0]), float(r[1])) for r in a)
    return LocalResidualSpline(
        base,
        (float(origin[0]), float(origin[1])),
        float(scale_px),
        pairs(corrected_px),
        pairs(weights),
        pairs(affine),
        smoothing,
        loo,
        loo_base,
    )


def model_from_dict(data: dict) -> DistortionModel:
    """Rebuild any distortion model from its ``to_dict`` form (as written in JSON); here, above every model."""
    try:
        if data["model"] == "local_spline":
            return LocalResidualSpline.from_dict(data, model_from_dict(data["base"]))
        if data["model"] == ThesisRadial.name:
            return ThesisRadial(tuple(data["centre_px"]), float(data["k1_per_px"]), float(data["k2_per_px2"]))
        if data["model"] == IntensifierDistortion.name:
            return IntensifierDistortion(
                tuple(data["centre_px"]),
                float(data["radius_px"]),
                tuple(data["radial_k1_k2_k3"]),
                tuple(data["s_curve_rad_s1_s2"]),
                tuple(data["tangential_px_p1_p2"]),
            )
    except (KeyError, TypeError, ValueError) as exc:
        raise PlannerError(f"distortion description is incomplete or malformed: {exc!r}") from None
    raise PlannerError(
        f"unknown distortion model {data.get('model')!r} (expected {ThesisRadial.name}, {IntensifierDistortion.name} "
        "or local_spline)"
    )
