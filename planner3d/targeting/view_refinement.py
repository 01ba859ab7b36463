"""Undoing the C-arm's re-positioning between calibration and target images (beyond the thesis).

The thesis calibrates both views, removes the calibration object and images the target later:
the C is moved back to each pose only as well as its analogue scales allow (Section 7.4.1, a
fraction of a degree and about a millimetre), so the target images are not exactly the views
that were calibrated. A motion common to both views cancels (the wrist is registered in the same
images), but the *relative* error between the two views warps the reconstruction.

The target images hold a rigid object of known geometry, the four wrist markers. So the second
view's small rigid correction is estimated together with the wrist pose and the picked points,
by least squares on the reprojection errors of the markers (marker file through the wrist pose),
of the entry and of the target in both views, with a prior on the correction's size. The first
view stays as calibrated (the world frame is the calibration's).

Model, for world points X: view 1 projects X; view 2 projects R(w) X + t (a rigid correction).

Weighting (``WEIGHTINGS``): with four markers per view the correction is nearly determined by
the markers of view 2, so whatever the calibration gets wrong at the markers' pixels (its local
misfit, correlated between neighbouring pixels) is read as re-positioning, and so is a marker
centre pulled by what it lies on. The weightings differ in what they trust: the picks' own noise
only, with a loose prior on the correction (``refined-fixed``); the *total* predicted error at
each pick, the detection's and the calibration's (``calibration_sigma_px``: its leave-one-out
error at held-out spheres, correlated between nearby picks), with a tight prior
(``refined-tight``), and with a soft-l1 loss as well (``refined``) or a soft-l1 loss and the loose
prior (``refined-robust-loose``, the planner's default, ``workflow.plan.DEFAULT_REGISTRATION``).
Which is best depends on how good the marker centres are and on the theatre; the default is
chosen on the worst simulated family (``bench accuracy --family worst``: local fields, off-axis
re-positioning at twice the spread, harder image formation), not the kindest (issue 21);
``bench accuracy`` prints the weightings side by side, with the read-out's own floor.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import scipy.optimize

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import from_homogeneous, normalise_projection, to_homogeneous
from planner3d.geometry.optimise import require_converged
from planner3d.geometry.stereo import PICK_SIGMA_PX
from planner3d.geometry.transforms import matrix_from_rotvec, rigid_fit, rotvec_from_matrix, transform_from

Array = npt.NDArray[np.float64]

#: Prior on the relative re-positioning error of the two views (1 sigma): rotation, translation
#: (the former wide prior, and the one a C moved back to a scale mark within a fraction of a
#: division allows: a quarter degree, under a millimetre).
REPOSITION_SIGMA_DEG = 0.7
REPOSITION_SIGMA_MM = 1.5
REPOSITION_TIGHT_SIGMA_DEG = 0.25
REPOSITION_TIGHT_SIGMA_MM = 0.8
#: Correlation length of the calibration's misfit after the local spline (about the spheres' spacing), px.
CALIBRATION_CORRELATION_PX = 120.0
#: Detection noise of snapped marker centres, px (clicked points: ``geometry.stereo.PICK_SIGMA_PX``;
#: the calibration's part is added per view): the model fit (``detection.marker_fit``) measures the
#: bundled cases' markers to 0.09 px RMS, up to 0.35 px for one over a washer ring (0.8 px on fresh
#: sessions); the weightings were compared with this value.
MARKER_SIGMA_PX = 0.3
#: Parameters of a calibration: P (11) and, by default, the intensifier model (9).
CALIBRATION_PARAMETERS = 20


@dataclass(frozen=True)
class Weighting:
    """How the refinement weighs its terms (module docstring).

    Attributes:
        marker_sigma_px: marker detection noise, px.
        point_sigma_px: clicked-point noise, px.
        calibration: add the calibration's predicted error (``calibration_sigma_px``) to every pick.
        correlation_px: its correlation length across the image, px (a smooth misfit moves
            neighbouring picks together); None: independent per pick.
        rotation_sigma_deg, translation_sigma_mm: the prior on the correction (1 sigma).
        robust: a soft-l1 loss on the whitened pick residuals (a marker pulled by what it
            overlaps counts less).
    """

    marker_sigma_px: float = MARKER_SIGMA_PX
    point_sigma_px: float = PICK_SIGMA_PX
    calibration: bool = True
    correlation_px: float | None = CALIBRATION_CORRELATION_PX
    rotation_sigma_deg: float = REPOSITION_TIGHT_SIGMA_DEG
    translation_sigma_mm: float = REPOSITION_TIGHT_SIGMA_MM
    robust: bool = False


#: The refined registrations by name (``workflow.plan.REGISTRATIONS``; the default is
#: ``workflow.plan.DEFAULT_REGISTRATION``, chosen by ``bench accuracy``: module docstring).
WEIGHTINGS = {
    "refined": Weighting(robust=True),
    "refined-robust-loose": Weighting(
        robust=True, rotation_sigma_deg=REPOSITION_SIGMA_DEG, translation_sigma_mm=REPOSITION_SIGMA_MM
    ),
    "refined-tight": Weighting(),
    "refined-fixed": Weighting(
        calibration=False,
        correlation_px=None,
        rotation_sigma_deg=REPOSITION_SIGMA_DEG,
        translation_sigma_mm=REPOSITION_SIGMA_MM,
    ),
}


def whitening(weighting: Weighting, view: ViewCalibration, picks_corrected_px: Array, n_markers: int) -> Array:
    """W (M, M) with W^T W the inverse covariance of the picks' image errors (each coordinate), for
    picks (M, 2): markers first (``n_markers``), then clicked points.

    Covariance: detection or click noise on the diagonal, plus the calibration's predicted error
    sigma_c^2 exp(-d^2 / (2 l^2)) between picks d apart (l = ``correlation_px``; none: diagonal).
    """
    m = len(picks_corrected_px)
    noise = np.where(np.arange(m) < n_markers, weighting.marker_sigma_px, weighting.point_sigma_px) ** 2
    C = np.diag(noise)
    if weighting.calibration:
        sigma = calibration_sigma_px(view)
        if weighting.correlation_px is None:
            C += sigma**2 * np.eye(m)
        else:
            d2 = np.sum((picks_corrected_px[:, None] - picks_corrected_px[None]) ** 2, axis=-1)
            C += sigma**2 * np.exp(-0.5 * d2 / weighting.correlation_px**2)
    return np.linalg.inv(np.linalg.cholesky(C))


def calibration_sigma_px(view: ViewCalibration) -> float:
    """The calibration's predicted error of one image coordinate away from its spheres, px (1 sigma).

    The held-out (leave-one-out) RMS at its spheres (``ViewCalibration.held_out_rms_px``: the
    whole fit's, the local spline's included, issue 21.2) where the view has it; else the local
    spline's own leave-one-out figure; else the reprojection RMS corrected for the parameters
    fitted (N / (N - p)).
    """
    held = view.held_out_rms_px
    if held is not None:
        return held / np.sqrt(2.0)
    loo = getattr(view.distortion, "loo_rms_px", None)
    if loo is not None:
        return float(loo) / np.sqrt(2.0)
    n = 2 * len(view.residuals_px)
    if n == 0:
        return 0.0  # a view given without its calibration residuals: nothing to add
    return view.rms_px * float(np.sqrt(n / max(n - CALIBRATION_PARAMETERS, 1))) / np.sqrt(2.0)


@dataclass(frozen=True, eq=False)
class RefinedTargeting:
    """The wrist pose, entry and target with the second view's correction estimated.

    Attributes:
        T_world_wrist: (4, 4), the wrist frame in the world (view 1's calibration frame).
        points_world_mm: shape (K, 3), the picked points (entry, target), world mm.
        correction: (6,) view 2's rigid correction (rotation vector rad, translation mm).
        marker_rms_px: RMS reprojection error of the markers after refinement, px.
    """

    T_world_wrist: Array
    points_world_mm: Array
    correction: Array
    marker_rms_px: float


def corrected_view(view: ViewCalibration, correction: npt.ArrayLike) -> ViewCalibration:
    """The second view as the target images were taken: its calibration moved by a correction.

    Args:
        view: the calibrated view.
        correction: (6,) its rigid correction (rotation vector rad, translation mm), as
            ``RefinedTargeting.correction``: the view projects R X + t of a world point X.

    Returns:
        The view with P' = P [R t; 0 1] (the distortion map unchanged).
    """
    c = np.asarray(correction, dtype=np.float64).reshape(6)
    return replace(view, P=normalise_projection(view.P @ transform_from(*_rigid(c))))


def _project(view: ViewCalibration, X: Array) -> Array:
    return from_homogeneous(to_homogeneous(X) @ view.P.T)


def _rigid(params: Array) -> tuple[Array, Array]:
    return matrix_from_rotvec(params[:3]), params[3:6]


def refine_target_views(
    view1: ViewCalibration,
    view2: ViewCalibration,
    markers_wrist_mm: Array,
    markers1_raw: Array,
    markers2_raw: Array,
    points1_raw: Array,
    points2_raw: Array,
    start_points_world_mm: Array,
    start_markers_world_mm: Array,
    weighting: str = "refined",
) -> RefinedTargeting:
    """Jointly estimate view 2's correction, the wrist pose and the picked points.

    Args:
        view1, view2: the calibrated views.
        markers_wrist_mm: (4, 3) the marker file's centres, wrist frame.
        markers1_raw, markers2_raw: (4, 2) their pixels in the two target images.
        points1_raw, points2_raw: (K, 2) picked points (entry, target) in the two images (K may be
            0: the markers alone, e.g. to draw epipolar curves before the points are picked).
        start_points_world_mm: (K, 3) their plain triangulation (a start).
        start_markers_world_mm: (4, 3) the markers' plain triangulation (a start).
        weighting: a name of ``WEIGHTINGS``.
    """
    w = WEIGHTINGS[weighting]
    m1 = view1.distortion.to_corrected(markers1_raw)
    m2 = view2.distortion.to_corrected(markers2_raw)
    p1, p2 = (
        view.distortion.to_corrected(x) if len(x) else np.zeros((0, 2))
        for view, x in ((view1, points1_raw), (view2, points2_raw))
    )
    observed1, observed2 = np.vstack([m1, p1]), np.vstack([m2, p2])
    n = len(m1)
    W1, W2 = whitening(w, view1, observed1, n), whitening(w, view2, observed2, n)
    T0, _ = rigid_fit(markers_wrist_mm, start_markers_world_mm)
    wrist0 = np.concatenate([rotvec_from_matrix(T0[:3, :3]), T0[:3, 3]])
    k = len(p1)
    sigma_rotation = np.radians(w.rotation_sigma_deg)

    def predicted(x: Array) -> tuple[Array, Array]:
        R2, t2 = _rigid(x[:6])
        Rw, tw = _rigid(x[6:12])
        world = np.vstack([markers_wrist_mm @ Rw.T + tw, x[12:].reshape(k, 3)])
        return _project(view1, world), _project(view2, world @ R2.T + t2)

    def residuals(x: Array) -> Array:
        q1, q2 = predicted(x)
        return np.concatenate(
            [
                (W1 @ (q1 - observed1)).ravel(),
                (W2 @ (q2 - observed2)).ravel(),
                x[:3] / sigma_rotation,
                x[3:6] / w.translation_sigma_mm,
            ]
        )

    start = np.concatenate([np.zeros(6), wrist0, np.asarray(start_points_world_mm, dtype=np.float64).ravel()])
    n_picks = 2 * (len(observed1) + len(observed2))
    if w.robust:  # soft-l1 on the picks only: the prior stays quadratic

        def robust_residuals(x: Array) -> Array:
            r = residuals(x)
            picks = r[:n_picks]
            return np.concatenate([np.sign(picks) * np.sqrt(2.0 * (np.sqrt(1.0 + picks**2) - 1.0)), r[n_picks:]])

        fit = scipy.optimize.least_squares(robust_residuals, start, method="lm")
    else:
        fit = scipy.optimize.least_squares(residuals, start, method="lm")
    require_converged(fit, "the targeting refinement (the views' re-positioning and the wrist)")
    T = transform_from(*_rigid(fit.x[6:12]))
    q1, q2 = predicted(fit.x)
    r = np.vstack([(q1 - observed1)[:n], (q2 - observed2)[:n]])
    return RefinedTargeting(T, fit.x[12:].reshape(k, 3), fit.x[:6], float(np.sqrt(np.mean(np.sum(r**2, axis=1)))))
