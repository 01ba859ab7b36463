"""One view's calibration with what it was made from: the record ``workflow.calibrate`` and
``workflow.second_placement`` both build (its own module, so neither imports the other for it)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.detection.correspondence import SphereMatch
from planner3d.detection.spheres import SphereDetections
from planner3d.detection.viewing_circle import ViewingCircle
from planner3d.geometry.calibration import ViewCalibration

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
