"""The views of a pre-calibrated case (another tool's calibration files) as ``ViewCalibration``s.

What ``planner3d markers`` triangulates with and what the viewer needs to draw epipolar curves
and frusta on a pre-calibrated case: per view, P (world mm -> corrected pixels, our pixel frame)
from the view's MayaCam 2.0 or DLT11 file, and the raw <-> corrected map from its ``distortion``
block, or none (the images are taken as already distortion-corrected, as the spec says).

``precalibrated_calibration`` gives the same views as the ``CaseCalibration`` that ``plan`` and
the viewer plan from (no spheres: nothing detected, the report's figures unknown, the verdict the
other tool's), and ``with_nominal_carm`` the nominal C-arm values a case without ``carm`` implies
from its cameras (focal length, source distance), which sizes the wrist markers' blobs.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.distortion import DistortionModel, ThesisRadial
from planner3d.geometry.local_distortion import model_from_dict
from planner3d.geometry.markers import MarkerSet
from planner3d.geometry.quality import QualityReport, Stats
from planner3d.geometry.triangulation import closest_point_of_rays
from planner3d.io.calibration_files import read_calibration_file
from planner3d.io.case import CArmNominal, RecordedCase
from planner3d.workflow.calibrate import CaseCalibration

#: ``ViewCalibration.method`` of a view calibrated by another tool.
METHOD = "pre-calibrated"


def no_distortion(image_size_px: tuple[int, int]) -> DistortionModel:
    """The identity map (raw = corrected) of an already distortion-corrected image."""
    return ThesisRadial((0.5 * (image_size_px[0] - 1), 0.5 * (image_size_px[1] - 1)))


def check_distortion_maps_image(distortion: DistortionModel, size: tuple[int, int], where: str) -> None:
    """PlannerError (``where``: expected ..., got ...) unless the map takes a grid over the image
    (17 x 17 points, corners and edges included) to finite pixels both ways."""
    xs, ys = np.linspace(0, size[0] - 1, 17), np.linspace(0, size[1] - 1, 17)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    expected = f"expected a map that takes every pixel of the {size[0]}x{size[1]} image to a finite pixel and back"
    with np.errstate(all="ignore"):
        try:
            corrected = distortion.to_corrected(grid)
            raw = distortion.to_raw(grid)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError, PlannerError) as exc:
            got = "one that sends pixels to non-finite positions" if "non-finite" in str(exc) else f"one where {exc}"
            raise PlannerError(f"{where}: {expected}, got {got}") from None
    if not (np.all(np.isfinite(corrected)) and np.all(np.isfinite(raw))):
        raise PlannerError(f"{where}: {expected}, got one that sends pixels to non-finite positions")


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
            f"{case.folder}: the case's views carry calibration images, not calibration files: run `planner3d "
            "calibrate`"
        )
    out = {}
    for i, view in enumerate(case.views):
        image = case.load_image(view.name, "target")
        size = (image.shape[1], image.shape[0])
        P, _ = read_calibration_file(case.calibration_path(view.name), view.calibration["format"], size)
        distortion = model_from_dict(dict(view.distortion)) if view.distortion is not None else no_distortion(size)
        check_distortion_maps_image(distortion, size, f"{case.folder / 'case.json'}: field 'views[{i}].distortion'")
        out[view.name] = ViewCalibration(P, distortion, np.zeros((0, 2)), METHOD)
    return out


#: ``QualityReport.ground_truth_method`` of a pre-calibrated case (no spheres, nothing measured).
NOT_MEASURED = "not measured: another tool's calibration files (no calibration object imaged)"


def precalibrated_calibration(case: RecordedCase) -> CaseCalibration:
    """The case's calibration files as a ``CaseCalibration`` (what ``plan`` and the viewer use).

    No spheres were detected: ``results``, ``sphere_ids``, ``detections_raw`` and ``missing`` are
    empty, the report's figures are NaN (unknown), and it is accepted (the case states that the
    files are its calibration; their common field was checked when the case was loaded).
    """
    views = precalibrated_views(case)
    unknown = Stats(math.nan, math.nan, math.nan, math.nan)
    report = QualityReport(
        ground_truth_mm=unknown,
        backprojection_px={name: unknown for name in views},
        triangulation_px={name: unknown for name in [*views, "combined"]},
        accepted=True,
        reasons=(),
        ground_truth_errors_mm=np.zeros(0),
        triangulated_mm=np.zeros((0, 3)),
        ground_truth_method=NOT_MEASURED,
    )
    nothing = MarkerSet((), np.zeros((0, 3)), np.zeros(0), (), "no calibration object")
    return CaseCalibration(
        views, {}, (), {name: np.zeros((0, 2)) for name in views}, {n: () for n in views}, report, nothing
    )


def with_nominal_carm(case: RecordedCase, views: dict[str, ViewCalibration]) -> RecordedCase:
    """The case with ``carm`` implied by its cameras when it states none (else the case itself).

    SID / pixel size = the cameras' mean focal length in px (pixel size taken as 1 mm); SOD = the
    mean distance from each source to where the two optical axes pass closest (the middle of the
    common field). Only the expected size of a marker's blob depends on it.
    """
    if case.carm is not None:
        return case
    names = list(views)
    if len(names) < 2:
        raise PlannerError(f"{case.folder}: a pre-calibrated case needs two calibrated views, got {len(names)}")
    (K1, R1, C1), (K2, R2, C2) = (decompose_projection(views[n].P) for n in names[:2])
    middle = closest_point_of_rays(C1, R1[2], C2, R2[2])
    depths = [float(R[2] @ (middle - C)) for R, C in ((R1, C1), (R2, C2))]
    focal = float(np.mean([K1[0, 0], K1[1, 1], K2[0, 0], K2[1, 1]]))
    if not (all(math.isfinite(d) and d > 0 for d in depths) and math.isfinite(focal) and focal > 0):
        raise PlannerError(
            f"{case.folder}: the calibration files' optical axes do not meet in front of both sources "
            "(no common field to plan in)"
        )
    sod = float(np.mean(depths))
    sid = max(focal, 1.01 * sod)  # the C-arm's SID lies beyond the SOD; sid / pixel_mm is the focal length
    return replace(case, carm=CArmNominal(sid_mm=sid, sod_mm=sod, pixel_mm=sid / focal))
