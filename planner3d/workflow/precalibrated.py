"""The views of a pre-calibrated case (another tool's calibration files) as ``ViewCalibration``s.

What ``planner3d markers`` triangulates with and what the viewer needs to draw epipolar curves
and frusta on a pre-calibrated case: per view, P (world mm -> corrected pixels, our pixel frame)
from the view's MayaCam 2.0 or DLT11 file, and the raw <-> corrected map from its ``distortion``
block, or none (the images are taken as already distortion-corrected, as the spec says).
"""

from __future__ import annotations

import numpy as np

from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.distortion import DistortionModel, ThesisRadial
from planner3d.geometry.local_distortion import model_from_dict
from planner3d.io.calibration_files import read_calibration_file
from planner3d.io.case import RecordedCase

#: ``ViewCalibration.method`` of a view calibrated by another tool.
METHOD = "pre-calibrated"


def no_distortion(image_size_px: tuple[int, int]) -> DistortionModel:
    """The identity map (raw = corrected) of an already distortion-corrected image."""
    return ThesisRadial((0.5 * (image_size_px[0] - 1), 0.5 * (image_size_px[1] - 1)))


def precalibrated_views(case: RecordedCase) -> dict[str, ViewCalibration]:
    """Each view's calibration from its file, in the case's view order.

    Args:
        case: a loaded case whose views are all pre-calibrated (``case.precalibrated``).

    Returns:
        view name -> ViewCalibration (``residuals_px`` empty: the other tool's residuals are unknown).

    Raises:
        PlannerError: the case is not pre-calibrated, or a file does not read.
    """
    if not case.precalibrated:
        raise PlannerError(
            f"{case.folder}: the case's views carry calibration images, not calibration files: run `planner3d calibrate`"
        )
    out = {}
    for view in case.views:
        image = case.load_image(view.name, "target")
        size = (image.shape[1], image.shape[0])
        P, _ = read_calibration_file(case.calibration_path(view.name), view.calibration["format"], size)
        distortion = model_from_dict(dict(view.distortion)) if view.distortion is not None else no_distortion(size)
        out[view.name] = ViewCalibration(P, distortion, np.zeros((0, 2)), METHOD)
    return out
