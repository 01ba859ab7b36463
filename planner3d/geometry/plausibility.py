"""Is a calibrated view pair physically the C-arm it claims to be? (acceptance beyond thesis 6.1.4)

The thesis's rule (``geometry.quality``) looks only at residuals, and residuals can be tiny for a
wrong fit: spheres of a single level are coplanar, so a DLT fits them exactly whatever the camera
is. Here a calibration must also:

- have the spheres it was fitted to on every level of the object (levels from the object file's
  ``level`` column, or from gaps in z where the file has none) and enough of them, spread over the
  field (``coverage_reasons``);
- agree with the C-arm's nominal build and poses: source-to-image distance from the decomposed P
  (thesis eq. 3.17: f_px = SID / pixel), the angle between the two beams, and each beam closest to
  its own view's nominal beam (``nominal_geometry_reasons``);
- have a ground-truth error measured on spheres held out of the fit (``held_out_errors_mm``: k-fold
  refits of both views; the thesis's StereoCalError measured on the fitted spheres cannot expose an
  over-fitted camera).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import decompose_projection, project
from planner3d.geometry.triangulation import triangulate_optimal

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class GeometryTolerances:
    """What a calibration must show to be accepted (beyond the thesis's residual rule).

    Attributes:
        min_spheres_per_level: spheres of each level of the object found and fitted, per view.
        min_found_fraction: fraction of the object's spheres found in each view.
        min_spread_fraction: the fitted spheres' bounding box, as a fraction of the whole object's
            (both projected through the view's P): they must cover the object's image.
        sid_fraction: |SID from the decomposed P - nominal SID| / nominal SID (the README's C-arm:
            "about 1000 mm"; an intensifier's effective SID varies by a few %).
        view_angle_deg: |angle between the two beams - angle between the nominal beams|: the true
            pose differs from nominal by "a few degrees" (hardware README) and a hint read 5 deg off
            the analogue scale must still calibrate.
        beam_deg: each view's beam from its own nominal beam (the same allowance, plus the bed's
            and the object's tilt).
        folds: number of folds of the held-out ground-truth error.
    """

    min_spheres_per_level: int = 4
    min_found_fraction: float = 0.5
    min_spread_fraction: float = 0.5
    sid_fraction: float = 0.15
    view_angle_deg: float = 10.0
    beam_deg: float = 12.0
    folds: int = 5


def object_levels(
    groups: tuple[str, ...], X_world: Array, min_gap_fraction: float = 0.1
) -> tuple[tuple[str, ...], npt.NDArray[np.int64]]:
    """The object's levels: names (L,) and each sphere's level index (M,).

    Args:
        groups: shape (M,), the object file's ``level`` column ("" where it has none).
        X_world: shape (M, 3), the spheres' centres, mm.

    From the ``level`` column; a file without one is split where consecutive sphere heights (z)
    differ by more than ``min_gap_fraction`` of the object's height.
    """
    if len(groups) == len(X_world) and all(groups):
        names = tuple(dict.fromkeys(groups))
        return names, np.array([names.index(g) for g in groups], dtype=np.int64)
    z = np.asarray(X_world, dtype=np.float64)[:, 2]
    order = np.argsort(z)
    gaps = np.diff(z[order]) > min_gap_fraction * max(float(np.ptp(z)), 1e-9)
    level_sorted = np.concatenate([[0], np.cumsum(gaps)])
    index = np.empty(len(z), dtype=np.int64)
    index[order] = level_sorted
    return tuple(f"z ≈ {z[index == k].mean():.0f} mm" for k in range(int(index.max()) + 1)), index


def coverage_reasons(
    view_name: str,
    found: npt.NDArray[np.bool_],
    X_world: Array,
    levels: tuple[tuple[str, ...], npt.NDArray[np.int64]],
    P: Array,
    limits: GeometryTolerances = GeometryTolerances(),
) -> list[str]:
    """Reasons a view's fitted spheres do not pin its camera down (module docstring).

    Args:
        view_name: for the messages.
        found: shape (M,), the object's spheres found and fitted in this view.
        X_world: shape (M, 3), the object file's sphere centres, mm.
        levels: ``object_levels`` of the object.
        P: shape (3, 4), the view's calibrated camera.
    """
    reasons = []
    names, level = levels
    n, total = int(found.sum()), len(found)
    if n < limits.min_found_fraction * total:
        reasons.append(
            f"view {view_name}: only {n} of {total} calibration spheres were matched "
            f"(at least {limits.min_found_fraction:.0%} are needed)"
        )
    short = [
        f"{names[k]} {int(found[level == k].sum())}/{int((level == k).sum())}"
        for k in range(len(names))
        if found[level == k].sum() < min(limits.min_spheres_per_level, int((level == k).sum()))
    ]
    if short:
        reasons.append(
            f"view {view_name}: too few spheres matched on level(s) {', '.join(short)} "
            f"(at least {limits.min_spheres_per_level} on every level): "
            "spheres on too few levels are (nearly) coplanar and do not determine the camera"
        )
    x = project(P, X_world)
    if n >= 2 and np.all(np.isfinite(x)):
        area = lambda pts: float(np.prod(np.ptp(pts, axis=0)))
        spread = area(x[found]) / max(area(x), 1e-9)
        if spread < limits.min_spread_fraction:
            reasons.append(
                f"view {view_name}: the matched spheres cover only {spread:.0%} of the object's image "
                f"(at least {limits.min_spread_fraction:.0%}): "
                "they are not spread over the field"
            )
    return reasons


def beam(P: Array) -> Array:
    """(3,) unit direction of a camera's principal axis (source -> detector), world frame."""
    return decompose_projection(P)[1][2]


def angle_deg(a: Array, b: Array) -> float:
    """Angle between two unit vectors, degrees."""
    return float(np.degrees(np.arccos(np.clip(a @ b, -1.0, 1.0))))


def nominal_geometry_reasons(
    views: dict[str, ViewCalibration],
    nominal_beams: dict[str, Array],
    sid_mm: float,
    pixel_mm: float,
    limits: GeometryTolerances = GeometryTolerances(),
) -> list[str]:
    """Reasons two calibrated views are not the C-arm of the case's nominal values.

    Args:
        views: view name -> calibration (two views).
        nominal_beams: view name -> (3,) unit beam of the view's nominal pose (orbital/lateral hints).
        sid_mm, pixel_mm: the case's nominal source-to-image distance and detector pixel pitch.
    """
    reasons = []
    names = list(views)
    beams = {}
    for name in names:
        K, R, _ = decompose_projection(views[name].P)
        beams[name] = R[2]
        sid = float(np.sqrt(K[0, 0] * K[1, 1])) * pixel_mm  # f_px = SID / pixel (thesis eq. 3.17)
        if abs(sid - sid_mm) > limits.sid_fraction * sid_mm:
            reasons.append(
                f"view {name}: the calibrated source-to-image distance is {sid:.0f} mm, the C-arm's is {sid_mm:g} mm "
                f"(more than {limits.sid_fraction:.0%} off): the fit is not this C-arm's camera"
            )
    a, b = names
    measured, nominal = angle_deg(beams[a], beams[b]), angle_deg(nominal_beams[a], nominal_beams[b])
    if abs(measured - nominal) > limits.view_angle_deg:
        reasons.append(
            f"the calibrated beams of views {a} and {b} are {measured:.1f} deg apart, "
            f"their orbital hints {nominal:.1f} deg "
            f"(more than {limits.view_angle_deg:g} deg off)"
        )
    for name, other in ((a, b), (b, a)):
        own, theirs = angle_deg(beams[name], nominal_beams[name]), angle_deg(beams[name], nominal_beams[other])
        if own > limits.beam_deg:
            reasons.append(
                f"view {name}: the calibrated beam is {own:.1f} deg from the view's nominal pose "
                f"(more than {limits.beam_deg:g} deg)"
            )
        if theirs < own and nominal > limits.beam_deg:
            reasons.append(
                f"view {name}: the calibrated beam is closer to the nominal pose of view {other} "
                f"({theirs:.1f} deg) than to its own ({own:.1f} deg): "
                "the views' orbital hints or images look swapped"
            )
    return reasons


def fold_of(count: int, folds: int) -> npt.NDArray[np.int64]:
    """Fold index (count,) of each of ``count`` spheres in file order, round robin (every fold
    then holds spheres of every level: an object file lists its spheres level by level)."""
    return np.arange(count) % max(1, min(folds, count))


def held_out_errors_mm(
    X_world: Array,
    detections_raw: dict[str, Array],
    refit: Callable[[str, npt.NDArray[np.bool_]], ViewCalibration],
    folds: int = 5,
) -> Array:
    """Ground-truth error of each sphere triangulated from views fitted without it (k-fold).

    Args:
        X_world: shape (N, 3), the object file's centres of the spheres found in both views, mm.
        detections_raw: view name -> shape (N, 2), their raw centres (two views, same order).
        refit: (view name, mask (N,) of the spheres to leave out) -> that view calibrated without them.
        folds: the number of folds.

    Returns:
        shape (N,), |triangulated - object file| of each sphere while it was held out, mm.
    """
    names = list(detections_raw)
    fold = fold_of(len(X_world), folds)
    errors = np.full(len(X_world), np.nan)
    for k in range(int(fold.max()) + 1):
        out = fold == k
        v1, v2 = (refit(name, out) for name in names)
        x1 = v1.distortion.to_corrected(detections_raw[names[0]][out])
        x2 = v2.distortion.to_corrected(detections_raw[names[1]][out])
        errors[out] = np.linalg.norm(triangulate_optimal(v1.P, v2.P, x1, x2) - X_world[out], axis=1)
    return errors
