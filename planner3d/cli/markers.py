"""``planner3d markers CASE [--json]``: find, match and triangulate the small round markers of a case."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from planner3d.paths import resolve_case

if TYPE_CHECKING:
    from planner3d.workflow.markers import MarkerResult

HELP = "find the small metal markers (beads) in both target images and triangulate them"
#: The defaults of ``workflow.markers`` (repeated here so ``--help`` needs no numpy; a test keeps them equal).
DEFAULT_DIAMETER_MM = 0.8
DEFAULT_EPIPOLAR_GATE_PX = 1.5
#: Accepted option ranges (beyond them a value is a typo: 1e6 px made OpenCV allocate 250 GB).
DIAMETER_MM_RANGE = (0.01, 50.0)
DIAMETER_PX_RANGE = (0.5, 256.0)
GATE_PX_RANGE = (0.01, 100.0)


def in_range(low: float, high: float):
    """An argparse type: a finite number in [low, high] (argparse names the option in its refusal)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not low <= value <= high:  # also refuses nan and inf
            raise argparse.ArgumentTypeError(f"expected a number in [{low:g}, {high:g}], got {text!r}")
        return value

    return parse


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("markers", help=HELP)
    parser.add_argument(
        "case", help="the recorded-case folder (pre-calibrated views), or a bundled case's name (`planner3d cases`)"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout (the command-line contract)"
    )
    size = parser.add_mutually_exclusive_group()
    size.add_argument(
        "--diameter-mm",
        type=in_range(*DIAMETER_MM_RANGE),
        default=DEFAULT_DIAMETER_MM,
        help=f"the markers' diameter, mm (default {DEFAULT_DIAMETER_MM}: implanted tantalum beads); "
        "the expected size in pixels follows from the calibration's magnification",
    )
    size.add_argument(
        "--diameter-px",
        type=in_range(*DIAMETER_PX_RANGE),
        default=None,
        help="the markers' imaged diameter, px (instead of --diameter-mm)",
    )
    parser.add_argument(
        "--epipolar-gate-px",
        type=in_range(*GATE_PX_RANGE),
        default=DEFAULT_EPIPOLAR_GATE_PX,
        help=f"largest distance of a match from its epipolar line, px (default {DEFAULT_EPIPOLAR_GATE_PX})",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from planner3d.io.case import load_case
    from planner3d.io.json_output import dumps_strict
    from planner3d.workflow.markers import find_markers

    case = load_case(resolve_case(args.case))
    result = find_markers(
        case, diameter_mm=args.diameter_mm, diameter_px=args.diameter_px, gate_px=args.epipolar_gate_px
    )
    if args.json:
        print(dumps_strict(result.to_dict()))
    else:
        print(report(result))
    if not result.matched:
        print("planner3d markers: no marker was matched between the two views", file=sys.stderr)
    return 0


def report(result: MarkerResult) -> str:
    """The markers as a table: pixels in each view, world position, residuals."""
    names = list(result.detections)
    lines = [
        f"{n}: {len(d)} markers ({int(d.clipped.sum())} on a clipped background), expected {result.diameter_px[n]:.1f} px across"
        for n, d in result.detections.items()
    ]
    lines.append(
        f"{len(result.matched)} matched, {len({(v, i) for v, i, _ in result.ambiguous})} ambiguous (refused), "
        f"epipolar gate {result.epipolar_gate_px} px"
    )
    lines.append(
        f"  {'#':>3} "
        + "".join(f"{n + ' (px)':>20}" for n in names)
        + f"{'world (mm)':>28}{'epipolar':>10}{'reproj.':>9}"
    )
    for k, m in enumerate(result.matched, 1):
        pixels = "".join(f"{m.px[n][0]:10.1f}{m.px[n][1]:10.1f}" for n in names)
        world = "".join(f"{v:9.2f}" for v in m.world_mm)
        lines.append(
            f"  {k:>3} {pixels}{world} {m.epipolar_px:9.2f}{m.reprojection_px:9.2f}{'  clipped' if m.clipped else ''}"
        )
    return "\n".join(lines)
