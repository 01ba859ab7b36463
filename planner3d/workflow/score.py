"""Score a rehearsal attempt as the needle would go (issue 13.6).

A trainee's picks are planned exactly as a surgeon's would be (``workflow.case_plan.plan_case``: the
same snaps, the same registration, the angles shown on the LCD's grid). The arm is then set, as
the surgeon would set it, to those displayed angles; its needle line (forward kinematics from the
arm's true base, ``ground_truth.T_world_base``) is compared with the true entry and target: the
miss at each is the line's perpendicular distance from the true point, and the angle error the
angle between the needle and the true entry -> target direction (thesis 7.2's measure of a
targeting). So a trainee who clicks the true pixels scores what the planner itself achieves
(calibration, re-positioning and read-out errors), not a triangulation floor.

That floor is not the trainee's doing, and on the bundled 10-bit cases it is of the order of a
millimetre at the target (the imaging angles are read to one LCD count, 0.26 deg, through a ~400 mm
arm). Where the
case has the true pixels of every pick, the same plan is made from them (the reference plan):
its miss is the floor (``floor_*``), and the trainee's own part (``picks_*``) is the distance, at
the true target and entry, between the trainee's set needle line and the reference's. A trainee
who clicks the true pixels has no part of their own.

Each pick's pixel distance from the truth is reported too (entry, target, and the markers in
marker-file order), where the case has it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from planner3d.arm.description import load_arm
from planner3d.arm.inverse_kinematics import angle_between_deg
from planner3d.errors import PlannerError
from planner3d.io.case import RecordedCase, ViewSelection
from planner3d.rehearsal.scoring import RehearsalScore
from planner3d.targeting.miss import NeedleLine, miss_distance, set_needle_line
from planner3d.workflow.calibrate import CaseCalibration, calibrate_case
from planner3d.workflow.case_plan import plan_case
from planner3d.workflow.plan import Plan


def score_selections(
    case: RecordedCase,
    selections: Mapping[str, ViewSelection],
    calibration: CaseCalibration | None = None,
    *,
    time_s: float = 0.0,
    picks: int = 0,
    plan: Plan | None = None,
) -> RehearsalScore:
    """The score of a trainee's picks on a case with ground truth (module docstring).

    Args:
        case: the case (a trainee's copy or the expert's), with ``ground_truth`` including
            ``T_world_base``.
        selections: view name -> the trainee's picks (markers, entry, target), raw px.
        calibration: the case's calibration (None: calibrated here).
        time_s: seconds the attempt took.  picks: how many picks were made.
        plan: the plan already made from these picks by the targeting pipeline (the viewer's);
            None: planned here (``plan_case``).

    Raises:
        PlannerError: no ground truth (or no arm base in it), missing picks, a plan that cannot be made.
    """
    truth = case.ground_truth
    where = case.name or case.title
    if truth is None or truth.entry_world_mm is None or truth.target_world_mm is None:
        raise PlannerError(f"{where}: the case has no ground truth (entry_world_mm, target_world_mm) to score against")
    if truth.T_world_base is None:
        raise PlannerError(f"{where}: ground_truth.T_world_base is needed to set the arm where it really stood")
    if not (np.isfinite(time_s) and time_s >= 0):
        raise PlannerError(f"time_s must be a finite number of seconds >= 0, got {time_s!r}")
    if picks < 0:
        raise PlannerError(f"picks must be >= 0, got {picks!r}")
    calibration = calibration if calibration is not None else calibrate_case(case)
    arm = load_arm(case.arm_path())
    plan = plan if plan is not None else plan_case(case, calibration, selections=dict(selections))
    line = set_needle_line(arm, truth.T_world_base, plan.joint_angles_display)
    entry, target = truth.entry_world_mm, truth.target_world_mm
    floor = picks_part = (float("nan"), float("nan"))
    reference = true_selections(case)
    if reference is not None:
        reference_line = set_needle_line(
            arm, truth.T_world_base, plan_case(case, calibration, selections=reference).joint_angles_display
        )
        floor = tuple(float(miss_distance(reference_line, p)) for p in (target, entry))
        picks_part = tuple(float(line_separation_at(line, reference_line, p)) for p in (target, entry))
    return RehearsalScore(
        target_miss_mm=float(miss_distance(line, target)),
        entry_miss_mm=float(miss_distance(line, entry)),
        angle_error_deg=float(angle_between_deg(line.direction, target - entry)),
        time_s=float(time_s),
        picks=int(picks),
        joint_angles_deg=tuple(float(v) for v in plan.joint_angles_display),
        insertion_depth_mm=float(plan.insertion_depth_mm),
        reachable=bool(plan.reachable),
        reasons=tuple(plan.reasons) if not plan.reachable else (),
        pick_errors_px=pick_errors_px(case, selections),
        floor_target_miss_mm=floor[0],
        floor_entry_miss_mm=floor[1],
        picks_target_miss_mm=picks_part[0],
        picks_entry_miss_mm=picks_part[1],
    )


def true_selections(case: RecordedCase) -> dict[str, ViewSelection] | None:
    """The picks a perfect trainee would make: every view's true marker, entry and target pixels
    (``ground_truth.views``), or None where the case lacks any of them."""
    truth = case.ground_truth
    ids = case.load_wrist_markers().ids
    out = {}
    for view in case.views:
        vt = truth.views.get(view.name) if truth is not None else None
        if (
            vt is None
            or vt.entry_px is None
            or vt.target_px is None
            or vt.marker_centres_px is None
            or len(vt.marker_centres_px) != len(ids)
        ):
            return None
        markers = {m: (float(x), float(y)) for m, (x, y) in zip(ids, vt.marker_centres_px)}
        out[view.name] = ViewSelection(markers, tuple(map(float, vt.entry_px)), tuple(map(float, vt.target_px)))
    return out


def line_separation_at(line: NeedleLine, reference: NeedleLine, point_mm: np.ndarray) -> float:
    """How far ``line`` passes from where ``reference`` passes, at the foot of ``point_mm`` (3,) on
    the reference: the distance from that foot to ``line``, mm."""
    foot = reference.origin_mm + ((point_mm - reference.origin_mm) @ reference.direction) * reference.direction
    return float(miss_distance(line, foot))


def pick_errors_px(case: RecordedCase, selections: Mapping[str, ViewSelection]) -> dict[str, dict[str, float]]:
    """View name -> pick name (``entry``, ``target``, marker ids) -> distance of the pick from the
    true pixel, px, for every pick whose truth the case has (``ground_truth.views``)."""
    truth = case.ground_truth
    if truth is None:
        return {}
    markers = case.load_wrist_markers()
    out: dict[str, dict[str, float]] = {}
    for view, selection in selections.items():
        vt = truth.views.get(view)
        if vt is None:
            continue
        pairs = [(name, getattr(selection, name), getattr(vt, f"{name}_px")) for name in ("entry", "target")]
        if vt.marker_centres_px is not None:
            pairs += [
                (m, selection.wrist_markers.get(m), vt.marker_centres_px[i])
                for i, m in enumerate(markers.ids)
                if i < len(vt.marker_centres_px)
            ]
        errors = {
            name: float(np.linalg.norm(np.asarray(pick, dtype=np.float64) - true))
            for name, pick, true in pairs
            if pick is not None and true is not None
        }
        if errors:
            out[view] = errors
    return out
