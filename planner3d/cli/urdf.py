"""``planner3d urdf [--check]``: generate ``urdf/needle_arm.urdf`` and ``meshes/`` from the arm description."""

from __future__ import annotations

import argparse
import sys

from planner3d.cli.output import progress_on_stderr
from planner3d.paths import repository_root

HELP = "generate the arm's URDF and STL meshes from its description"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("urdf", help=HELP)
    parser.add_argument("--arm", default=None, help="arm description JSON (default: the bundled prototype)")
    parser.add_argument("--root", default=None, help="folder that holds urdf/ and meshes/ (default: the repository)")
    parser.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 if the files there differ from what would be generated",
    )
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from planner3d.arm.description import load_arm
    from planner3d.arm.urdf_model import model_differences, model_files, write_model_files

    arm = load_arm(args.arm)
    root = args.root or repository_root()
    progress_on_stderr(f"generating the URDF and meshes of {arm.source}")
    files = model_files(arm)
    if args.check:
        problems = model_differences(root, files)
        for line in problems:
            print(f"planner3d urdf --check: {line}", file=sys.stderr)
        if problems:
            print("planner3d urdf --check: run `planner3d urdf` to regenerate", file=sys.stderr)
            return 1
        print(f"planner3d urdf --check: {len(files)} files match {arm.source}", file=sys.stderr)
        return 0
    write_model_files(root, files)
    print(f"planner3d urdf: wrote {len(files)} files under {root} from {arm.source}", file=sys.stderr)
    return 0
