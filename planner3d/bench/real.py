"""``planner3d bench real``: bead detection, matching and triangulation on real biplane X-rays.

The two bundled real frames (``assets/cases/real-wrist-0002`` and ``-0099``: a wrist with
implanted tantalum beads, XMALab's calibration) hold no known 3D position, but physics gives
checks that no simulator is involved in:

- a matched bead pair lies on each other's epipolar lines: the epipolar residual (median and
  max, px) measures calibration plus detection;
- beads of one bone move rigidly between the frames: tracked over the frames and grouped into
  bones (``workflow.marker_frames.track_frames``), the change of every inter-bead distance
  within a bone (RMS, mm) measures calibration plus detection plus triangulation in 3D;
- the pairings are compared with a reference that uses neither rigidity nor a second frame
  (``differential_epipolar_pairing``): beads matched, agreeing, swapped.

Printed next to the thesis's own figure for its sphere detector (Section 6.1.1: "errors of up to
2 pixels were observed").
"""

from __future__ import annotations

import itertools
import os
import time

import numpy as np
import numpy.typing as npt
from scipy.sparse.csgraph import connected_components

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import to_homogeneous
from planner3d.geometry.epipolar import epipolar_lines, fundamental_from_projections
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.workflow.marker_frames import FrameTracking, track_frames
from planner3d.workflow.markers import AMBIGUITY_FACTOR, DEFAULT_EPIPOLAR_GATE_PX

Array = npt.NDArray[np.float64]

FRAMES = ("real-wrist-0002", "real-wrist-0099")
#: The thesis's sphere-centre error of its Canny + minEnclosingCircle detector (Section 6.1.1), px.
THESIS_DETECTION_PX = 2.0


def signed_epipolar_px(a_raw: Array, b_raw: Array, view_a: ViewCalibration, view_b: ViewCalibration) -> Array:
    """Signed distance (Na, Nb), corrected px, of b_j from the epipolar line of a_i (unit-normal lines)."""
    F = fundamental_from_projections(view_a.P, view_b.P)
    lines = epipolar_lines(F, view_a.distortion.to_corrected(a_raw))
    lines = lines / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)
    return lines @ to_homogeneous(view_b.distortion.to_corrected(b_raw)).T


def differential_epipolar_pairing(
    a_raw: Array,
    b_raw: Array,
    view_a: ViewCalibration,
    view_b: ViewCalibration,
    gate_px: float = DEFAULT_EPIPOLAR_GATE_PX,
) -> tuple[dict[int, int], dict[int, float]]:
    """A reference pairing of one frame from that frame alone: no rigidity, no second frame.

    Two beads a few mm apart share the calibration's systematic epipolar residual (the data's
    README: a few tenths of a px, one sign, smooth over the image). In a cluster of beads near
    one epipolar line the right pairing leaves every pair the *same* signed residual; a swap
    moves it by the beads' separation across the line, in opposite directions. So within each
    cluster (connected pairings within ``AMBIGUITY_FACTOR`` gates) every largest one-to-one
    pairing within the gate is scored by the spread of its signed residuals about their mean
    (a lone pairing: about the frame's median residual of its single-candidate pairs), and the
    least spread wins.

    Returns:
        pairing: index in A -> index in B, every detection the reference pairs.
        margin: index in A -> the cluster's score gap between the best and the second-best
            pairing, px² (inf when the cluster has one pairing only).
    """
    S = signed_epipolar_px(a_raw, b_raw, view_a, view_b)
    S_back = signed_epipolar_px(b_raw, a_raw, view_b, view_a).T
    near = (np.abs(S) <= AMBIGUITY_FACTOR * gate_px) & (np.abs(S_back) <= AMBIGUITY_FACTOR * gate_px)
    gated = (np.abs(S) <= gate_px) & (np.abs(S_back) <= gate_px)
    single = gated & (near.sum(axis=1, keepdims=True) == 1) & (near.sum(axis=0, keepdims=True) == 1)
    bias = float(np.median(S[single])) if single.any() else 0.0
    na = len(a_raw)
    graph = np.block([[np.zeros((na, na)), near], [near.T, np.zeros((len(b_raw), len(b_raw)))]])
    _, label = connected_components(graph, directed=False)
    pairing: dict[int, int] = {}
    margin: dict[int, float] = {}
    for c in np.unique(label):
        rows = [i for i in range(na) if label[i] == c]
        cols = [j for j in range(len(b_raw)) if label[na + j] == c]
        scored = sorted((score(S, m, bias), m) for m in largest_pairings(rows, cols, gated) if len(m))
        if not scored:
            continue
        best = scored[0][1]
        gap = scored[1][0] - scored[0][0] if len(scored) > 1 else float("inf")
        for i, j in best:
            pairing[i], margin[i] = j, gap
    return pairing, margin


def largest_pairings(
    rows: list[int], cols: list[int], gated: npt.NDArray[np.bool_]
) -> list[tuple[tuple[int, int], ...]]:
    """Every one-to-one pairing of ``rows`` with ``cols`` through gated pairs, of the largest size found."""
    found: list[tuple[tuple[int, int], ...]] = []
    for size in range(min(len(rows), len(cols)), 0, -1):
        for chosen in itertools.combinations(rows, size):
            for partners in itertools.permutations(cols, size):
                if all(gated[i, j] for i, j in zip(chosen, partners)):
                    found.append(tuple(zip(chosen, partners)))
        if found:
            return found
    return found


def score(S: Array, pairing: tuple[tuple[int, int], ...], bias: float) -> float:
    """Sum of squared signed residuals about their mean (one pair: about ``bias``), px²."""
    s = np.array([S[i, j] for i, j in pairing])
    centre = s.mean() if len(s) > 1 else bias
    return float(np.sum((s - centre) ** 2))


def compare_with_reference(tracking: FrameTracking, frame: int) -> dict[str, int]:
    """Our pairings of one frame against ``differential_epipolar_pairing``: counts of agreement."""
    f = tracking.frames[frame]
    names = f.names
    a, b = (f.result.detections[n].centres_px for n in names)
    reference, margin = differential_epipolar_pairing(
        a, b, f.views[names[0]], f.views[names[1]], f.result.epipolar_gate_px
    )
    index_a = {tuple(p): i for i, p in enumerate(a)}
    index_b = {tuple(p): j for j, p in enumerate(b)}
    ours = {index_a[tuple(m.px[names[0]])]: index_b[tuple(m.px[names[1]])] for m, _, _ in tracking.matched(frame)}
    return {
        "reference": len(reference),
        "ours": len(ours),
        "agree": sum(reference.get(i) == j for i, j in ours.items()),
        "swapped": sum(i in reference and reference[i] != j for i, j in ours.items()),
        "reference_only": sum(i not in ours for i in reference),
        "smallest_margin_px2": min((m for m in margin.values() if np.isfinite(m)), default=float("inf")),
    }


def run(quick: bool = False, case_path: str | None = None) -> int:
    if case_path:
        print("bench real runs on the two bundled real frames; --case is ignored")
    cases = [load_case(assets_dir() / "cases" / name) for name in FRAMES]
    start = time.perf_counter()
    tracking = track_frames(cases)
    seconds = time.perf_counter() - start
    print(
        f"Real biplane X-rays ({' and '.join(FRAMES)}), {seconds:.1f} s for both frames "
        f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)"
    )
    for k, (name, f) in enumerate(zip(FRAMES, tracking.frames)):
        result = f.result
        found = ", ".join(f"{n} {len(d)} ({int(d.clipped.sum())} clipped bg)" for n, d in result.detections.items())
        matched = tracking.matched(k)
        by_rigidity = sum(how == "rigidity" for _, _, how in matched)
        refused = len({(d.view, d.detection) for d in tracking.undecided(k)})
        print(
            f"  {name}: beads found {found}; this frame alone: {len(result.matched)} matched, "
            f"{len({(v, i) for v, i, _ in result.ambiguous})} ambiguous refused; with the other frame: "
            f"{len(matched)} matched ({by_rigidity} decided by rigidity), {refused} refused"
        )
        c = compare_with_reference(tracking, k)
        print(
            f"    reference (differential epipolar, this frame alone): {c['reference']} pairs; ours agree on "
            f"{c['agree']}, swapped {c['swapped']}, reference-only {c['reference_only']} "
            f"(the reference's narrowest decision: {c['smallest_margin_px2']:.2f} px² between its best two pairings)"
        )
        epipolar = np.array([m.epipolar_px for m, _, _ in matched])
        if len(epipolar):
            print(
                f"    epipolar residual of the matches: median {np.median(epipolar):.2f} px, "
                f"max {epipolar.max():.2f} px   (thesis detector: up to {THESIS_DETECTION_PX:.0f} px)"
            )
    decided = [d for d in tracking.decisions if d.chosen is not None]
    if decided:
        own = [d.miss_mm[d.candidates.index(d.chosen)] for d in decided]
        rejected = [m for d in decided for c, m in zip(d.candidates, d.miss_mm) if c != d.chosen]
        print(
            f"  rigid miss of the {len(decided)} decided ambiguities: chosen pairing max {max(own):.3f} mm, "
            f"rejected pairings min {min(rejected):.3f} mm"
        )
    print(f"  bones across the frames: {len(tracking.bones)}")
    changes, count = 0.0, 0
    for bone in tracking.bones:
        for _, body in bone.pairs:
            n = len(body.index_a) * (len(body.index_a) - 1) / 2
            print(
                f"    bone {bone.id}: {len(body.index_a)} beads, rigid-fit RMS {body.fit_rms_mm:.3f} mm, "
                f"inter-bead distance change RMS {body.distance_rms_mm:.3f} mm"
            )
            changes += body.distance_rms_mm**2 * n
            count += n
    if count:
        print(f"  inter-bead distance change within bones, all pairs: RMS {np.sqrt(changes / count):.3f} mm")
    return 0
