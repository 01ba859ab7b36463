"""The wrist's four markers in the target images (thesis Sections 5.2.2, 6.2).

The thesis found every circle in the target images and made the user click each marker; a click
within 5 px of a circle centre took that centre. Here the candidates are the sphere blobs of the
marker size (sub-pixel centres, ``spheres.detect_spheres``), a click snaps the same way, and the
four markers can be labelled without any click: candidate pairs across the two views that
satisfy the epipolar constraint are triangulated, and the four 3D points (and labels) whose
rigid fit to the marker file is best are M1-M4.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np
import numpy.typing as npt

from planner3d.detection.spheres import detect_spheres
from planner3d.detection.viewing_circle import ViewingCircle
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.epipolar import epipolar_lines, fundamental_from_projections, point_line_distance
from planner3d.geometry.stereo import triangulate_raw
from planner3d.geometry.markers import MarkerSet
from planner3d.geometry.transforms import rigid_fit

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


def marker_candidates(image: np.ndarray, circle: ViewingCircle, radius_range_px: tuple[float, float]) -> Array:
    """Sub-pixel centres (K, 2) of every blob of the wrist markers' size in a target image."""
    return detect_spheres(image, circle, radius_range_px).centres_px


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
    """

    pixels: dict[str, dict[str, Array]]
    world_mm: dict[str, Array]
    rms_mm: float


def label_wrist_markers(
    candidates: dict[str, Array], views: dict[str, ViewCalibration], markers: MarkerSet
) -> MarkerLabelling:
    """Label M1-M4 in both views from the marker file and epipolar consistency.

    Args:
        candidates: view name -> (K, 2) candidate centres, raw px (two views).
        views: view name -> calibration (same names).
        markers: the wrist-marker file (wrist frame, mm).

    Raises:
        PlannerError: no set of four candidates fits the marker file within ``ACCEPT_RMS_MM``.
    """
    (name_a, name_b) = list(views)
    a, b = candidates[name_a], candidates[name_b]
    pairs = epipolar_pairs(a, b, views[name_a], views[name_b])
    if len(pairs) < len(markers):
        raise PlannerError(f"only {len(pairs)} marker candidates agree between the two target images; {len(markers)} wrist markers are needed")
    X = triangulate_raw(views[name_a], views[name_b], a[pairs[:, 0]], b[pairs[:, 1]])
    model = markers.centres_mm
    model_distances = np.linalg.norm(model[:, None] - model[None], axis=2)
    distances = np.linalg.norm(X[:, None] - X[None], axis=2)
    best = (np.inf, None)
    for chosen in consistent_labellings(pairs, distances, model_distances):
        idx = np.array(chosen)
        _, rms = rigid_fit(model, X[idx])
        if rms < best[0]:
            best = (rms, idx)
    rms, idx = best
    if idx is None or rms > ACCEPT_RMS_MM:
        raise PlannerError(
            f"no four marker candidates fit the wrist-marker file (best RMS {rms:.2f} mm, limit {ACCEPT_RMS_MM} mm): click the markers instead"
        )
    pixels = {name_a: {}, name_b: {}}
    world = {}
    for marker_id, k in zip(markers.ids, idx):
        pixels[name_a][marker_id] = a[pairs[k, 0]]
        pixels[name_b][marker_id] = b[pairs[k, 1]]
        world[marker_id] = X[k]
    return MarkerLabelling(pixels, world, float(rms))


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
            if all(abs(distances[candidate, c] - model_distances[k, j]) <= DISTANCE_GATE_MM for j, c in enumerate(chosen)):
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
