"""One view's calibration with what it was made from: the record ``workflow.calibrate`` and
``workflow.second_placement`` both build, and the detection and matching of the object's spheres
both start from (its own module, so neither imports the other for it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.detection.correspondence import SphereMatch, match_spheres
from planner3d.detection.spheres import SphereDetections, detect_spheres
from planner3d.detection.viewing_circle import ViewingCircle, find_viewing_circle
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.markers import MarkerSet

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ViewResult:
    """One view's calibration with what it was made from.

    Attributes:
        circle: the viewing circle found.
        detections: every sphere blob found.
        match: their assignment to the object's spheres.
        calibration: P, distortion and residuals.
        centres_raw_px: shape (M, 2), the matched detection of each sphere, NaN where missing.
    """

    circle: ViewingCircle
    detections: SphereDetections
    match: SphereMatch
    calibration: ViewCalibration
    centres_raw_px: Array


def detect_and_match(
    image: np.ndarray, objects: MarkerSet, P_hint: Array, radius_range_px: tuple[float, float], source: str
) -> tuple[ViewingCircle, SphereDetections, SphereMatch]:
    """A calibration image's viewing circle, sphere blobs and their match to the object's spheres.

    Args:
        image: the calibration image.  objects: the object file.
        P_hint: shape (3, 4), a camera near the view's (the nominal pose, or the first placement's).
        radius_range_px: (min, max) imaged sphere radius.  source: the image's file, for messages.

    Raises:
        PlannerError: no viewing circle, or spheres that do not match the object (naming ``source``).
    """
    circle = find_viewing_circle(image, source)
    detections = detect_spheres(image, circle, radius_range_px)
    try:
        match = match_spheres(
            objects.centres_mm,
            detections.centres_px,
            P_hint,
            circle.centre_px,
            ids=objects.ids,
            radius_px=circle.radius_px,
        )
    except PlannerError as exc:
        raise PlannerError(f"{source}: {exc}") from None
    return circle, detections, match
