"""The score of one rehearsal attempt against a case's ground truth (pure).

``RehearsalScore`` is the record. Its misses are those of the needle line the trainee's plan sets
(``workflow.score.score_selections``: the plan from the picks, the arm set to the LCD's angles on
its true base, the line's distance from the true entry and target). ``score_attempt`` is the
older, plan-free measure between triangulated points (kept for points without a plan).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from planner3d.arm.inverse_kinematics import angle_between_deg
from planner3d.errors import PlannerError
from planner3d.geometry.checks import check_points


@dataclass(frozen=True)
class RehearsalScore:
    """How close one attempt came.

    Attributes:
        target_miss_mm: distance of the true target from the trainee's needle line, mm.
        entry_miss_mm: distance of the true entry from it, mm.
        angle_error_deg: angle between the needle and the true entry -> target direction, degrees.
        time_s: time from opening the case to the plan, s.
        picks: number of picks made (every click that set or moved a point, undone ones included).
        joint_angles_deg: θ1…θ5 as set (the plan's LCD readings), degrees; empty if unknown.
        insertion_depth_mm: the plan's insertion depth, mm (NaN if unknown).
        reachable: whether the plan was reachable.
        pick_errors_px: view name -> pick name (entry, target, marker ids) -> distance of the
            pick from the true pixel, px, where the case has it.
        floor_target_miss_mm, floor_entry_miss_mm: the misses of the same plan made from the true
            pixels (what the planner itself leaves), mm; NaN without them.
        picks_target_miss_mm, picks_entry_miss_mm: the trainee's own part: how far the trainee's
            line passes from the reference line at the true target and entry, mm; NaN without it.
        reasons: why the plan is not reachable (the plan's reasons; empty when reachable).
    """

    target_miss_mm: float
    entry_miss_mm: float
    angle_error_deg: float
    time_s: float
    picks: int
    joint_angles_deg: tuple[float, ...] = ()
    insertion_depth_mm: float = float("nan")
    reachable: bool = True
    pick_errors_px: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    floor_target_miss_mm: float = float("nan")
    floor_entry_miss_mm: float = float("nan")
    picks_target_miss_mm: float = float("nan")
    picks_entry_miss_mm: float = float("nan")
    reasons: tuple[str, ...] = ()

    @property
    def has_split(self) -> bool:
        """Whether the miss is split into the trainee's own part and the system's floor."""
        known = lambda v: v == v  # NaN is unknown
        return known(self.floor_target_miss_mm) and known(self.picks_target_miss_mm)

    def to_dict(self) -> dict:
        """The JSON object of ``planner3d score --json`` (assets/spec/recorded-case.md)."""
        number = lambda v: None if v != v else v  # NaN (unknown) -> null
        return {
            "target_miss_mm": self.target_miss_mm,
            "entry_miss_mm": self.entry_miss_mm,
            "angle_error_deg": self.angle_error_deg,
            "joint_angles_deg": list(self.joint_angles_deg),
            "insertion_depth_mm": number(self.insertion_depth_mm),
            "reachable": self.reachable,
            "reasons": list(self.reasons),
            "floor_target_miss_mm": number(self.floor_target_miss_mm),
            "floor_entry_miss_mm": number(self.floor_entry_miss_mm),
            "picks_target_miss_mm": number(self.picks_target_miss_mm),
            "picks_entry_miss_mm": number(self.picks_entry_miss_mm),
            "pick_errors_px": {view: dict(errors) for view, errors in self.pick_errors_px.items()},
            "time_s": self.time_s,
            "picks": self.picks,
        }


#: Why the trainee's part and the floor need not add up to the miss (one line, shown with every split score).
WHY_NOT_ADDITIVE = (
    "The parts need not add up: the own part is measured from the needle the true pixels would set, "
    "not from the truth, and the two errors have directions: they partly add and partly cancel "
    "(the miss is at most their sum)."
)


def score_lines(score: RehearsalScore) -> list[str]:
    """The score as the trainee reads it, plain text, most telling first (``planner3d score`` and the viewer).

    The trainee's own part first, the system's floor beside it and why the two need not add up;
    for a plan the arm cannot be set to, "not settable" with the reasons instead of a miss (the
    arm would not be set to it, so its line has no miss to score).
    """
    if not score.reachable:
        why = "; ".join(score.reasons) if score.reasons else "the plan is not reachable"
        return [f"not settable: {why} (no miss is scored: the arm cannot be set to this plan)"]
    if score.has_split:
        return [
            f"your picks' own part: target {score.picks_target_miss_mm:.2f} mm,"
            f" entry {score.picks_entry_miss_mm:.2f} mm"
            f" · the system's floor (the same plan from the true pixels): target {score.floor_target_miss_mm:.2f} mm,"
            f" entry {score.floor_entry_miss_mm:.2f} mm",
            f"needle as set: target miss {score.target_miss_mm:.2f} mm, entry miss {score.entry_miss_mm:.2f} mm,"
            f" angle error {score.angle_error_deg:.2f} deg",
            WHY_NOT_ADDITIVE,
        ]
    return [
        f"needle as set: target miss {score.target_miss_mm:.2f} mm, entry miss {score.entry_miss_mm:.2f} mm,"
        f" angle error {score.angle_error_deg:.2f} deg (no split into your part and the system's floor:"
        " the case lacks the true pixels of some pick)"
    ]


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
    if np.linalg.norm(target - entry) < 1e-6:  # mm: one point up to rounding (picks are ~1 mm uncertain)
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
