"""``planner3d view [CASE]``: the planning viewer in the browser (viser), on 127.0.0.1 by default.

Without CASE a bundled case opens. The printed URL carries the port the server really got (viser
moves to the next free port when the requested one is taken). Binding to another address than
the loopback makes the patient images reachable from the network: it needs ``--allow-remote``
and a warning says so (``viewer.hosts``).
"""

from __future__ import annotations

import argparse
import sys
import time

from planner3d.cli.output import progress_on_stderr
from planner3d.errors import PlannerError
from planner3d.paths import resolve_case
from planner3d.viewer.default_case import DEFAULT_CASE, default_case_folder
from planner3d.viewer.hosts import check_bind_host

HELP = "open a case in the planning viewer (browser)"
DEFAULT_PORT = 8080


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("view", help=HELP)
    parser.add_argument(
        "case", nargs="?", default=None, help=f"case folder or a bundled case's name (default: {DEFAULT_CASE})"
    )
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a --host beyond this machine (serves patient images to the network, no authentication)",
    )
    parser.add_argument(
        "--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}; the next free one if taken)"
    )
    parser.add_argument("--rehearsal", action="store_true", help="rehearsal mode: expert picks hidden, attempts scored")
    parser.add_argument(
        "--history",
        default=None,
        help="rehearsal database (default: ~/.local/share/planner3d/rehearsal.sqlite, "
        "made at the first scored attempt)",
    )
    arm = parser.add_mutually_exclusive_group()
    arm.add_argument("--arm-port", default=None, help="serial port or pyserial URL of the arm for the live mode")
    arm.add_argument(
        "--simulate-arm", action="store_true", help="live mode with a simulated arm (at the case's imaging angles)"
    )
    parser.add_argument(
        "--duration", type=float, default=None, help="stop after this many seconds (default: until Ctrl-C)"
    )
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from planner3d.io.case import load_case
    from planner3d.viewer.app import PlannerViewer  # viser starts threads: import only when serving

    if not 0 < args.port < 65536:
        raise PlannerError(f"--port must be between 1 and 65535, not {args.port}")
    warning = check_bind_host(args.host, args.allow_remote)  # refused beyond loopback without --allow-remote
    folder = resolve_case(args.case) if args.case else default_case_folder()
    progress_on_stderr(f"loading {folder} and starting the viewer")
    case = load_case(folder)
    if case.precalibrated and (args.arm_port or args.simulate_arm or args.rehearsal):  # picking and triangulation only
        option = "--rehearsal" if args.rehearsal else ("--arm-port" if args.arm_port else "--simulate-arm")
        raise PlannerError(
            f"{folder}: {option} needs a planning case; the viewer opens a pre-calibrated case "
            "for picking and triangulating points only (no live arm, no rehearsal)"
        )
    if warning:
        print(f"planner3d view: {warning}", file=sys.stderr)
    viewer = PlannerViewer(case, args.host, args.port, history_path=args.history, rehearsal=args.rehearsal)
    if args.arm_port or args.simulate_arm:
        viewer.start_live_arm(port=args.arm_port)
    print(f"planner3d view: {case.title or folder.name} at {viewer.url}", file=sys.stderr, flush=True)
    try:
        deadline = None if args.duration is None else time.monotonic() + args.duration
        while deadline is None or time.monotonic() < deadline:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        viewer.stop()
    return 0
