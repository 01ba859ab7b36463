"""The wrist's four markers in the target images (thesis Sections 5.2.2, 6.2).

The thesis found every circle in the target images and made the user click each marker; a click
within 5 px of a circle centre took that centre. Here the candidates are the sphere blobs of the
marker size (``spheres.detect_spheres``), each centre measured by a model fit of the marker and
the structures under it (``marker_fit``: the detector's centroid is pulled by up to a few px
towards a washer ring or the yoke's edge), a click snaps the same way (a click where the
detector found nothing is measured there, ``measure_clicked_marker``), and the four markers can
be labelled without any click: candidate pairs across the two views that satisfy the epipolar
constraint are triangulated, and the four 3D points (and labels) whose rigid fit to the marker
file is best, with the needle pointing into the imaged volume and the arm base upright, are
M1-M4. A marker the detector missed in one view (on a washer's edge) is recovered where the
other three put it (``marker_fit``). A user corrects a label with ``relabel_marker``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from planner3d.detection.marker_fit import MarkerShape, fit_marker_shape, measure_marker
from planner3d.detection.spheres import attenuation_image, detect_spheres
from planner3d.detection.viewing_circle import ViewingCircle
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.epipolar import epipolar_lines, fundamental_from_projections, point_line_distance
from planner3d.geometry.markers import MarkerSet
from planner3d.geometry.stereo import triangulate_raw
from planner3d.geometry.transforms import invert_rigid, rigid_fit, transform_points
from planner3d.geometry.triangulation import closest_point_of_rays

Array = npt.NDArray[np.float64]

#: A click snaps to a candidate within this distance (thesis Section 6.2), px.
SNAP_RADIUS_PX = 5.0
#: Candidate pairs farther than this from each other's epipolar line are not the same marker, px
#: (the C-arm is re-positioned after calibration: the target images' epipolar lines are a few px off).
EPIPOLAR_GATE_PX = 12.0
#: Pairwise marker distances may differ from the marker file by this much in a labelling, mm.
DISTANCE_GATE_MM = 2.0
#: A labelling is accepted when its rigid-fit RMS residual is below this, mm.
ACCEPT_RMS_MM = 1.0
#: A candidate this close to where the other three markers put a marker is that marker, px.
RECOVERY_GATE_PX = 4.0
#: A recovered marker is measured within this distance of where the other three put it, px.
RECOVERY_SEARCH_PX = 6.0
#: The model fit may move a detected marker centre this far, px (the detector's worst pull, on a
#: washer ring's edge, is under 4 px).
REFINE_SEARCH_PX = 5.0
#: Scales of a labelling's cost: the rigid fit's RMS, mm, and the arm base's tilt, degrees.
RMS_SCALE_MM = 0.25
TILT_SCALE_DEG = 5.0


def marker_candidates(image: np.ndarray, circle: ViewingCircle, radius_range_px: tuple[float, float]) -> Array:
    """Sub-pixel centres (K, 2) of every blob of the wrist markers' size in a target image: found
    by the sphere detector, each measured by the model fit (``refine_marker_centres``)."""
    detections = detect_spheres(image, circle, radius_range_px)
    if len(detections) == 0:
        return detections.centres_px
    attenuation = attenuation_image(image, radius_range_px[1])
    return refine_marker_centres(attenuation, detections.centres_px, detections.merged, radius_range_px)


def refine_marker_centres(
    attenuation: Array, centres_px: Array, merged: npt.NDArray[np.bool_], radius_range_px: tuple[float, float]
) -> Array:
    """The detector's marker centres (K, 2) re-measured by the model fit (``marker_fit``).

    The detector's centroid is taken against an annulus plane: a marker over a washer ring, a
    link's or the yoke's edge is pulled towards the structure, by up to a few px. The model fit
    explains the window as the marker's chord profile (the image's own radius and blur,
    ``fit_marker_shape``) on a plane and two blurred curved steps, so the structure under it
    is modelled, not averaged in. A blob split from a touching pair (``merged`` (K,)) keeps the
    pair's joint fit, and a blob the model fit does not confirm within ``REFINE_SEARCH_PX`` keeps
    the detector's centre.
    """
    centres = np.array(centres_px, dtype=np.float64).reshape(-1, 2)
    single = ~np.asarray(merged, dtype=bool)
    if not single.any():
        return centres
    shape = fit_marker_shape(attenuation, centres[single], float(np.sqrt(radius_range_px[0] * radius_range_px[1])))
    for k in np.flatnonzero(single):
        fit = measure_marker(attenuation, centres[k], shape, REFINE_SEARCH_PX)
        if fit is not None:
            centres[k] = fit.centre_px
    return centres


def measure_clicked_marker(
    image: np.ndarray, candidates: Array, click_px: npt.ArrayLike, radius_range_px: tuple[float, float]
) -> Array | None:
    """A marker click with no candidate near it (the detector missed that marker): the marker
    measured within ``SNAP_RADIUS_PX`` of the click by the model fit (``marker_fit``), its profile
    from the image's candidates (K, 2); None without candidates or when no marker is there."""
    if len(candidates) == 0:
        return None
    attenuation = attenuation_image(image, radius_range_px[1])
    shape = fit_marker_shape(attenuation, candidates, float(np.sqrt(radius_range_px[0] * radius_range_px[1])))
    fit = measure_marker(attenuation, np.asarray(click_px, dtype=np.float64), shape, SNAP_RADIUS_PX)
    return None if fit is None else fit.centre_px


def snap_to_candidate(candidates: Array, click_px: npt.ArrayLike, radius_px: float = SNAP_RADIUS_PX) -> Array | None:
    """The candidate centre within ``radius_px`` of a click (nearest), or None (thesis 6.2)."""
    if len(candidates) == 0:
        return None
    d = np.linalg.norm(candidates - np.asarray(click_px, dtype=np.float64), axis=1)
    i = int(np.argmin(d))
    return candidates[i] if d[i] <= radius_px else None


@dataclass(frozen=True, eq=False)
class MarkerLabelling:
    """M1-M4 found in both target images.

    Attributes:
        pixels: view name -> marker id -> (2,) raw px, for the two views.
        world_mm: marker id -> (3,) triangulated centre, world mm.
        rms_mm: RMS residual of the rigid fit of the marker file to them, mm.
        found: view name -> marker id -> the index of the candidate labelled, or None where the
            marker was recovered (measured where the other three put it, ``recover_marker``).
    """

    pixels: dict[str, dict[str, Array]]
    world_mm: dict[str, Array]
    rms_mm: float
    found: dict[str, dict[str, int | None]] = field(default_factory=dict)

    def recovered(self, view: str) -> tuple[str, ...]:
        """The markers of ``view`` that were not among its candidates."""
        return tuple(m for m, k in self.found.get(view, {}).items() if k is None)


def label_wrist_markers(
    candidates: dict[str, Array],
    views: dict[str, ViewCalibration],
    markers: MarkerSet,
    images: dict[str, np.ndarray] | None = None,
    radius_range_px: tuple[float, float] | None = None,
    T_base_wrist: Array | None = None,
) -> MarkerLabelling:
    """Label M1-M4 in both views from the marker file and epipolar consistency.

    Four candidate pairs that agree with the marker file's distances are triangulated and the
    labelling whose rigid fit is best is kept, among those whose needle points into the imaged
    volume (``needle_points_at_views``). The four markers are coplanar and nearly symmetric: a
    half turn about l2 (M3 <-> M4), about l1 (M1 <-> M2) or about their plane's normal (both
    swaps) changes the rigid fit by < 0.1 mm, less than triangulation noise. The first two
    reverse the needle; the third is told apart by the arm: with ``T_base_wrist`` (forward
    kinematics at imaging) the labelling whose arm base stands upright in the world (the
    calibration object and the arm's rail both rest on the table) is preferred
    (``labelling_cost``). When no four agree and the images are given, three that agree fix the
    wrist pose, and the fourth marker is measured where the pose puts it in each view
    (``recover_marker``).

    Args:
        candidates: view name -> (K, 2) candidate centres, raw px (two views).
        views: view name -> calibration (same names).
        markers: the wrist-marker file (wrist frame, mm).
        images: view name -> target image, to recover a marker the detector missed (optional).
        radius_range_px: the markers' expected imaged radius range, px (needed with ``images``).
        T_base_wrist: (4, 4) the wrist in the arm base at the imaging joint angles (optional).

    Raises:
        PlannerError: no set of four candidates fits the marker file within ``ACCEPT_RMS_MM``.
    """
    (name_a, name_b) = list(views)
    a, b = candidates[name_a], candidates[name_b]
    pairs = epipolar_pairs(a, b, views[name_a], views[name_b])
    model = markers.centres_mm
    model_distances = np.linalg.norm(model[:, None] - model[None], axis=2)
    X = (
        triangulate_raw(views[name_a], views[name_b], a[pairs[:, 0]], b[pairs[:, 1]])
        if len(pairs)
        else np.zeros((0, 3))
    )
    distances = np.linalg.norm(X[:, None] - X[None], axis=2)
    best: tuple[float, MarkerLabelling | None] = (np.inf, None)
    for chosen in consistent_labellings(pairs, distances, model_distances):
        idx = np.array(chosen)
        T, rms = rigid_fit(model, X[idx])
        cost = labelling_cost(T, rms, T_base_wrist)
        if cost < best[0] and needle_points_at_views(T, views):
            found = {
                name_a: dict(zip(markers.ids, pairs[idx, 0].tolist())),
                name_b: dict(zip(markers.ids, pairs[idx, 1].tolist())),
            }
            pixels = {
                name_a: {m: a[k] for m, k in found[name_a].items()},
                name_b: {m: b[k] for m, k in found[name_b].items()},
            }
            best = (cost, MarkerLabelling(pixels, dict(zip(markers.ids, X[idx])), float(rms), found))
    if best[1] is None and images is not None and radius_range_px is not None:
        best = (
            None,
            recovered_labelling(
                candidates, views, markers, images, radius_range_px, T_base_wrist, pairs, X, distances, model_distances
            ),
        )
    labelling = best[1]
    if labelling is None and len(pairs) < len(markers):
        searched = (
            "and no missing marker was found where the others put it"
            if images is not None
            else "(no images given to look for a missed one)"
        )
        raise PlannerError(
            f"only {len(pairs)} marker candidates agree between the two target images {searched}; "
            f"{len(markers)} wrist markers are needed: click the markers instead"
        )
    if labelling is None:
        raise PlannerError(
            f"no four marker candidates fit the wrist-marker file within {ACCEPT_RMS_MM} mm: click the markers instead"
        )
    return labelling


def labelling_cost(T_world_wrist: Array, rms_mm: float, T_base_wrist: Array | None) -> float:
    """How unlikely a labelling is: inf beyond ``ACCEPT_RMS_MM``, else (rms / ``RMS_SCALE_MM``)^2
    plus, with ``T_base_wrist``, (tilt / ``TILT_SCALE_DEG``)^2, the tilt being the angle between
    the arm base's z axis and the world's z axis (either sense), degrees."""
    if rms_mm > ACCEPT_RMS_MM:
        return np.inf
    cost = (rms_mm / RMS_SCALE_MM) ** 2
    if T_base_wrist is not None:
        base_z = (T_world_wrist @ invert_rigid(T_base_wrist))[:3, 2]
        cost += (np.degrees(np.arccos(min(abs(base_z[2]), 1.0))) / TILT_SCALE_DEG) ** 2
    return float(cost)


def needle_points_at_views(T_world_wrist: Array, views: dict[str, ViewCalibration]) -> bool:
    """Whether the needle (-x of the wrist frame, (4, 4) T_world_wrist) points towards the views'
    isocentre (the point nearest both principal rays): the arm aims into the imaged volume."""
    (P1, P2) = (v.P for v in views.values())
    rays = []
    for P in (P1, P2):
        _, R, C = decompose_projection(P)
        rays += [C, R[2]]
    iso = closest_point_of_rays(*rays)
    return bool((iso - T_world_wrist[:3, 3]) @ T_world_wrist[:3, 0] < 0)


def recovered_labelling(
    candidates, views, markers, images, radius_range_px, T_base_wrist, pairs, X, distances, model_distances
):
    """The labelling from three agreeing candidate pairs whose fourth marker is recovered in both
    views (``recover_marker``), the three tried most likely first (``labelling_cost``), or None.
    The arguments are ``label_wrist_markers``'s and its intermediate results (pairs (P, 2), their
    triangulations (P, 3), their distances (P, P), the marker file's distances (4, 4))."""
    names = list(views)
    model = markers.centres_mm
    partial = []
    for missing in range(len(markers)):
        rest = [k for k in range(len(markers)) if k != missing]
        for chosen in consistent_labellings(pairs, distances, model_distances[np.ix_(rest, rest)]):
            idx = np.array(chosen)
            T, rms = rigid_fit(model[rest], X[idx])
            if needle_points_at_views(T, views):
                partial.append((labelling_cost(T, rms, T_base_wrist), missing, rest, idx, T))
    attenuation, shapes = {}, {}
    for _, missing, rest, idx, T in sorted(
        partial, key=lambda p: p[0]
    ):  # most likely first: the first recovered is kept
        found = {n: dict(zip([markers.ids[k] for k in rest], pairs[idx, i].tolist())) for i, n in enumerate(names)}
        pixels = {}
        for i, n in enumerate(names):
            found_px = candidates[n][pairs[idx, i]]
            if n not in attenuation:
                attenuation[n] = attenuation_image(images[n], radius_range_px[1])
                shapes[n] = fit_marker_shape(
                    attenuation[n], found_px, float(np.sqrt(radius_range_px[0] * radius_range_px[1]))
                )
            point, k = recover_marker(
                attenuation[n], candidates[n], views[n], T, model[rest], found_px, model[missing], shapes[n]
            )
            if point is None:
                break
            found[n][markers.ids[missing]] = k
            pixels[n] = point
        if len(pixels) < 2:
            continue
        x4 = triangulate_raw(views[names[0]], views[names[1]], pixels[names[0]][None], pixels[names[1]][None])[0]
        world = np.empty((len(markers), 3))
        world[rest], world[missing] = X[idx], x4
        T4, rms = rigid_fit(model, world)
        if rms > ACCEPT_RMS_MM or not needle_points_at_views(T4, views):
            continue
        found = {n: {m: found[n][m] for m in markers.ids} for n in names}
        px = {n: {m: (candidates[n][k] if k is not None else pixels[n]) for m, k in found[n].items()} for n in names}
        return MarkerLabelling(px, dict(zip(markers.ids, world)), float(rms), found)
    return None


def recover_marker(
    attenuation: Array,
    candidates: Array,
    view: ViewCalibration,
    T_world_wrist: Array,
    found_wrist_mm: Array,
    found_px: Array,
    missing_wrist_mm: Array,
    shape: MarkerShape,
) -> tuple[Array | None, int | None]:
    """Where the wrist pose puts a marker in one view, and what is there.

    The pose (from three markers, (4, 4)) projects the missing marker (3,); the prediction is
    shifted by the mean offset of the three found markers (K, 2) from their own projections (the
    C-arm's re-positioning after calibration moves the whole image). A candidate within
    ``RECOVERY_GATE_PX`` of it is taken (index returned); otherwise the marker is measured there
    by the model fit (``marker_fit.measure_marker``, index None).

    Returns:
        ((2,) raw px or None when nothing is there, the candidate index or None).
    """
    shift = np.mean(found_px - view.project_raw(transform_points(T_world_wrist, found_wrist_mm)), axis=0)
    predicted = view.project_raw(transform_points(T_world_wrist, missing_wrist_mm[None]))[0] + shift
    if len(candidates):
        d = np.linalg.norm(candidates - predicted, axis=1)
        k = int(np.argmin(d))
        if d[k] <= RECOVERY_GATE_PX:
            return candidates[k], k
    fit = measure_marker(attenuation, predicted, shape, RECOVERY_SEARCH_PX)
    return (None, None) if fit is None else (fit.centre_px, None)


def relabel_marker(
    labelling: MarkerLabelling,
    view: str,
    marker_id: str,
    point_px: npt.ArrayLike,
    views: dict[str, ViewCalibration],
    markers: MarkerSet,
    candidate: int | None = None,
) -> MarkerLabelling:
    """The labelling with ``marker_id`` of ``view`` moved to ``point_px`` (a user's correction).

    If another marker of that view sat there (within ``SNAP_RADIUS_PX``), the two labels swap.
    Both views' points are re-triangulated and the marker file refitted.

    Args:
        labelling: the labelling to correct.  view, marker_id: which label.
        point_px: (2,) raw px, normally a candidate centre.  candidate: its index, if one.
        views: the calibrations.  markers: the marker file.

    Raises:
        PlannerError: an unknown view or marker id.
    """
    if view not in labelling.pixels or marker_id not in labelling.pixels[view]:
        raise PlannerError(
            f"no marker {marker_id!r} in view {view!r} to relabel "
            f"(views: {', '.join(labelling.pixels)}; markers: {', '.join(markers.ids)})"
        )
    point = np.asarray(point_px, dtype=np.float64)
    pixels = {n: dict(p) for n, p in labelling.pixels.items()}
    found = (
        {n: dict(f) for n, f in labelling.found.items()}
        if labelling.found
        else {n: {m: None for m in p} for n, p in pixels.items()}
    )
    for other, px in pixels[view].items():
        if other != marker_id and np.linalg.norm(px - point) <= SNAP_RADIUS_PX:
            pixels[view][other], found[view][other] = pixels[view][marker_id], found[view][marker_id]
    pixels[view][marker_id], found[view][marker_id] = point, candidate
    (n1, v1), (n2, v2) = views.items()
    world = triangulate_raw(
        v1, v2, np.array([pixels[n1][m] for m in markers.ids]), np.array([pixels[n2][m] for m in markers.ids])
    )
    _, rms = rigid_fit(markers.centres_mm, world)
    return MarkerLabelling(pixels, dict(zip(markers.ids, world)), float(rms), found)


def consistent_labellings(pairs: npt.NDArray[np.int64], distances: Array, model_distances: Array):
    """Every assignment of candidate pairs to the markers, in marker order, whose pairwise 3D
    distances match the marker file's within ``DISTANCE_GATE_MM`` (depth-first, pruned as it goes);
    no candidate of either view is used twice."""
    n = len(model_distances)

    def extend(chosen: list[int]):
        if len(chosen) == n:
            yield tuple(chosen)
            return
        k = len(chosen)
        for candidate in range(len(pairs)):
            if any(pairs[candidate, 0] == pairs[c, 0] or pairs[candidate, 1] == pairs[c, 1] for c in chosen):
                continue
            if all(
                abs(distances[candidate, c] - model_distances[k, j]) <= DISTANCE_GATE_MM for j, c in enumerate(chosen)
            ):
                yield from extend(chosen + [candidate])

    yield from extend([])


def epipolar_pairs(a: Array, b: Array, view_a: ViewCalibration, view_b: ViewCalibration) -> npt.NDArray[np.int64]:
    """Index pairs (P, 2) of candidates in a and b within ``EPIPOLAR_GATE_PX`` of each other's line."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    F = fundamental_from_projections(view_a.P, view_b.P)
    lines = epipolar_lines(F, view_a.distortion.to_corrected(a))
    b_corrected = view_b.distortion.to_corrected(b)
    distance = np.abs(np.array([point_line_distance(np.repeat(line[None], len(b), 0), b_corrected) for line in lines]))
    return np.argwhere(distance < EPIPOLAR_GATE_PX)
