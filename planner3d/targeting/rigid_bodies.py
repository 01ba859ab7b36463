"""Group markers of two frames into rigid bodies (bones) when the correspondence is unknown.

Markers implanted in one bone keep their mutual distances from frame to frame; markers of
different bones do not. Given the triangulated markers of two frames (no correspondence), RANSAC
over triplets finds the rigid motion that carries the most markers of frame A onto markers of
frame B: every triplet of A is paired with every triplet of B whose three distances agree within
the tolerance (in each of the orders that fit), the motion is fitted (``registration.rigid_fit``),
and the markers it carries within the tolerance of a marker of B are its consensus. The best
consensus is one body; its markers are removed and the search repeats.

The figure of merit is physical: within a body, how much the inter-marker distances change
between the frames (RMS, mm): calibration and detection error together, no simulator involved.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.errors import DegenerateConfigurationError
from planner3d.geometry.checks import check_points
from planner3d.geometry.transforms import rigid_fit

Array = npt.NDArray[np.float64]

#: Distances (and carried positions) agree within this, mm: several times the triangulation error of
#: beads a few pixels across (~0.05 mm on the real biplane data), well below the relative motion of
#: neighbouring bones (forearm bones moving nearly together merge at 1 mm).
DEFAULT_TOLERANCE_MM = 0.3
#: A triplet spanning less than this (its shortest side) does not fix a rotation well, mm.
MIN_TRIPLET_SIDE_MM = 2.0
#: The most motions the search for all bodies tries before it refuses (too many coincident
#: distances): a bound on the time of any input, far above what beads of real bones need.
MAX_MOTIONS = 20_000


@dataclass(frozen=True, eq=False)
class RigidBody:
    """Markers of one body in both frames.

    Attributes:
        index_a: shape (K,), indices into frame A's markers.  index_b: shape (K,), their partners in B.
        T_b_a: shape (4, 4), the motion carrying A's markers onto B's, mm.
        fit_rms_mm: RMS residual of that rigid fit, mm.
        distance_rms_mm: RMS change of the K (K - 1) / 2 inter-marker distances between the frames, mm.
    """

    index_a: npt.NDArray[np.int64]
    index_b: npt.NDArray[np.int64]
    T_b_a: Array
    fit_rms_mm: float
    distance_rms_mm: float


def distance_changes(X_a: Array, X_b: Array) -> Array:
    """Change of every inter-point distance between two frames of the same K points, shape (K (K-1)/2,), mm."""
    i, j = np.triu_indices(len(X_a), 1)
    return np.linalg.norm(X_b[i] - X_b[j], axis=1) - np.linalg.norm(X_a[i] - X_a[j], axis=1)


def group_rigid_bodies(
    X_a: npt.ArrayLike,
    X_b: npt.ArrayLike,
    tolerance_mm: float = DEFAULT_TOLERANCE_MM,
    min_size: int = 3,
    owners_a: npt.ArrayLike | None = None,
    owners_b: npt.ArrayLike | None = None,
) -> list[RigidBody]:
    """Rigid bodies of at least ``min_size`` markers shared by two frames, largest first.

    Args:
        X_a: shape (Na, 3), markers of frame A, mm.  X_b: shape (Nb, 3), markers of frame B, mm.
        tolerance_mm: distance agreement and consensus radius.
        min_size: the smallest body reported (3: a triplet fixes a motion).
        owners_a: shape (Na, k), optional: the detections each point of A was made from (e.g. its
            pixel's index in each view, when A holds every candidate pairing of an ambiguous
            match); no two points of one body, nor of two bodies, share an owner in a column.
        owners_b: the same for B.

    Raises:
        DegenerateConfigurationError: more than ``MAX_MOTIONS`` motions tried in all (too many
            distances agree within the tolerance to search them).
    """
    X_a = check_points(X_a, 3, "X_a")
    X_b = check_points(X_b, 3, "X_b")
    own_a = np.arange(len(X_a))[:, None] if owners_a is None else np.asarray(owners_a).reshape(len(X_a), -1)
    own_b = np.arange(len(X_b))[:, None] if owners_b is None else np.asarray(owners_b).reshape(len(X_b), -1)
    free_a, free_b = np.arange(len(X_a)), np.arange(len(X_b))
    bodies = []
    motions = 0
    while len(free_a) >= min_size and len(free_b) >= min_size:
        best, tried = best_motion(
            X_a[free_a], X_b[free_b], tolerance_mm, own_a[free_a], own_b[free_b], MAX_MOTIONS - motions
        )
        motions += tried
        if best is None or len(best[0]) < min_size:
            break
        ia, ib = free_a[best[0]], free_b[best[1]]
        T, rms = rigid_fit(X_a[ia], X_b[ib])
        changes = distance_changes(X_a[ia], X_b[ib])
        bodies.append(RigidBody(ia, ib, T, rms, float(np.sqrt(np.mean(changes**2)))))
        free_a = np.array([k for k in free_a if not shares_owner(own_a[k], own_a[ia])], dtype=np.int64)
        free_b = np.array([k for k in free_b if not shares_owner(own_b[k], own_b[ib])], dtype=np.int64)
    return bodies


def shares_owner(owner: npt.NDArray, owners: npt.NDArray) -> bool:
    """True when ``owner`` (k,) has an entry equal to the same column of any row of ``owners`` (M, k)."""
    return bool(np.any(owners == owner[None]))


def best_motion(
    A: Array, B: Array, tolerance_mm: float, own_a: npt.NDArray, own_b: npt.NDArray, budget: int = MAX_MOTIONS
) -> tuple[tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]] | None, int]:
    """The consensus (indices into A, into B) of the rigid motion that carries the most of A onto B,
    or None; and how many motions were tried.

    The consensus of one motion is built greedily, closest pairs first, with no owner used twice.
    The search stops once a consensus holds as many points as the owners allow (two identical
    frames: the first triplet).
    """
    DA = np.linalg.norm(A[:, None] - A[None], axis=2)
    DB = np.linalg.norm(B[:, None] - B[None], axis=2)
    largest = min(len(np.unique(column)) for column in (*own_a.T, *own_b.T))
    best: tuple[tuple[int, float], npt.NDArray[np.int64], npt.NDArray[np.int64]] | None = None
    tried = 0
    for ta in itertools.combinations(range(len(A)), 3):
        if best is not None and len(best[1]) >= largest:
            break
        sides = [DA[ta[0], ta[1]], DA[ta[1], ta[2]], DA[ta[0], ta[2]]]
        if min(sides) < MIN_TRIPLET_SIDE_MM:
            continue
        m01, m12, m02 = (np.abs(DB - DA[ta[p], ta[q]]) <= tolerance_mm for p, q in ((0, 1), (1, 2), (0, 2)))
        for tb in np.argwhere(m01[:, :, None] & m12[None, :, :] & m02[:, None, :]):
            if len(set(tb.tolist())) < 3:
                continue
            tried += 1
            if tried > budget:
                raise DegenerateConfigurationError(
                    f"rigid bodies: more than {MAX_MOTIONS} candidate motions among {len(A)} and {len(B)} points "
                    f"(too many distances agree within {tolerance_mm} mm): a narrower tolerance, or fewer points"
                )
            try:
                T, _ = rigid_fit(A[list(ta)], B[list(tb)])
            except DegenerateConfigurationError:
                continue
            carried = A @ T[:3, :3].T + T[:3, 3]
            d = np.linalg.norm(carried[:, None] - B[None], axis=2)
            ia, ib = consensus(d, tolerance_mm, own_a, own_b)
            score = (len(ia), -float(np.sum(d[ia, ib] ** 2)))
            if best is None or score > best[0]:
                best = (score, ia, ib)
    return (None if best is None else (best[1], best[2])), tried


def consensus(
    d: Array, tolerance_mm: float, own_a: npt.NDArray, own_b: npt.NDArray
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Pairs (i, j) with d[i, j] within the tolerance, closest first, no owner of A or of B used twice."""
    ia, ib = np.nonzero(d <= tolerance_mm)
    order = np.argsort(d[ia, ib])
    chosen_a: list[int] = []
    chosen_b: list[int] = []
    for i, j in zip(ia[order], ib[order]):
        if chosen_a and (shares_owner(own_a[i], own_a[chosen_a]) or shares_owner(own_b[j], own_b[chosen_b])):
            continue
        chosen_a.append(int(i))
        chosen_b.append(int(j))
    return np.array(chosen_a, dtype=np.int64), np.array(chosen_b, dtype=np.int64)
