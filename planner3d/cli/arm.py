"""``planner3d arm [--port PORT | --simulate]``: a terminal monitor of the arm's live joint angles.

Shows the link status and, while live, θ1…θ5 from the arm file's read-out calibration; stops on
Ctrl-C or after ``--duration`` seconds. ``--simulate`` serves a software arm speaking the real
protocol on 127.0.0.1 and monitors it (``--serve``: only serves it, printing its ``socket://`` URL
for another program such as the viewer). ``--json`` prints the last reading on stdout at the end.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from dataclasses import asdict
from typing import TYPE_CHECKING

from planner3d.errors import PlannerError

if TYPE_CHECKING:
    import numpy as np

    from planner3d.readout.reader import JointReader, Reading
    from planner3d.readout.simulator import SimulatedArm

HELP = "monitor the arm's live joint angles (or a simulated arm)"

REFRESH_S = 0.1
SWEEP_AMPLITUDE_DEG = 10.0
SWEEP_PERIODS_S = (11.0, 13.0, 7.0, 17.0, 5.0)


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("arm", help=HELP)
    source = parser.add_mutually_exclusive_group(required=True)
    source.add_argument("--port", help="serial port or pyserial URL of the arm (e.g. /dev/ttyACM0)")
    source.add_argument("--simulate", action="store_true", help="monitor a simulated arm served on 127.0.0.1")
    parser.add_argument("--arm", default=None, help="arm description JSON (default: the bundled prototype)")
    parser.add_argument(
        "--theta",
        nargs=5,
        type=float,
        metavar="DEG",
        help="with --simulate: hold these joint angles (default: a slow ±10° sweep about zero)",
    )
    parser.add_argument(
        "--serve",
        action="store_true",
        help="with --simulate: only serve the simulated arm for another program (prints its socket:// URL)",
    )
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument(
        "--write-lcd-calibration",
        action="store_true",
        help="store the arm file's zero offsets and signs in the arm's EEPROM (its LCD then agrees)",
    )
    parser.add_argument("--json", action="store_true", help="print the last reading as JSON on stdout")
    parser.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    if (args.theta is not None or args.serve) and not args.simulate:
        raise PlannerError("--theta and --serve only apply with --simulate")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise PlannerError(f"--duration must be a positive number of seconds, not {args.duration}")
    from planner3d.arm.readout_mapping import load_readout_mapping
    from planner3d.io.json_output import dumps_strict
    from planner3d.readout.reader import JointReader
    from planner3d.readout.simulator import SimulatedArm

    mapping = load_readout_mapping(args.arm)
    simulated = None
    port = args.port
    if args.simulate:
        if args.theta is not None:
            simulated = SimulatedArm(mapping, theta_deg=args.theta)
        else:
            simulated = SimulatedArm(mapping, motion=_sweep)
        port = simulated.serve_tcp()
        if args.serve:
            return _serve(simulated, port, args.duration)
    reading = None
    try:
        with JointReader(port, mapping) as reader:
            reading = _monitor(reader, args.duration, args.write_lcd_calibration)
    finally:
        if simulated is not None:
            simulated.close()
    if args.json:
        print(dumps_strict(reading_to_json(reading), indent=2))
    return 0 if reading.is_live else 1


def _serve(simulated: SimulatedArm, url: str, duration: float | None) -> int:
    """Keep the simulated arm served (one client at a time) until Ctrl-C or ``duration``."""
    print(url, flush=True)
    print(f"planner3d arm: simulated arm on {url} (Ctrl-C to stop)", file=sys.stderr)
    try:
        if duration is None:
            threading.Event().wait()
        else:
            time.sleep(duration)
    except KeyboardInterrupt:
        pass
    finally:
        simulated.close()
    return 0


def _sweep(t: float) -> np.ndarray:
    import numpy as np

    return SWEEP_AMPLITUDE_DEG * np.sin(2 * np.pi * t / np.array(SWEEP_PERIODS_S))


def _monitor(reader: JointReader, duration: float | None, write_calibration: bool) -> Reading:
    """Refresh one status line on stderr until Ctrl-C or ``duration``; the last reading."""
    interactive = sys.stderr.isatty()
    start = time.monotonic()
    reading = reader.latest()
    last_printed = None
    pending_calibration = write_calibration
    try:
        while duration is None or time.monotonic() - start < duration:
            time.sleep(REFRESH_S)
            reading = reader.latest()
            if pending_calibration and reading.is_live:
                reader.write_lcd_calibration()
                pending_calibration = False
            line = format_reading(reading)
            if interactive:
                print("\r" + line + "\x1b[K", end="", file=sys.stderr, flush=True)
            elif reading.status != last_printed:
                print(line, file=sys.stderr)
                last_printed = reading.status
    except KeyboardInterrupt:
        pass
    if interactive:
        print(file=sys.stderr)
    reading = reader.latest()
    if not interactive:
        print(format_reading(reading), file=sys.stderr)
    return reading


def format_reading(reading: Reading) -> str:
    """One line: status, and θ1…θ5 only while live."""
    status = reading.status.value.upper()
    if not reading.is_live:
        return f"{status:<12} {reading.message}"
    angles = "  ".join(f"θ{i + 1} {v:+7.2f}" for i, v in enumerate(reading.theta_deg))
    c = reading.counters
    return (
        f"{status:<12} seq {reading.sample.seq:5d}  age {1000 * reading.age_s:3.0f} ms  {angles}"
        f"  (dropped {c.dropped}, bad lines {c.bad_lines})"
    )


def reading_to_json(reading: Reading) -> dict:
    """The reading as plain JSON types; ``theta_deg`` is null unless the link is live."""
    sample = reading.sample
    offsets = reading.offsets
    return {
        "port": reading.port,
        "status": reading.status.value,
        "live": reading.is_live,
        "message": reading.message,
        "theta_deg": None if reading.theta_deg is None else [float(v) for v in reading.theta_deg],
        "last_sample": None
        if sample is None
        else {
            "seq": sample.seq,
            "counts": list(sample.counts),
            "theta_deg": [float(v) for v in sample.theta_deg],
            "age_s": reading.age_s,
        },
        "identity": None if reading.identity is None else asdict(reading.identity),
        "lcd_offsets": None
        if offsets is None
        else {"from_eeprom": offsets.from_eeprom, "offset_cdeg": list(offsets.offset_cdeg), "sign": list(offsets.sign)},
        "counters": asdict(reading.counters),
    }
