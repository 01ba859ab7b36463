"""``planner3d score CASE --picks PICKS.json [--json]``: score saved picks as a rehearsal attempt is scored.

PICKS.json holds one object in the form of ``case.json``'s ``selections`` (a trainee's picks), checked
as the case's own picks are (``io.case.read_selections``). The score is ``workflow.score``'s: the plan
from the picks, the arm set to its LCD angles on its true base, the needle line's miss at the true
target and entry. The text output puts the trainee's own part first, the system's floor beside it
(``rehearsal.scoring.score_lines``), and "not settable" instead of a miss for a plan the arm
cannot be set to. A tutor scores a class's saved picks in batch by running it once per file.
"""

from __future__ import annotations

import argparse

from planner3d.cli.output import progress_on_stderr
from planner3d.paths import resolve_case

HELP = "score saved picks against a case's ground truth (rehearsal)"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("score", help=HELP)
    parser.add_argument(
        "case",
        help="the recorded-case folder with ground_truth (a trainee's copy or the expert's), or a bundled case's name",
    )
    parser.add_argument("--picks", required=True, help="JSON file of picks in the form of case.json's selections")
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout (the command-line contract)"
    )
    parser.add_argument(
        "--no-cache", action="store_true", help="calibrate afresh: neither read nor store the cached calibration"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from planner3d.io.case import load_case, read_selections
    from planner3d.io.json_output import dumps_strict
    from planner3d.rehearsal.scoring import score_lines
    from planner3d.workflow.calibration_cache import cached_calibrate_case
    from planner3d.workflow.score import score_selections

    case = load_case(resolve_case(args.case))
    selections = read_selections(args.picks, case)
    calibration = cached_calibrate_case(case, progress=progress_on_stderr, use_cache=not args.no_cache)
    progress_on_stderr("scoring: the plan from these picks, the arm as set on its true base")
    score = score_selections(case, selections, calibration)
    if args.json:
        print(dumps_strict(score.to_dict()))
        return 0
    for line in score_lines(score):
        print(line)
    for view, errors in score.pick_errors_px.items():
        print(f"  {view}: " + ", ".join(f"{name} {px:.1f} px" for name, px in errors.items()))
    return 0
