"""``planner3d cases [FOLDER] [--json] [--check] [--rebuild]``: the recorded-case library."""

from __future__ import annotations

import argparse
import sys

from planner3d.cli.output import progress_on_stderr

HELP = "list the recorded cases (default: the bundled library)"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from planner3d.simulate.library import LIBRARY_SEED

    parser = subparsers.add_parser("cases", help=HELP)
    parser.add_argument("folder", nargs="?", help="a folder of case folders (default: assets/cases)")
    parser.add_argument("--json", action="store_true", help="print a JSON list on stdout")
    parser.add_argument("--check", action="store_true", help="load every case fully (files, images, selections)")
    parser.add_argument("--rebuild", action="store_true", help="re-make the simulated library into the folder first")
    parser.add_argument(
        "--seed", type=int, default=LIBRARY_SEED, help=f"library seed for --rebuild (default {LIBRARY_SEED})"
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from planner3d.io.json_output import dumps_strict
    from planner3d.simulate.library import build_library, library_dir, list_cases

    folder = args.folder or library_dir()
    if args.rebuild:
        build_library(folder, seed=args.seed, overwrite=True, progress=lambda line: print(line, file=sys.stderr))
    if args.check:
        progress_on_stderr(f"checking every case in {folder} (files, images, selections)")
    cases = list_cases(folder, validate=args.check)
    if args.json:
        print(dumps_strict([c.to_json() for c in cases]))
        return 0
    width = max((len(c.name) for c in cases), default=4)
    print(f"{'name':<{width}}  {'scene':<11} {'selections':<10}  title")
    for c in cases:
        print(f"{c.name:<{width}}  {c.scene:<11} {'yes' if c.has_selections else 'no':<10}  {c.title}")
    return 0
