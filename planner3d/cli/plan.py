"""``planner3d plan CASE [--json]``: the five joint angles from the case's recorded picks (thesis 6.2).

A case with a ``verify`` block (``workflow.verify``) also gets the predicted miss of the arm as set
and the second round (JSON key ``"verify"``).
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from planner3d.cli.output import progress_on_stderr
from planner3d.errors import PlannerError
from planner3d.paths import resolve_case

if TYPE_CHECKING:
    from planner3d.workflow.plan import Plan

HELP = "plan the needle from a recorded case's picks"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from planner3d.workflow.plan import DEFAULT_REGISTRATION, REGISTRATIONS

    parser = subparsers.add_parser("plan", help=HELP)
    parser.add_argument(
        "case", help="the recorded-case folder (with selections), or a bundled case's name (`planner3d cases`)"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout (the command-line contract)"
    )
    parser.add_argument(
        "--no-snap", action="store_true", help="use the entry and target clicks as recorded (no feature snap)"
    )
    parser.add_argument(
        "--no-cache",
        action="store_true",
        help="calibrate and detect afresh: neither read nor store the cached calibration, marker candidates and snaps",
    )
    parser.add_argument(
        "--registration",
        choices=REGISTRATIONS,
        default=DEFAULT_REGISTRATION,
        help=f"wrist registration (default {DEFAULT_REGISTRATION}; refined-*: the marker fit with the target views' "
        "re-positioning estimated, refined-fixed weighting the picks by their own noise with a loose re-positioning "
        "prior, refined-tight adding the calibration's predicted error with a tight prior, refined a robust loss on "
        "that, refined-robust-loose a robust loss with the loose prior; rigid: the plain fit; thesis: 5.2.2)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from planner3d.io.case import load_case
    from planner3d.io.json_output import dumps_strict
    from planner3d.workflow.calibration_cache import cached_calibrate_case
    from planner3d.workflow.case_plan import plan_case
    from planner3d.workflow.verify import parse_verify, verification_table, verify_case

    case = load_case(resolve_case(args.case))
    if not case.has_arm:
        raise PlannerError(
            f"{case.folder}: a picking-and-triangulation case (no arm: no joint_angles_deg and wrist_markers): "
            "nothing to plan; use `planner3d markers` or `planner3d view`"
        )
    if not case.selections:
        raise PlannerError(
            f"{case.folder / 'case.json'}: field 'selections': the case has no recorded selections (a trainee's "
            "copy?): pick them in `planner3d view`"
        )
    calibration = cached_calibrate_case(case, progress=progress_on_stderr, use_cache=not args.no_cache)
    if not calibration.accepted:
        print("warning: the calibration was rejected: " + "; ".join(calibration.report.reasons), file=sys.stderr)
    progress_on_stderr(
        "planning: wrist markers, "
        + ("" if args.no_snap else "entry and target snaps, ")
        + "registration, joint angles"
    )
    plan = plan_case(
        case, calibration, snap=not args.no_snap, registration=args.registration, use_cache=not args.no_cache
    )
    block = parse_verify(case)
    if block is not None:
        progress_on_stderr("verifying: the arm as set, second round")
    verification = (
        verify_case(case, calibration, plan, snap=not args.no_snap, block=block) if block is not None else None
    )
    if args.json:
        data = plan.to_dict()
        data["calibration_accepted"] = calibration.accepted
        if verification is not None:
            data["verify"] = verification.to_dict()
        print(dumps_strict(data))
    else:
        print(plan_table(plan, case.joint_step_deg))
        if verification is not None:
            print(verification_table(verification, case.joint_step_deg))
    return 0


def plan_table(plan: Plan, step_deg) -> str:
    """The plan as the surgeon reads it: the angles as the LCD shows them, depth, verdict, flags."""
    lines = ["Set the arm to:"]
    for i, (value, step) in enumerate(zip(plan.joint_angles_display, step_deg), 1):
        decimals = 2 if step < 0.1 else 1
        lines.append(f"  theta{i} = {value:8.{decimals}f} deg   (step {step:.3f} deg)")
    lines.append(f"Insertion depth (gyro-centre to target): {plan.insertion_depth_mm:.1f} mm")
    lines.append(
        f"Gyro-centre {plan.setting.gyro_offset_mm:.1f} mm before the entry; at these readings the needle line passes "
        f"{plan.setting.target_miss_mm:.2f} mm from the target and {plan.setting.entry_miss_mm:.2f} mm from the entry "
        f"(each angle rounded alone: {plan.rounding.target_miss_mm:.2f} / {plan.rounding.entry_miss_mm:.2f} mm)"
    )
    spread = plan.readout_spread
    lines.append(
        "The LCD's resolution alone (each angle read and set anywhere within its count) leaves a miss at the target "
        f"of {spread.target_median_mm:.2f} mm median, {spread.target_p95_mm:.2f} mm in 95 % of settings"
    )
    if plan.predicted_miss is not None:
        lines.append(plan.predicted_miss.summary())
    lines.append(
        "Reachable: yes"
        if plan.reachable
        else "NOT REACHABLE: " + "; ".join(plan.reasons) + " (angles shown are the closest reachable alternative)"
    )
    lines.append(
        f"Wrist markers: {plan.marker_reprojection_px:.2f} px (RMS) from their picks after registration; rigid-fit "
        f"residual {plan.registration_rms_mm:.2f} mm"
    )
    lines += [f"  warning: {flag}" for flag in plan.flags]
    return "\n".join(lines)
