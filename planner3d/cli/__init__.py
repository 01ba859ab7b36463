"""The ``planner3d`` command line: one module per subcommand, each a thin edge over the core.

Each module named in ``SUBCOMMANDS`` defines ``add_parser(subparsers)``, which adds its parser and
sets ``func(args) -> int`` as the default. Human text goes to stderr; ``--json`` output to stdout.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from planner3d import __version__
from planner3d.errors import PlannerError

SUBCOMMANDS = ("bench", "urdf", "arm", "calibrate", "plan", "score", "view", "simulate", "cases")


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand of ``SUBCOMMANDS``."""
    parser = argparse.ArgumentParser(prog="planner3d", description="Plan fluoroscopy-guided needle placement with a 5-joint passive arm.")
    parser.add_argument("--version", action="version", version=f"planner3d {__version__}")
    subparsers = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"planner3d.cli.{name}").add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; a PlannerError becomes a one-line reason on stderr and exit code 2."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PlannerError as exc:
        print(f"planner3d {args.command}: {exc}", file=sys.stderr)
        return 2
