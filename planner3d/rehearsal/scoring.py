"""The score of one rehearsal attempt against a case's ground truth (pure).

The trainee's entry and target are triangulated from their picks, exactly as a plan would be; the
needle then runs along entry -> target to the target. So the miss at the target is the distance
from the trainee's target to the true target, the miss at the entry the distance from the trainee's
entry to the true entry, and the angle error the angle between the two entry -> target vectors.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.inverse_kinematics import angle_between_deg
from planner3d.errors import PlannerError
from planner3d.geometry.checks import check_points


@dataclass(frozen=True)
class RehearsalScore:
    """How close one attempt came.

    Attributes:
        target_miss_mm: trainee target to true target, mm.
        entry_miss_mm: trainee entry to true entry, mm.
        angle_error_deg: angle between the trainee's and the true entry -> target vectors, degrees.
        time_s: time from opening the case to the plan, s.
        picks: number of picks made (every click that set or moved a point, undone ones included).
    """

    target_miss_mm: float
    entry_miss_mm: float
    angle_error_deg: float
    time_s: float
    picks: int


def score_attempt(
    entry_world_mm: npt.ArrayLike,
    target_world_mm: npt.ArrayLike,
    true_entry_world_mm: npt.ArrayLike,
    true_target_world_mm: npt.ArrayLike,
    time_s: float,
    picks: int,
) -> RehearsalScore:
    """Score an attempt.

    Args:
        entry_world_mm, target_world_mm: shape (3,), the trainee's triangulated points, world mm.
        true_entry_world_mm, true_target_world_mm: shape (3,), the case's ground truth, world mm.
        time_s: seconds the attempt took (>= 0).
        picks: number of picks (>= 0).

    Raises:
        PlannerError: bad shapes, non-finite values, coincident entry and target, negative time or picks.
    """
    entry, target, true_entry, true_target = (
        check_points(p, 3, name)[0]
        for p, name in (
            (entry_world_mm, "entry_world_mm"),
            (target_world_mm, "target_world_mm"),
            (true_entry_world_mm, "true_entry_world_mm"),
            (true_target_world_mm, "true_target_world_mm"),
        )
    )
    if not (np.isfinite(time_s) and time_s >= 0):
        raise PlannerError(f"time_s must be a finite number of seconds >= 0, got {time_s!r}")
    if np.linalg.norm(target - entry) == 0:
        raise PlannerError("the trainee's entry and target coincide: the needle direction is undefined")
    if picks < 0:
        raise PlannerError(f"picks must be >= 0, got {picks!r}")
    return RehearsalScore(
        target_miss_mm=float(np.linalg.norm(target - true_target)),
        entry_miss_mm=float(np.linalg.norm(entry - true_entry)),
        angle_error_deg=float(angle_between_deg(target - entry, true_target - true_entry)),
        time_s=float(time_s),
        picks=int(picks),
    )

