"""``planner3d markers CASE CASE …``: beads over several frames of one recording, paired by rigidity.

Within one frame two beads near the same epipolar line cannot be told apart (``markers``
refuses them). Beads implanted in one bone keep their mutual distances from frame to frame;
the pairings of a wrong choice (ghost points where the rays of two different beads cross) do
not move with any bone. So, over frames 0, 1, … of one recording (same two views):

1. every pairing within the epipolar gate is triangulated in every frame (candidates; those
   within ``AMBIGUITY_FACTOR`` gates are kept as the alternatives a decision must rule out);
2. frame 0 is grouped against each other frame into rigid bodies
   (``targeting.rigid_bodies.group_rigid_bodies``: no detection used twice), found from the
   frames alone; a frame-0 pairing placed by one frame pair and contradicted by another is
   dropped; bodies sharing frame-0 beads are one bone;
3. each bead of a body is a *track* (one id over all frames);
4. every epipolar ambiguity of every frame is decided by its pairings' *rigid miss*: each
   pairing's 3D point carried by the bone's motion to the other frame, and its distance to the
   nearest pairing there (mm). The pairing a body holds is chosen only when it misses by no more
   than the rigid tolerance and every other pairing of that detection misses by
   ``DECISION_SIGMAS`` times the bone's rigid-fit RMS more; otherwise the ambiguity stays
   refused. The misses are the evidence, printed in the JSON.

A bead absent from frame 0 (hidden, off the field) is not tracked; frame 0 is the one to give
first.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.io.case import RecordedCase
from planner3d.targeting.rigid_bodies import DEFAULT_TOLERANCE_MM, RigidBody, group_rigid_bodies
from planner3d.workflow.markers import (
    AMBIGUITY_FACTOR,
    MarkerMatch,
    MarkerResult,
    candidate_pairs,
    case_views,
    find_markers,
    match_dict,
    triangulate_matches,
)

Array = npt.NDArray[np.float64]

#: A pairing is chosen when every other pairing of its detection misses by this many times the
#: bone's rigid-fit RMS more than it does (the fit RMS is the scatter of a right pairing's miss).
DECISION_SIGMAS = 2.0
#: The smallest scatter assumed, mm (two identical frames fit with RMS 0 and decide nothing).
MIN_SIGMA_MM = 0.02
#: The rigid tolerance's upper bound, mm: beads of one bone are a few mm apart.
MAX_TOLERANCE_MM = 1.0
#: The most pairings within the gate per frame the triplet search takes (it grows as the sixth power).
MAX_PAIRINGS = 40


@dataclass(frozen=True, eq=False)
class FrameCandidates:
    """One frame's markers and every pairing near the epipolar lines.

    Attributes:
        case: the frame's case.  views: its two views' calibrations.
        result: what ``find_markers`` gives for the frame alone (unambiguous matches only).
        pairs: shape (M, 2), detection indices (view 0, view 1) of each candidate pairing within
            ``AMBIGUITY_FACTOR`` gates, in front of both sources.
        matches: the M candidates triangulated.
        gated: shape (M,), the candidate lies within the gate itself (a bead may be one of these).
    """

    case: RecordedCase
    views: dict[str, ViewCalibration]
    result: MarkerResult
    pairs: npt.NDArray[np.int64]
    matches: tuple[MarkerMatch, ...]
    gated: npt.NDArray[np.bool_]

    @property
    def names(self) -> list[str]:
        return list(self.views)

    def points(self) -> Array:
        """Shape (M, 3): the candidates' world positions, mm."""
        return np.array([m.world_mm for m in self.matches]).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class Decision:
    """One epipolar ambiguity (a detection with several pairings) of one frame.

    Attributes:
        frame: the frame's index.  view: the view of the detection.  detection: its index there.
        candidates: indices into the frame's candidates: the detection's pairings.
        miss_mm: per candidate, its rigid miss (nan when no body holds any of them), mm.
        chosen: the index (into the frame's candidates) of the pairing chosen, or None (refused).
        body: the id of the bone whose motion carried them, or None.
    """

    frame: int
    view: str
    detection: int
    candidates: tuple[int, ...]
    miss_mm: tuple[float, ...]
    chosen: int | None
    body: int | None


@dataclass(frozen=True, eq=False)
class Bone:
    """One rigid body over the frames.

    Attributes:
        id: 1, 2, … (largest first).  tracks: the ids of its beads.
        pairs: per other frame k, (k, the body found between frame 0 and frame k).
    """

    id: int
    tracks: tuple[int, ...]
    pairs: tuple[tuple[int, RigidBody], ...]


@dataclass(frozen=True, eq=False)
class FrameTracking:
    """What ``planner3d markers`` prints for several frames.

    Attributes:
        frames: per frame, its candidates.
        bones: the rigid bodies.
        tracks: per frame, candidate index -> track id, for the pairings chosen (tracked beads).
        track_bone: track id -> bone id.
        decisions: every ambiguity of every frame with its evidence.
        tolerance_mm: the rigid tolerance.
    """

    frames: tuple[FrameCandidates, ...]
    bones: tuple[Bone, ...]
    tracks: tuple[dict[int, int], ...]
    track_bone: dict[int, int]
    decisions: tuple[Decision, ...]
    tolerance_mm: float

    def matched(self, frame: int) -> list[tuple[MarkerMatch, int | None, str]]:
        """(match, track id or None, "epipolar" | "rigidity") of every bead paired in one frame.

        The unambiguous matches of the frame alone ("epipolar", tracked when a body holds them),
        and the ambiguities the bodies decided ("rigidity").
        """
        f = self.frames[frame]
        unique = {pixel_key(m) for m in f.result.matched}
        refused = {k for d in self.decisions if d.frame == frame and d.chosen is None for k in d.candidates}
        chosen = {d.chosen for d in self.decisions if d.frame == frame and d.chosen is not None}
        out: list[tuple[MarkerMatch, int | None, str]] = []
        for k, m in enumerate(f.matches):
            key = pixel_key(m)
            if key in unique:
                out.append((m, self.tracks[frame].get(k), "epipolar"))
            elif k in chosen and k not in refused:
                out.append((m, self.tracks[frame][k], "rigidity"))
        return out

    def undecided(self, frame: int) -> list[Decision]:
        """The ambiguities of one frame left refused."""
        return [d for d in self.decisions if d.frame == frame and d.chosen is None]

    def to_dict(self) -> dict:
        """The markers contract per frame (``frames``), with tracks, bones and the decisions' evidence."""
        frames = []
        for k, f in enumerate(self.frames):
            names = f.names
            data = f.result.to_dict()
            matched = self.matched(k)
            epipolar = np.array([m.epipolar_px for m, _, _ in matched])
            data["matched"] = [
                {
                    **match_dict(m, names),
                    "track": track,
                    "body": self.track_bone.get(track) if track is not None else None,
                    "decided_by": how,
                }
                for m, track, how in matched
            ]
            undecided = {(d.view, d.detection) for d in self.undecided(k)}
            data["ambiguous"] = [
                a for a, (view, i, _) in zip(data["ambiguous"], f.result.ambiguous) if (view, i) in undecided
            ]
            data["epipolar_px"] = (
                {"median": float(np.median(epipolar)), "max": float(epipolar.max())} if len(epipolar) else None
            )
            data["decisions"] = [self.decision_dict(d) for d in self.decisions if d.frame == k]
            frames.append({"case": str(f.case.folder), **data})
        bones = [
            {
                "id": b.id,
                "tracks": list(b.tracks),
                "pairs": [
                    {
                        "frames": [0, k],
                        "beads": len(body.index_a),
                        "fit_rms_mm": body.fit_rms_mm,
                        "distance_rms_mm": body.distance_rms_mm,
                    }
                    for k, body in b.pairs
                ],
            }
            for b in self.bones
        ]
        return {"frames": frames, "bodies": bones, "rigid_tolerance_mm": self.tolerance_mm}

    def decision_dict(self, d: Decision) -> dict:
        """One decision as JSON: the detection, each pairing with its rigid miss, the choice."""
        f = self.frames[d.frame]
        other = f.names[1] if d.view == f.names[0] else f.names[0]
        return {
            "view": d.view,
            "px": f.result.detections[d.view].centres_px[d.detection].tolist(),
            "candidates": [
                {
                    "px": f.matches[c].px[other].tolist(),
                    "world_mm": f.matches[c].world_mm.tolist(),
                    "epipolar_px": f.matches[c].epipolar_px,
                    "rigid_miss_mm": None if np.isnan(miss) else miss,
                    "chosen": c == d.chosen,
                }
                for c, miss in zip(d.candidates, d.miss_mm)
            ],
            "decided": d.chosen is not None,
            "body": d.body,
        }


def frame_candidates(case: RecordedCase, views: dict[str, ViewCalibration] | None = None, **options) -> FrameCandidates:
    """One frame's markers (``find_markers``) and all its pairings within ``AMBIGUITY_FACTOR`` gates, triangulated."""
    views = case_views(case) if views is None else views
    result = find_markers(case, views, **options)
    names = list(views)
    a, b = (result.detections[n] for n in names)
    near = candidate_pairs(
        a.centres_px, b.centres_px, views[names[0]], views[names[1]], AMBIGUITY_FACTOR * result.epipolar_gate_px
    )
    matches = triangulate_matches(names, views, a, b, near)
    front = {pixel_key(m) for m in matches}
    keys = [pixel_key_of(names, a.centres_px[i], b.centres_px[j]) for i, j in near]
    pairs = np.array([p for p, key in zip(near, keys) if key in front], dtype=np.int64).reshape(-1, 2)
    gated = np.array([m.epipolar_px <= result.epipolar_gate_px for m in matches], dtype=bool)
    return FrameCandidates(case, views, result, pairs, matches, gated)


def track_frames(cases: list[RecordedCase], *, tolerance_mm: float = DEFAULT_TOLERANCE_MM, **options) -> FrameTracking:
    """Beads over two or more frames of one recording, every ambiguity decided by rigidity or refused.

    Args:
        cases: the frames' cases, frame 0 first (same two view names).
        tolerance_mm: the rigid tolerance (distance agreement and consensus radius), mm.
        **options: ``find_markers``'s keyword options (diameter, gate).

    Raises:
        PlannerError: fewer than two frames, frames with different views, a tolerance out of
            range, more pairings in a frame than the grouping can search.
    """
    if len(cases) < 2:
        raise PlannerError("tracking beads over frames needs at least two frames")
    check_tolerance(tolerance_mm)
    first = [v.name for v in cases[0].views]
    for case in cases[1:]:
        if [v.name for v in case.views] != first:
            raise PlannerError(
                f"{case.folder}: the frames must show the same views; its views are "
                f"{[v.name for v in case.views]}, frame 0's ({cases[0].folder}) are {first}"
            )
    return track_candidates(tuple(frame_candidates(case, **options) for case in cases), tolerance_mm)


def check_tolerance(tolerance_mm: float) -> None:
    """Raise PlannerError unless 0 < tolerance <= ``MAX_TOLERANCE_MM``."""
    if not 0 < tolerance_mm <= MAX_TOLERANCE_MM:
        raise PlannerError(
            f"the rigid tolerance must be > 0 and at most {MAX_TOLERANCE_MM} mm (beads of a bone are a few mm "
            f"apart), got {tolerance_mm}"
        )


def track_candidates(frames: tuple[FrameCandidates, ...], tolerance_mm: float = DEFAULT_TOLERANCE_MM) -> FrameTracking:
    """``track_frames`` on frames whose candidates are already found (``frame_candidates``)."""
    check_tolerance(tolerance_mm)
    for f in frames:
        if f.names != frames[0].names:
            raise PlannerError(
                f"{f.case.folder}: the frames must show the same views; its views are {f.names}, "
                f"frame 0's ({frames[0].case.folder}) are {frames[0].names}"
            )
        if int(f.gated.sum()) > MAX_PAIRINGS:
            raise PlannerError(
                f"{f.case.folder}: {int(f.gated.sum())} pairings near the epipolar lines, more than the "
                f"{MAX_PAIRINGS} the rigid grouping searches: give the marker size, or a narrower epipolar gate"
            )
    pair_bodies = [(k, bodies_between(frames[0], frames[k], tolerance_mm)) for k in range(1, len(frames))]
    placed = frame0_placements(frames[0], pair_bodies)
    bones, tracks, track_bone = name_tracks(frames, pair_bodies, placed)
    decisions = tuple(d for k in range(len(frames)) for d in decide(k, frames, bones, tracks, track_bone, tolerance_mm))
    return FrameTracking(frames, bones, tracks, track_bone, decisions, tolerance_mm)


def bodies_between(f0: FrameCandidates, fk: FrameCandidates, tolerance_mm: float) -> list[RigidBody]:
    """Rigid bodies between two frames' gated candidates; indices into each frame's candidates."""
    g0, gk = np.flatnonzero(f0.gated), np.flatnonzero(fk.gated)
    bodies = group_rigid_bodies(f0.points()[g0], fk.points()[gk], tolerance_mm, 3, f0.pairs[g0], fk.pairs[gk])
    return [RigidBody(g0[b.index_a], gk[b.index_b], b.T_b_a, b.fit_rms_mm, b.distance_rms_mm) for b in bodies]


def frame0_placements(
    f0: FrameCandidates, pair_bodies: list[tuple[int, list[RigidBody]]]
) -> dict[int, list[tuple[int, int, int]]]:
    """Frame-0 candidate -> [(frame k, body index in that pair, partner candidate in frame k)].

    A frame-0 candidate that shares a detection with another candidate placed by a different
    frame pair is contradicted: both are dropped.
    """
    placed: dict[int, list[tuple[int, int, int]]] = {}
    for k, bodies in pair_bodies:
        for b, body in enumerate(bodies):
            for i0, ik in zip(body.index_a, body.index_b):
                placed.setdefault(int(i0), []).append((k, b, int(ik)))
    owners = {c: f0.pairs[c] for c in placed}
    contradicted = {c for c in placed for d in placed if c != d and np.any(owners[c] == owners[d])}
    return {c: v for c, v in placed.items() if c not in contradicted}


def name_tracks(
    frames: tuple[FrameCandidates, ...],
    pair_bodies: list[tuple[int, list[RigidBody]]],
    placed: dict[int, list[tuple[int, int, int]]],
) -> tuple[tuple[Bone, ...], tuple[dict[int, int], ...], dict[int, int]]:
    """Bones (bodies of different frame pairs sharing frame-0 beads merged), track ids, track -> bone."""
    parent = {(k, b): (k, b) for k, bodies in pair_bodies for b in range(len(bodies))}

    def root(x: tuple[int, int]) -> tuple[int, int]:
        while parent[x] != x:
            x = parent[x]
        return x

    for places in placed.values():
        for k, b, _ in places[1:]:
            parent[root((k, b))] = root((places[0][0], places[0][1]))
    groups: dict[tuple[int, int], list[int]] = {}
    for c, places in placed.items():
        groups.setdefault(root((places[0][0], places[0][1])), []).append(c)
    ordered = sorted(groups.items(), key=lambda item: (-len(item[1]), min(item[1])))
    tracks: tuple[dict[int, int], ...] = tuple({} for _ in frames)
    track_bone: dict[int, int] = {}
    bones = []
    next_track = 1
    for bone_id, (key, members) in enumerate(ordered, 1):
        ids = []
        for c in sorted(members, key=lambda c: tuple(frames[0].matches[c].px[frames[0].names[0]])):
            tracks[0][c] = next_track
            for k, _, ik in placed[c]:
                tracks[k][ik] = next_track
            track_bone[next_track] = bone_id
            ids.append(next_track)
            next_track += 1
        pairs = tuple((k, pair_bodies[k - 1][1][b]) for (k, b) in sorted(parent) if root((k, b)) == key)
        bones.append(Bone(bone_id, tuple(ids), pairs))
    return tuple(bones), tracks, track_bone


def decide(
    frame: int,
    frames: tuple[FrameCandidates, ...],
    bones: tuple[Bone, ...],
    tracks: tuple[dict[int, int], ...],
    track_bone: dict[int, int],
    tolerance_mm: float,
) -> list[Decision]:
    """Every ambiguity of one frame, with each pairing's rigid miss, decided or refused."""
    f = frames[frame]
    names = f.names
    out = []
    for view, i, _ in f.result.ambiguous:
        side = names.index(view)
        candidates = tuple(int(c) for c in np.flatnonzero(f.pairs[:, side] == i))
        held = [c for c in candidates if c in tracks[frame]]
        if not held:
            out.append(Decision(frame, view, i, candidates, (np.nan,) * len(candidates), None, None))
            continue
        chosen = held[0]
        bone = bones[track_bone[tracks[frame][chosen]] - 1]
        k, body = holding_body(frame, chosen, bone)
        target = frames[k if frame == 0 else 0].points()
        T = body.T_b_a if frame == 0 else np.linalg.inv(body.T_b_a)
        miss = tuple(rigid_miss(f.matches[c].world_mm, T, target) for c in candidates)
        own = miss[candidates.index(chosen)]
        margin = DECISION_SIGMAS * max(body.fit_rms_mm, MIN_SIGMA_MM)
        others = [m for c, m in zip(candidates, miss) if c != chosen]
        decided = own <= tolerance_mm and all(m > own + margin for m in others)
        out.append(Decision(frame, view, i, candidates, miss, chosen if decided else None, bone.id))
    return out


def holding_body(frame: int, candidate: int, bone: Bone) -> tuple[int, RigidBody]:
    """(other frame, body) of the frame pair whose body holds ``candidate`` of ``frame``."""
    for k, body in bone.pairs:
        if (frame == 0 and candidate in body.index_a) or (frame == k and candidate in body.index_b):
            return k, body
    raise AssertionError("a tracked candidate is held by a body of its bone")


def rigid_miss(X: Array, T: Array, target: Array) -> float:
    """Distance, mm, from ``X`` (3,) carried by the motion ``T`` (4, 4) to the nearest of ``target`` (M, 3)."""
    carried = T[:3, :3] @ X + T[:3, 3]
    return float(np.min(np.linalg.norm(target - carried, axis=1))) if len(target) else float("inf")


def pixel_key(match: MarkerMatch) -> tuple[float, ...]:
    """A match's pixels in all views, as a hashable key."""
    return tuple(float(v) for n in sorted(match.px) for v in match.px[n])


def pixel_key_of(names: list[str], a_px: Array, b_px: Array) -> tuple[float, ...]:
    """``pixel_key`` of the pairing of pixel ``a_px`` of view ``names[0]`` with ``b_px`` of ``names[1]``."""
    px = {names[0]: a_px, names[1]: b_px}
    return tuple(float(v) for n in sorted(px) for v in px[n])
