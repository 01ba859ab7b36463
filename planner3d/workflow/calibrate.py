"""Calibrate a case's two views (thesis Section 6.1): detection, correspondence, calibration, report.

``calibrate_case`` is what ``planner3d calibrate`` prints and what the viewer's Calibrate button
runs. For each view: the viewing circle, the sphere blobs and their sub-pixel centres, their
assignment to the object file (the nominal C-arm pose as a hint), and the view's calibration
(thesis loop, then joint refinement). Then the thesis's quality report on the spheres found in
both views, and its acceptance rule, with the ground-truth error measured on spheres held out of
the fit, and the plausibility checks of ``geometry.plausibility`` (every level matched, spread over
the field, the C-arm's nominal SID and poses); when they fail, the views are tried with their
nominal poses exchanged, and a calibration that only fits that way is refused as swapped hints.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, replace

import numpy as np
import numpy.typing as npt

from planner3d.detection.viewing_circle import ViewingCircle
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration, calibrate_view, refine_view
from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.carm import CArmGeometry, CArmPose, beam_direction, carm_projection
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.geometry.markers import MarkerSet
from planner3d.geometry.plausibility import (
    GeometryTolerances,
    coverage_reasons,
    held_out_errors_mm,
    nominal_geometry_reasons,
    object_levels,
)
from planner3d.geometry.quality import AcceptanceThresholds, QualityReport, held_out_backprojection, quality_report
from planner3d.io.case import RecordedCase
from planner3d.io.images import read_image
from planner3d.workflow.second_placement import describe_placement, with_second_placement
from planner3d.workflow.view_result import ViewResult, detect_and_match

Array = npt.NDArray[np.float64]
Progress = Callable[[str, float], None]

#: The object may sit this far from the isocentre along the beam (sets the expected blob size), mm.
DEPTH_RANGE_MM = 150.0
#: A view whose beam is more than this closer to the other view's nominal beam is "swapped", degrees.
SWAP_MARGIN_DEG = 5.0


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
            if self.report.backprojection_in_fit_px is not None:
                views[name]["backprojection_in_fit_px"] = asdict(self.report.backprojection_in_fit_px[name])
            if calibration.held_out_rms_px is not None:
                views[name]["reprojection_held_out_rms_raw_px"] = calibration.held_out_rms_px
        data = self.report.to_dict()
        data.pop("backprojection_px")
        return {
            "accepted": data.pop("accepted"),
            "reasons": data.pop("reasons"),
            "views": views,
            **data,
            "spheres_used": list(self.sphere_ids),
        }


def nominal_geometry(case: RecordedCase, image_shape: tuple[int, int]) -> CArmGeometry:
    """The C-arm build of the case's nominal values, for an image of ``image_shape`` (H, W)."""
    return CArmGeometry(
        sid_mm=case.carm.sid_mm,
        sod_mm=case.carm.sod_mm,
        pixel_mm=case.carm.pixel_mm,
        width_px=image_shape[1],
        height_px=image_shape[0],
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
    image: np.ndarray,
    objects: MarkerSet,
    P_nominal: Array,
    radius_range_px: tuple[float, float],
    model: str,
    source: str,
) -> ViewResult:
    """One view: viewing circle, spheres, correspondence, calibration."""
    circle, detections, match = detect_and_match(image, objects, P_nominal, radius_range_px, source)
    found = match.found
    centres = np.full((len(objects), 2), np.nan)
    centres[found] = detections.centres_px[match.detection_of_sphere[found]]
    calibration = (
        match.calibration
        if model == IntensifierDistortion.name and match.calibration is not None
        else fit_view(objects.centres_mm[found], centres[found], circle, model)
    )
    return ViewResult(circle, detections, match, calibration, centres)


def fit_view(X_world: Array, x_raw: Array, circle: ViewingCircle, model: str) -> ViewCalibration:
    """A view's calibration from matched spheres (N, 3) mm and their raw centres (N, 2) px."""
    return calibrate_view(X_world, x_raw, circle.centre_px, model=model, radius_px=circle.radius_px)


def require_calibration_images(case: RecordedCase) -> None:
    """PlannerError for a case whose views are pre-calibrated (nothing to calibrate)."""
    if case.precalibrated:
        raise PlannerError(
            f"{case.folder}: the views are pre-calibrated (calibration files, no calibration images): nothing to "
            "calibrate"
        )


def calibrate_case(
    case: RecordedCase,
    model: str = "intensifier",
    thresholds: AcceptanceThresholds = AcceptanceThresholds(),
    progress: Progress | None = None,
    tolerances: GeometryTolerances = GeometryTolerances(),
) -> CaseCalibration:
    """Calibrate both views of a case and report on them (thesis Section 6.1).

    Args:
        case: a loaded case with two views and their calibration images.
        model: the distortion model (``"intensifier"`` or ``"thesis_radial"``).
        thresholds: the acceptance rule's limits.
        tolerances: the plausibility checks' limits (``geometry.plausibility``).
        progress: called with (stage, fraction done) as the work goes on.

    Raises:
        PlannerError: an image without a circular field, too few spheres found (which ones),
            two views swapped or identical, an object file that does not match the images.
    """
    require_calibration_images(case)
    report_progress = progress or (lambda stage, fraction: None)
    if len(case.views) != 2:
        raise PlannerError(
            f"{case.name or case.title}: calibration needs exactly two views, the case has {len(case.views)}"
        )
    objects = case.load_calibration_object()
    radius_range = expected_radius_px(case, float(np.median(objects.diameters_mm)))
    images = {view.name: case.load_image(view.name, "calibration") for view in case.views}
    names = [view.name for view in case.views]
    if np.array_equal(images[names[0]], images[names[1]]):
        raise PlannerError(
            f"the calibration images of views {names[0]} and {names[1]} are identical: two different C-arm poses are "
            "needed"
        )
    results = {}
    for i, (name, other) in enumerate(zip(names, names[::-1])):
        report_progress(f"view {name}: detecting and matching spheres", i / 2)
        source = str(case.image_path(name, "calibration"))
        try:
            results[name] = calibrate_view_image(
                images[name], objects, nominal_projection(case, name, images[name].shape), radius_range, model, source
            )
        except PlannerError as own_failure:
            raise_if_swapped(
                images[name],
                objects,
                nominal_projection(case, other, images[name].shape),
                radius_range,
                source,
                name,
                other,
            )
            raise own_failure
    check_not_swapped(case, names, results, images[names[0]].shape)
    for name in names:  # issue 21.3: a second placement of the object, fitted jointly with the first
        second = case.second_calibration_path(name)
        if second is not None:
            report_progress(f"view {name}: the object's second placement", 0.7)
            try:
                results[name], placement = with_second_placement(
                    results[name], read_image(second), objects, radius_range, model, str(second)
                )
            except PlannerError as exc:  # an optional image: the first placement's calibration stands
                report_progress(f"view {name}: the second calibration image is not used: {exc}", 0.75)
            else:
                report_progress(f"view {name}: {describe_placement(placement)}", 0.75)
    report_progress("quality report", 0.8)
    both = results[names[0]].match.found & results[names[1]].match.found
    if both.sum() < 6:
        missing = ", ".join(np.array(objects.ids)[~both])
        swapped = "; ".join(swapped_hint_reasons(case, objects, images, names, radius_range, model, tolerances))
        raise PlannerError(
            f"only {both.sum()} spheres were found in both views (missing in one or both: {missing}); at least 6 are "
            "needed" + (f": {swapped}" if swapped else "")
        )
    report, coverage = judge_calibration(case, objects, results, images[names[0]].shape, thresholds, tolerances)
    if all(coverage.values()):  # neither view matched well: were they matched with each other's pose?
        report_progress("trying the views with their nominal poses exchanged", 0.9)
        swapped = swapped_hint_reasons(case, objects, images, names, radius_range, model, tolerances)
        if swapped:
            report = replace(report, accepted=False, reasons=report.reasons + tuple(swapped))
    missing = {name: tuple(np.array(objects.ids)[~results[name].match.found]) for name in names}
    report_progress("done", 1.0)
    detections = {name: results[name].centres_raw_px[both] for name in names}
    views = {name: results[name].calibration for name in names}
    return CaseCalibration(views, results, tuple(np.array(objects.ids)[both]), detections, missing, report, objects)


def judge_calibration(
    case: RecordedCase,
    objects: MarkerSet,
    results: dict[str, ViewResult],
    shape: tuple[int, int],
    thresholds: AcceptanceThresholds,
    tolerances: GeometryTolerances,
) -> tuple[QualityReport, dict[str, list[str]]]:
    """The quality report of two calibrated views (their matched spheres) with the plausibility
    checks' reasons added, and each view's coverage reasons. What ``calibrate_case`` reports, and
    what the calibration cache recomputes from a stored entry's detections and cameras."""
    names = list(results)
    both = results[names[0]].match.found & results[names[1]].match.found
    detections = {name: results[name].centres_raw_px[both] for name in names}
    views = {name: results[name].calibration for name in names}
    coverage, geometry = plausibility_reasons(case, objects, results, dict(zip(names, names)), shape, tolerances)
    implausible = [reason for name in names for reason in coverage[name]] + geometry
    held_out, method = None, "in fit (not held out: the calibration failed the checks below)"
    if not implausible:
        held_out, method, implausible = held_out_ground_truth(objects, results, names, both, tolerances.folds)
    back = {
        name: held_out_backprojection(views[name], detections[name], np.cumsum(results[name].match.found)[both] - 1)
        for name in names
    }
    report = replace(
        quality_report(
            objects.centres_mm[both],
            detections,
            views,
            thresholds,
            held_out_errors_mm=held_out,
            held_out_backprojection_px=None if any(b is None for b in back.values()) else back,
        ),
        ground_truth_method=method,
    )
    if implausible:
        report = replace(report, accepted=False, reasons=report.reasons + tuple(implausible))
    return report, coverage


def held_out_ground_truth(
    objects: MarkerSet, results: dict[str, ViewResult], names: list[str], both: npt.NDArray[np.bool_], folds: int
) -> tuple[Array | None, str, list[str]]:
    """Each sphere's ground-truth error with both views refitted without it (k-fold), the
    method's name, and a reason if it could not be measured. Each refit is the joint refinement
    started from the view's full fit (the same minimum without the held-out spheres, in far fewer
    iterations than from scratch)."""
    rows = np.flatnonzero(both)

    def refit(name: str, out: npt.NDArray[np.bool_]) -> ViewCalibration:
        keep = results[name].match.found.copy()
        keep[rows[out]] = False
        if keep.sum() < 6:
            raise PlannerError(f"view {name} keeps {keep.sum()} spheres, 6 are needed")
        return refine_view(objects.centres_mm[keep], results[name].centres_raw_px[keep], results[name].calibration)

    detections = {name: results[name].centres_raw_px[both] for name in names}
    try:
        return (
            held_out_errors_mm(objects.centres_mm[both], detections, refit, folds),
            f"held out ({folds}-fold refits of both views)",
            [],
        )
    except PlannerError as exc:
        return (
            None,
            "in fit",
            [f"the ground-truth error could not be measured on spheres held out of the fit ({exc}): too few spheres"],
        )


def plausibility_reasons(
    case: RecordedCase,
    objects: MarkerSet,
    results: dict[str, ViewResult],
    hints: dict[str, str],
    shape: tuple[int, int],
    tolerances: GeometryTolerances,
) -> tuple[dict[str, list[str]], list[str]]:
    """``geometry.plausibility``'s reasons for a calibrated pair: per view, its spheres' coverage;
    and the pair's against the nominal geometry. ``hints``: view name -> the view whose nominal
    pose it was matched with."""
    levels = object_levels(objects.groups, objects.centres_mm)
    coverage = {
        name: coverage_reasons(name, result.match.found, objects.centres_mm, levels, result.calibration.P, tolerances)
        for name, result in results.items()
    }
    geometry = nominal_geometry(case, shape)
    beams = {
        name: beam_direction(geometry, CArmPose(case.view(hint).orbital_deg, case.view(hint).lateral_mm))
        for name, hint in hints.items()
    }
    views = {name: result.calibration for name, result in results.items()}
    return coverage, nominal_geometry_reasons(views, beams, case.carm.sid_mm, case.carm.pixel_mm, tolerances)


def swapped_hint_reasons(
    case: RecordedCase,
    objects: MarkerSet,
    images: dict[str, np.ndarray],
    names: list[str],
    radius_range,
    model: str,
    tolerances: GeometryTolerances,
) -> list[str]:
    """After a pair failed the plausibility checks: a reason if each image calibrates plausibly
    with the other view's nominal pose (the views' orbital/lateral hints, or the images, swapped)."""
    exchanged = dict(zip(names, names[::-1]))
    if (
        case.view(names[0]).orbital_deg == case.view(names[1]).orbital_deg
        and case.view(names[0]).lateral_mm == case.view(names[1]).lateral_mm
    ):
        return []
    try:
        results = {
            name: calibrate_view_image(
                images[name], objects, nominal_projection(case, hint, images[name].shape), radius_range, model, name
            )
            for name, hint in exchanged.items()
        }
    except PlannerError:
        return []
    coverage, geometry = plausibility_reasons(case, objects, results, exchanged, images[names[0]].shape, tolerances)
    if any(coverage.values()) or geometry:
        return []
    a, b = names
    found = {name: int(result.match.found.sum()) for name, result in results.items()}
    return [
        f"the orbital hints of views {a} and {b} look swapped (orbital_deg {case.view(a).orbital_deg:g} and "
        f"{case.view(b).orbital_deg:g}): with the two views' nominal poses exchanged every check passes ({found[a]} "
        f"and {found[b]} spheres matched): correct orbital_deg / lateral_mm in case.json (or the calibration images "
        "are in the wrong views)"
    ]


def raise_if_swapped(image, objects, P_other, radius_range, source: str, name: str, other: str) -> None:
    """After a view failed to match its own nominal pose: refuse it as swapped if it matches the other's."""
    try:
        calibrate_view_image(image, objects, P_other, radius_range, IntensifierDistortion.name, source)
    except PlannerError:
        return
    raise PlannerError(
        f"{source}: this image matches the nominal pose of view {other}, not {name}: the two views appear swapped"
    )


def check_not_swapped(
    case: RecordedCase, names: list[str], results: dict[str, ViewResult], shape: tuple[int, int]
) -> None:
    """Refuse two views whose calibrated beams match each other's nominal pose better than their own."""
    geometry = nominal_geometry(case, shape)
    nominal = {
        name: beam_direction(geometry, CArmPose(case.view(name).orbital_deg, case.view(name).lateral_mm))
        for name in names
    }
    if np.degrees(np.arccos(np.clip(nominal[names[0]] @ nominal[names[1]], -1, 1))) < 2 * SWAP_MARGIN_DEG:
        return  # nominal poses too close to tell
    beams = {name: decompose_projection(results[name].calibration.P)[1][2] for name in names}
    angle = lambda a, b: np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0)))
    own = [angle(beams[n], nominal[n]) for n in names]
    other = [angle(beams[n], nominal[m]) for n, m in zip(names, names[::-1])]
    if all(o + SWAP_MARGIN_DEG < w for o, w in zip(other, own)):
        raise PlannerError(
            f"views {names[0]} and {names[1]} appear swapped: the {names[0]} image was taken from the {names[1]} pose "
            f"and vice versa (beam {own[0]:.0f} deg from its own nominal pose, {other[0]:.0f} deg from the other's)"
        )
