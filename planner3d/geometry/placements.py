"""One view calibrated from two placements of the calibration object (issue 21.3).

The C-arm stays; the object is imaged, moved or turned on the bed, and imaged again. Both images
see the same camera and the same distortion field, so fitting them jointly gives the field twice
as many spheres, spread over more of the image (the local spline's support), and the camera a
volume twice as large. The world frame stays the object's first placement (the one both views
share, thesis Section 3.2); the second placement's pose in it is estimated:

1. ``calibrate_view`` on the first placement alone (parametric: the thesis loop, then the joint
   refinement) gives a camera and a distortion to start from;
2. the second placement's pose: the perspective-n-point solution (``cv2.solvePnP``, iterative)
   of its spheres' corrected centres through that camera;
3. one joint refinement of the camera (K, R, C), the distortion parameters and the pose (rotation
   vector, translation), minimising the raw reprojection error of both images (robust loss, the
   free distortion centre's weak prior as in ``calibration.refine_view``);
4. the local residual spline (``local_distortion.fit_local_residual``) over both images'
   remaining residuals, with the held-out residuals of every sphere of both images.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import scipy.optimize

from planner3d.errors import PlannerError
from planner3d.geometry.calibration import (
    CENTRE_PRIOR_SIGMA_PX,
    FORWARD_STEP,
    ViewCalibration,
    calibrate_view,
    held_out_residuals,
    robust_weights,
)
from planner3d.geometry.camera import decompose_projection, normalise_projection, project
from planner3d.geometry.checks import check_points, check_same_count
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.geometry.local_distortion import (
    DEFAULT_CRITERION,
    LocalResidualSpline,
    fit_local_residual,
    spline_hat_matrix,
)
from planner3d.geometry.optimise import require_converged
from planner3d.geometry.transforms import matrix_from_rotvec, rotvec_from_matrix

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TwoPlacementCalibration:
    """A view calibrated from two placements of the object.

    Attributes:
        view: the camera and distortion (world = the first placement); its residuals and held-out
            residuals hold the first placement's spheres, then the second's.
        T_world_second: shape (4, 4), the second placement's pose: object mm -> world mm.
        counts: the number of spheres of each placement (the split of ``view.residuals_px``).
    """

    view: ViewCalibration
    T_world_second: Array
    counts: tuple[int, int]

    def placement_rms_px(self, placement: int) -> float:
        """RMS in-fit reprojection residual of one placement's spheres, raw px."""
        n0 = self.counts[0]
        r = self.view.residuals_px[:n0] if placement == 0 else self.view.residuals_px[n0:]
        return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


def pose_from_view(view: ViewCalibration, X_object: Array, x_raw: Array) -> Array:
    """(4, 4) object -> world pose of a placement seen in ``view``, by PnP through its camera.

    Raises:
        PlannerError: the PnP solution fails or puts the object behind the source.
    """
    K, R, C = decompose_projection(view.P)
    corrected = view.distortion.to_corrected(x_raw)
    ok, rvec, tvec = cv2.solvePnP(
        X_object.astype(np.float64), corrected.astype(np.float64), K, None, flags=cv2.SOLVEPNP_ITERATIVE
    )
    if not ok or not np.all(np.isfinite(tvec)) or float(tvec[2, 0]) <= 0:
        raise PlannerError("the second placement's pose could not be found from its spheres")
    R_obj, _ = cv2.Rodrigues(rvec)
    T = np.eye(4)
    T[:3, :3] = R.T @ R_obj  # object -> camera -> world: X_w = R^T (R_o X + t_o) + C
    T[:3, 3] = R.T @ tvec[:, 0] + C
    return T


def calibrate_view_two_placements(
    X_object: npt.ArrayLike,
    x_raw_first: npt.ArrayLike,
    X_object_second: npt.ArrayLike,
    x_raw_second: npt.ArrayLike,
    centre_px: npt.ArrayLike,
    radius_px: float = 500.0,
    loss: str = "soft_l1",
    loss_scale_px: float = 1.0,
    local_residual: bool = True,
    local_criterion: str = DEFAULT_CRITERION,
) -> TwoPlacementCalibration:
    """Calibrate one view (intensifier model) from two placements of the object (module docstring).

    Args:
        X_object: shape (N1, 3), N1 >= 6, the first placement's sphere centres (object file), mm;
            world = this placement.
        x_raw_first: shape (N1, 2), their detected centres in the first image, raw px.
        X_object_second: shape (N2, 3), N2 >= 6, the spheres found in the second image (object file), mm.
        x_raw_second: shape (N2, 2), their detected centres, raw px.
        centre_px: shape (2,), the nominal distortion centre, px.
        radius_px: the viewing circle's radius, px.
        loss, loss_scale_px: the robust loss and its inlier scale, px.
        local_residual: add the local residual spline over both images' residuals.
        local_criterion: how the spline's smoothing is chosen.
    """
    X1 = check_points(X_object, 3, "X_object", min_count=6)
    x1 = check_points(x_raw_first, 2, "x_raw_first", min_count=6)
    X2 = check_points(X_object_second, 3, "X_object_second", min_count=6)
    x2 = check_points(x_raw_second, 2, "x_raw_second", min_count=6)
    check_same_count(X1, x1, "X_object", "x_raw_first")
    check_same_count(X2, x2, "X_object_second", "x_raw_second")
    start = calibrate_view(
        X1, x1, centre_px, radius_px=radius_px, loss=loss, loss_scale_px=loss_scale_px, local_residual=False
    )
    T0 = pose_from_view(start, X2, x2)
    refined, T, hat = refine_two_placements(X1, x1, X2, x2, start, T0, loss, loss_scale_px)
    counts = (len(X1), len(X2))
    if not local_residual:
        return TwoPlacementCalibration(refined, T, counts)
    X_world = np.vstack([X1, X2 @ T[:3, :3].T + T[:3, 3]])
    corrected = project(refined.P, X_world)
    distortion = fit_local_residual(
        refined.distortion, corrected, refined.residuals_px, radius_px, criterion=local_criterion, parametric_hat=hat
    )
    residuals = distortion.to_raw(corrected) - np.vstack([x1, x2])
    if isinstance(distortion, LocalResidualSpline):
        S = np.kron(spline_hat_matrix(distortion), np.eye(2))
        hat = hat + S @ (np.eye(len(hat)) - hat)
    view = ViewCalibration(refined.P, distortion, residuals, "two_placements", held_out_residuals(residuals, hat))
    return TwoPlacementCalibration(view, T, counts)


def forward_jacobian(f, x: Array) -> Array:
    """Forward-difference Jacobian (M, P) of ``f`` at ``x`` (P,), with scipy's ``"2-point"`` steps."""
    f0 = f(x)
    h = FORWARD_STEP * np.where(x >= 0, 1.0, -1.0) * np.maximum(1.0, np.abs(x))
    J = np.empty((f0.size, x.size))
    for k in range(x.size):
        stepped = x.copy()
        stepped[k] += h[k]
        J[:, k] = (f(stepped) - f0) / (stepped[k] - x[k])
    return J


def refine_two_placements(
    X1: Array,
    x1: Array,
    X2: Array,
    x2: Array,
    start: ViewCalibration,
    T0: Array,
    loss: str = "soft_l1",
    loss_scale_px: float = 1.0,
) -> tuple[ViewCalibration, Array, Array]:
    """Joint refinement of camera, distortion and the second placement's pose; with the hat matrix.

    Returns:
        the view (residuals of both placements, first then second), the pose (4, 4), and the
        Gauss-Newton hat matrix (2 (N1 + N2) square) of the measured coordinates.
    """
    if not isinstance(start.distortion, IntensifierDistortion):
        raise PlannerError("two placements are fitted with the intensifier distortion model")
    K, R, C = decompose_projection(start.P)
    camera0 = np.concatenate([[K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2]], rotvec_from_matrix(R), C])
    distortion0 = start.distortion.parameters()
    pose0 = np.concatenate([rotvec_from_matrix(T0[:3, :3]), T0[:3, 3]])
    nd = distortion0.size
    centre0 = np.asarray(start.distortion.centre_px)
    prior_weight = loss_scale_px / CENTRE_PRIOR_SIGMA_PX
    measured = np.vstack([x1, x2])

    def unpack(params: Array) -> tuple[Array, Array, Array]:
        fx, fy, skew, cx, cy = params[:5]
        K_ = np.array([[fx, skew, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        R_ = matrix_from_rotvec(params[5:8])
        P = K_ @ np.hstack([R_, -(R_ @ params[8:11])[:, np.newaxis]])
        T = np.eye(4)
        T[:3, :3] = matrix_from_rotvec(params[11 + nd : 14 + nd])
        T[:3, 3] = params[14 + nd : 17 + nd]
        return P, params[11 : 11 + nd], T

    def residuals(params: Array) -> Array:
        P, d, T = unpack(params)
        X_world = np.vstack([X1, X2 @ T[:3, :3].T + T[:3, 3]])
        r = (start.distortion.to_raw_with(d, project(P, X_world)) - measured).ravel()
        return np.concatenate([r, (d[:2] - centre0) * prior_weight])  # the free centre's prior

    fit = require_converged(
        scipy.optimize.least_squares(
            residuals,
            np.concatenate([camera0, distortion0, pose0]),
            jac="2-point",
            loss=loss,
            f_scale=loss_scale_px,
            x_scale="jac",
            method="trf",
        ),
        "the joint refinement of the camera, distortion and the second placement",
    )
    P, d, T = unpack(fit.x)
    P = normalise_projection(P)
    model = start.distortion.with_parameters(d)
    X_world = np.vstack([X1, X2 @ T[:3, :3].T + T[:3, 3]])
    r = model.to_raw(project(P, X_world)) - measured
    n = r.size
    J = forward_jacobian(residuals, fit.x)  # the unweighted Jacobian (least_squares's is scaled by the loss)
    w = robust_weights(residuals(fit.x), loss, loss_scale_px)
    normal = J.T @ (w[:, None] * J)
    hat = J[:n] @ np.linalg.lstsq(normal, (w[:n, None] * J[:n]).T, rcond=None)[0]
    view = ViewCalibration(P, model, r, "two_placements", held_out_residuals(r, hat))
    return view, T, hat
