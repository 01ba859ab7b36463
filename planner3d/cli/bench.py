"""``planner3d bench NAME``: benchmarks that print figures (ours next to a reference, one run)."""

from __future__ import annotations

import argparse
import importlib

BENCHMARKS = (
    "geometry",
    "workspace",
    "calibrate",
    "simulate",
    "readout",
    "accuracy",
    "viewer",
    "snap",
    "cli",
    "setting",
    "malformed",
    "degenerate",
    "hostile",
    "real",
)
HELP = "run a benchmark and print its figures"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("bench", help=HELP, description=__doc__)
    parser.add_argument("name", choices=BENCHMARKS, help="which benchmark")
    parser.add_argument("--quick", action="store_true", help="smaller sizes (for smoke tests)")
    parser.add_argument("--case", help="a recorded case for the benchmarks that run on one (default: a bundled case)")
    parser.add_argument(
        "--sessions", type=int, help="fresh simulated sessions for the benchmarks that run a batch (accuracy)"
    )
    parser.add_argument(
        "--family",
        help="a simulated theatre family (simulate.families) for the benchmarks that simulate (accuracy, calibrate)",
    )
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    options = {"case_path": args.case} if args.case else {}
    if args.sessions:
        options["sessions"] = args.sessions
    if args.family:
        options["family"] = args.family
    return importlib.import_module(f"planner3d.bench.{args.name}").run(quick=args.quick, **options)
