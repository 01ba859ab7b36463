"""Calibrate a case's two views (thesis Section 6.1): detection, correspondence, calibration, report.

``calibrate_case`` is what ``planner3d calibrate`` prints and what the viewer's Calibrate button
runs. For each view: the viewing circle, the sphere blobs and their sub-pixel centres, their
assignment to the object file (the nominal C-arm pose as a hint), and the view's calibration
(thesis loop, then joint refinement). Then the thesis's quality report on the spheres found in
both views, and its acceptance rule.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from planner3d.detection.correspondence import SphereMatch, match_spheres
from planner3d.detection.spheres import SphereDetections, detect_spheres
from planner3d.detection.viewing_circle import ViewingCircle, find_viewing_circle
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration, calibrate_view
from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.geometry.quality import AcceptanceThresholds, QualityReport, quality_report
from planner3d.io.case import RecordedCase
from planner3d.io.marker_files import MarkerSet
from planner3d.geometry.carm import CArmGeometry, CArmPose, beam_direction, carm_projection

Array = npt.NDArray[np.float64]
Progress = Callable[[str, float], None]

#: The object may sit this far from the isocentre along the beam (sets the expected blob size), mm.
DEPTH_RANGE_MM = 150.0
#: A view whose beam is more than this closer to the other view's nominal beam is "swapped", degrees.
SWAP_MARGIN_DEG = 5.0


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


@dataclass(frozen=True, eq=False)
class CaseCalibration:
    """Both views calibrated, and the thesis's report.

    Attributes:
        views: view name -> calibration (the case's view order).
        results: view name -> ViewResult (detections, match, circle).
        sphere_ids: ids of the spheres found in both views (rows of ``detections_raw``).
        detections_raw: view name -> shape (N, 2), their raw centres, same order.
        missing: view name -> ids of the object's spheres not found in that view.
        report: the thesis's quality report on the spheres found in both views.
        object: the calibration object's marker set.
    """

    views: dict[str, ViewCalibration]
    results: dict[str, ViewResult]
    sphere_ids: tuple[str, ...]
    detections_raw: dict[str, Array]
    missing: dict[str, tuple[str, ...]]
    report: QualityReport
    object: MarkerSet

    @property
    def accepted(self) -> bool:
        return self.report.accepted

    def to_dict(self) -> dict:
        """The JSON object of ``planner3d calibrate --json`` (assets/spec/recorded-case.md)."""
        views = {}
        for name, calibration in self.views.items():
            result = self.results[name]
            views[name] = {
                "P": calibration.P.tolist(),
                "distortion": calibration.distortion.to_dict(),
                "spheres_found": int(result.match.found.sum()),
                "missing_spheres": list(self.missing[name]),
                "spurious_blobs": int(len(result.match.spurious)),
                "orientation": result.match.orientation,
                "viewing_circle": {"centre_px": list(result.circle.centre_px), "radius_px": result.circle.radius_px},
                "reprojection_rms_raw_px": calibration.rms_px,
                "backprojection_px": asdict(self.report.backprojection_px[name]),
            }
        data = self.report.to_dict()
        data.pop("backprojection_px")
        return {"accepted": data.pop("accepted"), "reasons": data.pop("reasons"), "views": views, **data, "spheres_used": list(self.sphere_ids)}


def nominal_geometry(case: RecordedCase, image_shape: tuple[int, int]) -> CArmGeometry:
    """The C-arm build of the case's nominal values, for an image of ``image_shape`` (H, W)."""
    return CArmGeometry(
        sid_mm=case.carm.sid_mm, sod_mm=case.carm.sod_mm, pixel_mm=case.carm.pixel_mm, width_px=image_shape[1], height_px=image_shape[0]
    )


def nominal_projection(case: RecordedCase, view_name: str, image_shape: tuple[int, int]) -> Array:
    """The camera of a view's nominal pose (a hint for correspondence), world = bed frame."""
    view = case.view(view_name)
    return carm_projection(nominal_geometry(case, image_shape), CArmPose(view.orbital_deg, view.lateral_mm))


def expected_radius_px(case: RecordedCase, diameter_mm: float) -> tuple[float, float]:
    """(min, max) imaged radius of a sphere anywhere within ``DEPTH_RANGE_MM`` of the isocentre."""
    near, far = case.carm.sod_mm - DEPTH_RANGE_MM, case.carm.sod_mm + DEPTH_RANGE_MM
    radius = 0.5 * diameter_mm * case.carm.sid_mm / case.carm.pixel_mm
    return 0.85 * radius / far, 1.15 * radius / near


def calibrate_view_image(
    image: np.ndarray, objects: MarkerSet, P_nominal: Array, radius_range_px: tuple[float, float], model: str, source: str
) -> ViewResult:
    """One view: viewing circle, spheres, correspondence, calibration."""
    circle = find_viewing_circle(image, source)
    detections = detect_spheres(image, circle, radius_range_px)
    try:
        match = match_spheres(objects.centres_mm, detections.centres_px, P_nominal, circle.centre_px, ids=objects.ids, radius_px=circle.radius_px)
    except PlannerError as exc:
        raise PlannerError(f"{source}: {exc}") from None
    found = match.found
    centres = np.full((len(objects), 2), np.nan)
    centres[found] = detections.centres_px[match.detection_of_sphere[found]]
    calibration = match.calibration if model == IntensifierDistortion.name and match.calibration is not None else \
        calibrate_view(objects.centres_mm[found], centres[found], circle.centre_px, model=model, radius_px=circle.radius_px)  # fmt: skip
    return ViewResult(circle, detections, match, calibration, centres)


def calibrate_case(
    case: RecordedCase,
    model: str = "intensifier",
    thresholds: AcceptanceThresholds = AcceptanceThresholds(),
    progress: Progress | None = None,
) -> CaseCalibration:
    """Calibrate both views of a case and report on them (thesis Section 6.1).

    Args:
        case: a loaded case with two views and their calibration images.
        model: the distortion model (``"intensifier"`` or ``"thesis_radial"``).
        thresholds: the acceptance rule's limits.
        progress: called with (stage, fraction done) as the work goes on.

    Raises:
        PlannerError: an image without a circular field, too few spheres found (which ones),
            two views swapped or identical, an object file that does not match the images.
    """
    report_progress = progress or (lambda stage, fraction: None)
    if len(case.views) != 2:
        raise PlannerError(f"{case.name or case.title}: calibration needs exactly two views, the case has {len(case.views)}")
    objects = case.load_calibration_object()
    radius_range = expected_radius_px(case, float(np.median(objects.diameters_mm)))
    images = {view.name: case.load_image(view.name, "calibration") for view in case.views}
    names = [view.name for view in case.views]
    if np.array_equal(images[names[0]], images[names[1]]):
        raise PlannerError(f"the calibration images of views {names[0]} and {names[1]} are identical: two different C-arm poses are needed")
    results = {}
    for i, (name, other) in enumerate(zip(names, names[::-1])):
        report_progress(f"view {name}: detecting and matching spheres", i / 2)
        source = str(case.image_path(name, "calibration"))
        try:
            results[name] = calibrate_view_image(images[name], objects, nominal_projection(case, name, images[name].shape), radius_range, model, source)
        except PlannerError as own_failure:
            raise_if_swapped(images[name], objects, nominal_projection(case, other, images[name].shape), radius_range, source, name, other)
            raise own_failure
    check_not_swapped(case, names, results, images[names[0]].shape)
    report_progress("quality report", 0.95)
    both = results[names[0]].match.found & results[names[1]].match.found
    if both.sum() < 6:
        missing = ", ".join(np.array(objects.ids)[~both])
        raise PlannerError(f"only {both.sum()} spheres were found in both views (missing in one or both: {missing}); at least 6 are needed")
    detections = {name: results[name].centres_raw_px[both] for name in names}
    views = {name: results[name].calibration for name in names}
    report = quality_report(objects.centres_mm[both], detections, views, thresholds)
    missing = {name: tuple(np.array(objects.ids)[~results[name].match.found]) for name in names}
    report_progress("done", 1.0)
    return CaseCalibration(views, results, tuple(np.array(objects.ids)[both]), detections, missing, report, objects)


def raise_if_swapped(image, objects, P_other, radius_range, source: str, name: str, other: str) -> None:
    """After a view failed to match its own nominal pose: refuse it as swapped if it matches the other's."""
    try:
        calibrate_view_image(image, objects, P_other, radius_range, IntensifierDistortion.name, source)
    except PlannerError:
        return
    raise PlannerError(f"{source}: this image matches the nominal pose of view {other}, not {name}: the two views appear swapped")


def check_not_swapped(case: RecordedCase, names: list[str], results: dict[str, ViewResult], shape: tuple[int, int]) -> None:
    """Refuse two views whose calibrated beams match each other's nominal pose better than their own."""
    geometry = nominal_geometry(case, shape)
    nominal = {name: beam_direction(geometry, CArmPose(case.view(name).orbital_deg, case.view(name).lateral_mm)) for name in names}
    if np.degrees(np.arccos(np.clip(nominal[names[0]] @ nominal[names[1]], -1, 1))) < 2 * SWAP_MARGIN_DEG:
        return  # nominal poses too close to tell
    beams = {name: decompose_projection(results[name].calibration.P)[1][2] for name in names}
    angle = lambda a, b: np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0)))
    own = [angle(beams[n], nominal[n]) for n in names]
    other = [angle(beams[n], nominal[m]) for n, m in zip(names, names[::-1])]
    if all(o + SWAP_MARGIN_DEG < w for o, w in zip(other, own)):
        raise PlannerError(
            f"views {names[0]} and {names[1]} appear swapped: the {names[0]} image was taken from the {names[1]} pose and vice versa "
            f"(beam {own[0]:.0f} deg from its own nominal pose, {other[0]:.0f} deg from the other's)"
        )
