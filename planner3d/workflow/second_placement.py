"""A view's second calibration image (issue 21.3): the object moved on the bed, the C-arm unmoved.

The second image's spheres are found and assigned to the object file as the first's are
(``detection.spheres``, ``detection.correspondence``), with the first placement's calibrated
camera as the hint: the object may slide along the bed (the search's shift range) and turn by a
few degrees (its rolls and tilts), not more. Both placements are then fitted jointly
(``geometry.placements.calibrate_view_two_placements``). Everything downstream (quality report,
plausibility, the calibration cache's re-check) sees the first placement's spheres, now under the
joint camera and distortion: the view's residuals and held-out residuals are those spheres' rows.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.geometry.markers import MarkerSet
from planner3d.geometry.placements import calibrate_view_two_placements
from planner3d.workflow.view_result import ViewResult, detect_and_match


@dataclass(frozen=True, eq=False)
class SecondPlacement:
    """What the second image gave.

    Attributes:
        spheres_found: how many of the object's spheres were assigned in it.
        T_world_second: shape (4, 4), the second placement's pose in the world (first placement) frame, mm.
        rms_px: RMS in-fit reprojection residual of its spheres, raw px.
    """

    spheres_found: int
    T_world_second: np.ndarray
    rms_px: float


def with_second_placement(
    result: ViewResult,
    image: np.ndarray,
    objects: MarkerSet,
    radius_range_px: tuple[float, float],
    model: str,
    source: str,
) -> tuple[ViewResult, SecondPlacement]:
    """The view's result with its calibration fitted to both placements jointly.

    Raises:
        PlannerError: a model other than the intensifier's, or a second image whose spheres do
            not match the object (which file, why).
    """
    if model != IntensifierDistortion.name:
        raise PlannerError(f"{source}: a second placement is fitted with the intensifier model only, not {model!r}")
    _, detections, match = detect_and_match(image, objects, result.calibration.P, radius_range_px, source)
    first, second = result.match.found, match.found
    x2 = detections.centres_px[match.detection_of_sphere[second]]
    two = calibrate_view_two_placements(
        objects.centres_mm[first],
        result.centres_raw_px[first],
        objects.centres_mm[second],
        x2,
        result.circle.centre_px,
        radius_px=result.circle.radius_px,
    )
    n = int(first.sum())
    view = two.view
    held = None if view.held_out_residuals_px is None else view.held_out_residuals_px[:n]
    calibration = ViewCalibration(view.P, view.distortion, view.residuals_px[:n], view.method, held)
    return replace(result, calibration=calibration), SecondPlacement(
        int(second.sum()), two.T_world_second, two.placement_rms_px(1)
    )


def describe_placement(placement: SecondPlacement) -> str:
    """One line on the second placement: spheres found, the move estimated, the fit."""
    T = placement.T_world_second
    turn = float(np.degrees(np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))
    return (
        f"second placement: {placement.spheres_found} spheres, the object turned {turn:.1f} deg; "
        f"its spheres' reprojection RMS {placement.rms_px:.2f} px"
    )
