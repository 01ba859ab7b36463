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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.optimize

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import from_homogeneous, to_homogeneous
from planner3d.geometry.optimise import require_converged
from planner3d.geometry.stereo import PICK_SIGMA_PX
from planner3d.geometry.transforms import matrix_from_rotvec, rigid_fit, rotvec_from_matrix, transform_from

Array = npt.NDArray[np.float64]

#: Prior on the relative re-positioning error of the two views (1 sigma): rotation, translation.
REPOSITION_SIGMA_DEG = 0.7
REPOSITION_SIGMA_MM = 1.5
#: Measurement noise assumed for detected marker centres, px (clicked points: ``PICK_SIGMA_PX``).
MARKER_SIGMA_PX = 0.3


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
) -> RefinedTargeting:
    """Jointly estimate view 2's correction, the wrist pose and the picked points.

    Args:
        view1, view2: the calibrated views.
        markers_wrist_mm: (4, 3) the marker file's centres, wrist frame.
        markers1_raw, markers2_raw: (4, 2) their pixels in the two target images.
        points1_raw, points2_raw: (K, 2) picked points (entry, target) in the two images.
        start_points_world_mm: (K, 3) their plain triangulation (a start).
        start_markers_world_mm: (4, 3) the markers' plain triangulation (a start).
    """
    m1 = view1.distortion.to_corrected(markers1_raw)
    m2 = view2.distortion.to_corrected(markers2_raw)
    p1 = view1.distortion.to_corrected(points1_raw)
    p2 = view2.distortion.to_corrected(points2_raw)
    T0, _ = rigid_fit(markers_wrist_mm, start_markers_world_mm)
    wrist0 = np.concatenate([rotvec_from_matrix(T0[:3, :3]), T0[:3, 3]])
    k = len(p1)
    sigma_rotation = np.radians(REPOSITION_SIGMA_DEG)

    def residuals(x: Array) -> Array:
        R2, t2 = _rigid(x[:6])
        Rw, tw = _rigid(x[6:12])
        markers_world = markers_wrist_mm @ Rw.T + tw
        points_world = x[12:].reshape(k, 3)
        in_view2 = lambda X: X @ R2.T + t2
        return np.concatenate([
            ((_project(view1, markers_world) - m1) / MARKER_SIGMA_PX).ravel(),
            ((_project(view2, in_view2(markers_world)) - m2) / MARKER_SIGMA_PX).ravel(),
            ((_project(view1, points_world) - p1) / PICK_SIGMA_PX).ravel(),
            ((_project(view2, in_view2(points_world)) - p2) / PICK_SIGMA_PX).ravel(),
            x[:3] / sigma_rotation,
            x[3:6] / REPOSITION_SIGMA_MM,
        ])

    start = np.concatenate([np.zeros(6), wrist0, np.asarray(start_points_world_mm, dtype=np.float64).ravel()])
    fit = require_converged(scipy.optimize.least_squares(residuals, start, method="lm"), "the targeting refinement (the views' re-positioning and the wrist)")
    T = transform_from(*_rigid(fit.x[6:12]))
    r = fit.fun[:16].reshape(-1, 2) * MARKER_SIGMA_PX
    return RefinedTargeting(T, fit.x[12:].reshape(k, 3), fit.x[:6], float(np.sqrt(np.mean(np.sum(r**2, axis=1)))))
