"""A calibrated view pair working on raw pixels: what the planner's edges call.

Raw pick -> corrected pixel (the view's distortion) -> epipolar line or triangulation. Both the
command line and the viewer go through these functions, so a pick is treated the same everywhere.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.checks import check_points
from planner3d.geometry.epipolar import (
    epipolar_curve,
    epipolar_lines,
    fundamental_from_projections,
    point_line_distance,
)
from planner3d.geometry.triangulation import triangulation_covariance, triangulator

Array = npt.NDArray[np.float64]

#: The planner's model of a clicked point's noise (entry, target, a marker before its snap): 1 sigma
#: per image coordinate, px. Integer clicks alone give 1/sqrt(12) = 0.29 px; a point placed by eye
#: on a feature a few px across, in an intensifier image blurred by about a pixel, repeats to about
#: one pixel. Used for the triangulated points' covariance and to weigh clicks against detected
#: marker centres in the targeting refinement (``targeting.view_refinement``).
PICK_SIGMA_PX = 1.0


def triangulate_raw(
    view1: ViewCalibration,
    view2: ViewCalibration,
    x1_raw: npt.ArrayLike,
    x2_raw: npt.ArrayLike,
    method: str = "optimal",
) -> Array:
    """World points (N, 3) mm from raw pixel pairs (N, 2) in two calibrated views."""
    x1 = view1.distortion.to_corrected(check_points(x1_raw, 2, "x1_raw"))
    x2 = view2.distortion.to_corrected(check_points(x2_raw, 2, "x2_raw"))
    solve = triangulator(method)
    return solve(view1.P, view2.P, x1, x2)


def triangulation_covariance_raw(
    view1: ViewCalibration, view2: ViewCalibration, X_world: npt.ArrayLike, sigma_px: float = PICK_SIGMA_PX
) -> Array:
    """Covariances (N, 3, 3) mm^2 of triangulated points for a pick noise of ``sigma_px``."""
    return triangulation_covariance(view1.P, view2.P, X_world, sigma_px)


def epipolar_line_of_pick(view_from: ViewCalibration, view_to: ViewCalibration, x_raw: npt.ArrayLike) -> Array:
    """The corrected-space epipolar line (3,) in ``view_to`` of a raw pick (2,) in ``view_from``."""
    F = fundamental_from_projections(view_from.P, view_to.P)
    return epipolar_lines(F, view_from.distortion.to_corrected(check_points(x_raw, 2, "x_raw")))[0]


def epipolar_curve_of_pick(
    view_from: ViewCalibration,
    view_to: ViewCalibration,
    x_raw: npt.ArrayLike,
    image_size: tuple[int, int],
    samples: int = 200,
) -> Array:
    """The epipolar curve (M, 2) in the raw image of ``view_to`` (width, height) of a raw pick."""
    return epipolar_curve(epipolar_line_of_pick(view_from, view_to, x_raw), view_to.distortion, image_size, samples)


def snap_to_epipolar_line(
    view_from: ViewCalibration, view_to: ViewCalibration, pick_from_raw: npt.ArrayLike, click_to_raw: npt.ArrayLike
) -> tuple[Array, float]:
    """Move a click in ``view_to`` onto the epipolar curve of a pick in ``view_from``.

    The click is corrected, projected orthogonally onto the corrected epipolar line and mapped
    back to raw pixels.

    Returns:
        snapped: shape (2,), raw pixel on the curve.  distance_px: how far the click was from the
        line, in corrected pixels.
    """
    line = epipolar_line_of_pick(view_from, view_to, pick_from_raw)
    corrected = view_to.distortion.to_corrected(check_points(click_to_raw, 2, "click_to_raw"))
    distance = point_line_distance(line[np.newaxis], corrected)[0]
    on_line = corrected[0] - distance * line[:2]
    return view_to.distortion.to_raw(on_line[np.newaxis])[0], float(abs(distance))
