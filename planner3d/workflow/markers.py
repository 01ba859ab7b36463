"""``planner3d markers``: find small round markers in both target images, match them, triangulate.

For each view: the markers of the expected size (``detection.beads``). Between the two views: a
marker of view A and one of view B are the same marker when each lies within the epipolar gate
of the other's epipolar line (thesis Section 3.3.2, corrected pixels) and neither has another
candidate within twice the gate: two candidates near the same line are *ambiguous* and refused
(reported, not guessed). Each match is triangulated by the optimal method
(``geometry.triangulation.triangulate_optimal``, through ``geometry.stereo.triangulate_raw``)
and carries its epipolar residual and its reprojection residual.

The expected marker size comes from the geometry: the marker's diameter in mm times the
view's magnification (focal length in px over the distance from the source to where the two
optical axes pass closest, the middle of the common field), unless given in pixels.

The pair's consistency is checked (``pair_consistency``): images or calibration files exchanged
between the views leave almost no marker a partner and are said so in ``reasons``. Several
frames of one recording settle the ambiguities by the bones' rigidity: ``workflow.marker_frames``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.detection.beads import BeadDetections, detect_beads
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import decompose_projection, to_homogeneous
from planner3d.geometry.epipolar import epipolar_lines, fundamental_from_projections, point_line_distance
from planner3d.geometry.stereo import triangulate_raw
from planner3d.geometry.triangulation import closest_point_of_rays, reprojection_errors
from planner3d.io.case import RecordedCase
from planner3d.workflow.calibrate import calibrate_case
from planner3d.workflow.precalibrated import precalibrated_views

Array = npt.NDArray[np.float64]

#: Implanted tantalum beads of radiostereometric and XROMM studies are 0.8 or 1.0 mm; 0.8 mm.
DEFAULT_DIAMETER_MM = 0.8
#: A pair of markers farther than this from each other's epipolar line is not one marker, px.
#: The real biplane data's calibration leaves matched beads up to ~1.2 px off (data README).
DEFAULT_EPIPOLAR_GATE_PX = 1.5
#: A second candidate within this many gates of the line makes a match ambiguous (refused).
AMBIGUITY_FACTOR = 2.0
#: The two views' images (or calibration files) look exchanged when, exchanged, at least this many
#: times as many markers (and ``MIN_PAIRED`` more) find a partner near their epipolar line.
SWAP_FACTOR = 2.0
#: Fewer markers than this with a partner say nothing about the pair's consistency.
MIN_PAIRED = 4


@dataclass(frozen=True, eq=False)
class MarkerMatch:
    """One marker seen in both views.

    Attributes:
        px: view name -> (2,) raw pixel of its centre.
        world_mm: shape (3,), triangulated (optimal method), world mm.
        epipolar_px: mean distance of each centre from the other's epipolar line, corrected px.
        reprojection_px: RMS over the two views of the distance between the centre and the
            projection of ``world_mm``, corrected px.
        clipped: the image is clipped around it in at least one view (``BeadDetections.clipped``).
    """

    px: dict[str, Array]
    world_mm: Array
    epipolar_px: float
    reprojection_px: float
    clipped: bool


@dataclass(frozen=True, eq=False)
class MarkerResult:
    """What ``planner3d markers`` prints.

    Attributes:
        detections: view name -> the markers found in its target image.
        diameter_px: view name -> the expected diameter the detector looked for, px.
        matched: the unambiguous matches.
        ambiguous: (view name, index in that view's detections, indices of its candidates in the
            other view) for each marker with two or more candidates near its epipolar line.
        epipolar_gate_px: the gate used.
        reasons: why the matches are not to be trusted (``pair_consistency``), empty when nothing is wrong.
    """

    detections: dict[str, BeadDetections]
    diameter_px: dict[str, float]
    matched: tuple[MarkerMatch, ...]
    ambiguous: tuple[tuple[str, int, tuple[int, ...]], ...]
    epipolar_gate_px: float
    reasons: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        """The command-line contract's JSON object (spec: ``planner3d markers``), plus details."""
        names = list(self.detections)
        epipolar = np.array([m.epipolar_px for m in self.matched])
        views = {
            n: {
                "markers_px": d.centres_px.tolist(),
                "clipped_background_px": d.centres_px[d.clipped].tolist(),
                "diameter_px": self.diameter_px[n],
            }
            for n, d in self.detections.items()
        }
        return {
            "views": views,
            "matched": [match_dict(m, names) for m in self.matched],
            "ambiguous": [
                {
                    "view": view,
                    "px": self.detections[view].centres_px[i].tolist(),
                    "candidates_px": self.detections[other(names, view)].centres_px[list(js)].tolist(),
                }
                for view, i, js in self.ambiguous
            ],
            "epipolar_gate_px": self.epipolar_gate_px,
            "epipolar_px": {"median": float(np.median(epipolar)), "max": float(epipolar.max())}
            if len(epipolar)
            else None,
            "reasons": list(self.reasons),
        }


def match_dict(match: MarkerMatch, names: list[str]) -> dict:
    """One match as the contract prints it."""
    return {
        "px": {n: match.px[n].tolist() for n in names},
        "world_mm": match.world_mm.tolist(),
        "epipolar_px": match.epipolar_px,
        "reprojection_px": match.reprojection_px,
        "clipped_background": match.clipped,
    }


def other(names: list[str], name: str) -> str:
    """The other view's name of a pair."""
    return names[1] if name == names[0] else names[0]


def expected_diameter_px(view: ViewCalibration, other_view: ViewCalibration, diameter_mm: float) -> float:
    """A marker's imaged diameter in ``view``, px, at the middle of the two views' common field.

    Magnification = focal length (px) / depth of the point where the two optical axes pass
    closest (``triangulation.closest_point_of_rays``).
    """
    K, R, C = decompose_projection(view.P)
    _, R2, C2 = decompose_projection(other_view.P)
    middle = closest_point_of_rays(C, R[2], C2, R2[2])
    depth = float(R[2] @ (middle - C))
    if depth <= 0:
        raise PlannerError("the views' optical axes meet behind a source: give the marker size in pixels")
    return diameter_mm * 0.5 * (K[0, 0] + K[1, 1]) / depth


def epipolar_distances(
    a_raw: Array, b_raw: Array, view_a: ViewCalibration, view_b: ViewCalibration
) -> tuple[Array, Array]:
    """Distances (Na, Nb), corrected px: of a_i from the epipolar line of b_j, and of b_j from that of a_i."""
    if len(a_raw) == 0 or len(b_raw) == 0:
        return np.zeros((len(a_raw), len(b_raw))), np.zeros((len(a_raw), len(b_raw)))
    F = fundamental_from_projections(view_a.P, view_b.P)
    a, b = view_a.distortion.to_corrected(a_raw), view_b.distortion.to_corrected(b_raw)
    to_b = np.abs(to_homogeneous(b) @ epipolar_lines(F, a).T).T
    to_a = np.abs(to_homogeneous(a) @ epipolar_lines(F.T, b).T)
    return to_a, to_b


def candidate_pairs(
    a_raw: Array,
    b_raw: Array,
    view_a: ViewCalibration,
    view_b: ViewCalibration,
    gate_px: float = DEFAULT_EPIPOLAR_GATE_PX,
) -> npt.NDArray[np.int64]:
    """Every index pair (M, 2) within the epipolar gate both ways, ambiguous ones included."""
    to_a, to_b = epipolar_distances(a_raw, b_raw, view_a, view_b)
    return np.argwhere((to_a <= gate_px) & (to_b <= gate_px))


def match_markers(
    a_raw: Array,
    b_raw: Array,
    view_a: ViewCalibration,
    view_b: ViewCalibration,
    gate_px: float = DEFAULT_EPIPOLAR_GATE_PX,
) -> tuple[npt.NDArray[np.int64], list[tuple[int, int, tuple[int, ...]]]]:
    """Unambiguous epipolar matches between two views' markers.

    Args:
        a_raw: shape (Na, 2), raw pixels in view A.  b_raw: shape (Nb, 2), in view B.
        view_a, view_b: the views' calibrations.
        gate_px: the largest distance from the epipolar line, corrected px (in both directions).

    Returns:
        pairs: shape (M, 2), index pairs (i in A, j in B): each the other's only candidate.
        ambiguous: (side 0 for A / 1 for B, index, candidate indices in the other view) of every
            marker with a candidate within the gate and another within ``AMBIGUITY_FACTOR`` gates.
    """
    to_a, to_b = epipolar_distances(a_raw, b_raw, view_a, view_b)
    close = (to_b <= gate_px) & (to_a <= gate_px)
    near = (to_b <= AMBIGUITY_FACTOR * gate_px) & (to_a <= AMBIGUITY_FACTOR * gate_px)
    ambiguous = [(0, i, tuple(np.flatnonzero(row))) for i, row in enumerate(near) if row.sum() > 1 and close[i].any()]
    ambiguous += [
        (1, j, tuple(np.flatnonzero(col))) for j, col in enumerate(near.T) if col.sum() > 1 and close[:, j].any()
    ]
    unique = close & (near.sum(axis=1, keepdims=True) == 1) & (near.sum(axis=0, keepdims=True) == 1)
    return np.argwhere(unique), ambiguous


def find_markers(
    case: RecordedCase,
    views: dict[str, ViewCalibration] | None = None,
    *,
    diameter_mm: float = DEFAULT_DIAMETER_MM,
    diameter_px: float | None = None,
    gate_px: float = DEFAULT_EPIPOLAR_GATE_PX,
) -> MarkerResult:
    """Markers of both target images, matched and triangulated (what ``planner3d markers`` prints).

    Args:
        case: a loaded case with two target images.
        views: the two views' calibrations (default: the case's pre-calibrated views, or its
            calibration images calibrated by ``calibrate_case``).
        diameter_mm: the markers' diameter, mm (sets the expected size through the magnification).
        diameter_px: the expected imaged diameter, px (overrides ``diameter_mm``).
        gate_px: the epipolar gate, corrected px.

    Raises:
        PlannerError: not two views, a view without a target image, a size that is not > 0.
    """
    views = case_views(case) if views is None else views
    if len(views) != 2:
        raise PlannerError(f"{case.folder}: markers are matched between exactly two views, the case has {len(views)}")
    names = list(views)
    if diameter_px is not None and not diameter_px > 0 or not diameter_mm > 0 or not gate_px > 0:
        raise PlannerError("the marker diameter and the epipolar gate must be > 0")
    sizes = {
        n: diameter_px
        if diameter_px is not None
        else expected_diameter_px(views[n], views[other(names, n)], diameter_mm)
        for n in names
    }
    detections = {n: detect_beads(case.load_image(n, "target"), sizes[n]) for n in names}
    a, b = (detections[n] for n in names)
    pairs, ambiguous = match_markers(a.centres_px, b.centres_px, views[names[0]], views[names[1]], gate_px)
    matched = triangulate_matches(names, views, a, b, pairs)
    reasons = pair_consistency(names, views, a.centres_px, b.centres_px, gate_px)
    return MarkerResult(
        detections, sizes, matched, tuple((names[side], i, js) for side, i, js in ambiguous), gate_px, reasons
    )


def case_views(case: RecordedCase) -> dict[str, ViewCalibration]:
    """A case's two views: its pre-calibrated ones, or its calibration images calibrated (``calibrate_case``)."""
    return precalibrated_views(case) if case.precalibrated else calibrate_case(case).views


def paired_count(a_raw: Array, b_raw: Array, view_a: ViewCalibration, view_b: ViewCalibration, gate_px: float) -> int:
    """How many markers of either view (Na + Nb at most) have a partner within the epipolar gate."""
    to_a, to_b = epipolar_distances(a_raw, b_raw, view_a, view_b)
    close = (to_a <= gate_px) & (to_b <= gate_px)
    return int(close.any(axis=1).sum() + close.any(axis=0).sum())


def pair_consistency(
    names: list[str], views: dict[str, ViewCalibration], a_raw: Array, b_raw: Array, gate_px: float
) -> tuple[str, ...]:
    """Do the two images belong to the two calibrations as given? Reasons when they look exchanged.

    The markers of two images of one scene mostly find a partner near their epipolar lines.
    Image A's markers read as view B's pixels (and B's as A's) answer the question "were the
    images, or the calibration files, exchanged?": a swapped pair finds far more partners
    exchanged than as given.

    Args:
        names: the two view names.  views: their calibrations.
        a_raw: shape (Na, 2), raw pixels of view ``names[0]``'s markers.  b_raw: (Nb, 2), of ``names[1]``'s.
        gate_px: the epipolar gate, corrected px.
    """
    va, vb = views[names[0]], views[names[1]]
    given = paired_count(a_raw, b_raw, va, vb, gate_px)
    exchanged = paired_count(b_raw, a_raw, va, vb, gate_px)
    if exchanged >= MIN_PAIRED and exchanged >= SWAP_FACTOR * given + MIN_PAIRED:
        return (
            f"the target images (or the calibration files) of views {names[0]!r} and {names[1]!r} look exchanged: "
            f"{given} of {len(a_raw) + len(b_raw)} markers have a partner near their epipolar line as given, "
            f"{exchanged} with the two images exchanged; the matches printed are not to be trusted",
        )
    return ()


def triangulate_matches(
    names: list[str],
    views: dict[str, ViewCalibration],
    a: BeadDetections,
    b: BeadDetections,
    pairs: npt.NDArray[np.int64],
) -> tuple[MarkerMatch, ...]:
    """Each index pair triangulated (optimal method) with its residuals; matches behind a source are dropped."""
    if len(pairs) == 0:
        return ()
    xa, xb = a.centres_px[pairs[:, 0]], b.centres_px[pairs[:, 1]]
    X, epipolar, reprojection, in_front = triangulate_pairs(views[names[0]], views[names[1]], xa, xb)
    return tuple(
        MarkerMatch(
            {names[0]: xa[k], names[1]: xb[k]},
            X[k],
            float(epipolar[k]),
            float(reprojection[k]),
            bool(a.clipped[i] or b.clipped[j]),
        )
        for k, (i, j) in enumerate(pairs)
        if in_front[k]
    )


def triangulate_pairs(
    va: ViewCalibration, vb: ViewCalibration, xa: Array, xb: Array
) -> tuple[Array, Array, Array, npt.NDArray[np.bool_]]:
    """Pixel pairs triangulated (optimal method) with their residuals (also the viewer's named points).

    Args:
        va, vb: the two views.  xa, xb: shape (N, 2), raw pixels of the same points in each.

    Returns:
        world_mm (N, 3); epipolar_px (N,): mean distance of each point from the other's epipolar
        line, corrected px; reprojection_px (N,): RMS over the two views of the reprojection
        error, corrected px; in_front (N,): the point lies in front of both sources.
    """
    X = triangulate_raw(va, vb, xa, xb)
    ca, cb = va.distortion.to_corrected(xa), vb.distortion.to_corrected(xb)
    F = fundamental_from_projections(va.P, vb.P)
    epipolar = 0.5 * (
        np.abs(point_line_distance(epipolar_lines(F, ca), cb))
        + np.abs(point_line_distance(epipolar_lines(F.T, cb), ca))
    )
    ea, eb = reprojection_errors(va.P, vb.P, ca, cb, X)
    depth_a, depth_b = (to_homogeneous(X) @ v.P[2] for v in (va, vb))
    return X, epipolar, np.sqrt(0.5 * (ea**2 + eb**2)), (depth_a > 0) & (depth_b > 0)
