"""``planner3d view [CASE]``: the planning viewer in the browser (viser), on 127.0.0.1 by default.

Without CASE a bundled case opens. The printed URL carries the port the server really got (viser
moves to the next free port when the requested one is taken). Binding to another address than
the loopback makes the patient images reachable from the network: a warning says so.
"""

from __future__ import annotations

import argparse
import ipaddress
import sys
import time
from pathlib import Path

from planner3d.cli.output import progress_on_stderr
from planner3d.errors import PlannerError
from planner3d.paths import resolve_case

HELP = "open a case in the planning viewer (browser)"
DEFAULT_PORT = 8080
#: The bundled case opened without an argument: the thesis's first full calibrate-and-target run.
DEFAULT_CASE = "rep1-run1"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("view", help=HELP)
    parser.add_argument("case", nargs="?", default=None, help=f"case folder or a bundled case's name (default: {DEFAULT_CASE})")
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}; the next free one if taken)")
    parser.add_argument("--rehearsal", action="store_true", help="rehearsal mode: expert picks hidden, attempts scored")
    parser.add_argument("--history", default=None, help="rehearsal database (default: ~/.local/share/planner3d/rehearsal.sqlite, made at the first scored attempt)")
    arm = parser.add_mutually_exclusive_group()
    arm.add_argument("--arm-port", default=None, help="serial port or pyserial URL of the arm for the live mode")
    arm.add_argument("--simulate-arm", action="store_true", help="live mode with a simulated arm (at the case's imaging angles)")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: until Ctrl-C)")
    parser.set_defaults(func=_run)


def default_case_folder() -> Path:
    """The bundled case the viewer opens without an argument (``DEFAULT_CASE``, else the first with picks)."""
    from planner3d.simulate.library import library_dir, list_cases

    cases = list_cases()
    preferred = [c for c in cases if c.name == DEFAULT_CASE] or [c for c in cases if c.has_selections and c.calibration_from is None]
    if not preferred:
        raise PlannerError(f"{library_dir()}: no bundled case with expert picks found; give a case folder")
    return library_dir() / preferred[0].name


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and ``localhost``."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def _run(args: argparse.Namespace) -> int:
    from planner3d.io.case import load_case
    from planner3d.viewer.app import PlannerViewer  # viser starts threads: import only when serving

    if not 0 < args.port < 65536:
        raise PlannerError(f"--port must be between 1 and 65535, not {args.port}")
    folder = resolve_case(args.case) if args.case else default_case_folder()
    progress_on_stderr(f"loading {folder} and starting the viewer")
    case = load_case(folder)
    if not is_loopback(args.host):
        print(
            f"planner3d view: WARNING: serving on {args.host}: the case's patient images become reachable from the network",
            file=sys.stderr,
        )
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
