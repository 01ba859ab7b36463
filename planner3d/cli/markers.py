"""``planner3d markers CASE [CASE …] [--json]``: find, match and triangulate the small round markers of a case.

One case: its markers, ambiguous pairings refused. Several cases (frames of one recording, frame 0
first): the beads tracked over the frames, grouped into bones, every ambiguity decided by rigidity
or refused (``workflow.marker_frames``).
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from planner3d.paths import resolve_case

if TYPE_CHECKING:
    from planner3d.workflow.marker_frames import FrameTracking
    from planner3d.workflow.markers import MarkerResult

HELP = "find the small metal markers (beads) in both target images and triangulate them"
#: The defaults of ``workflow.markers`` (repeated here so ``--help`` needs no numpy; a test keeps them equal).
DEFAULT_DIAMETER_MM = 0.8
DEFAULT_EPIPOLAR_GATE_PX = 1.5
DEFAULT_RIGID_TOLERANCE_MM = 0.3
#: Accepted option ranges (beyond them a value is a typo: 1e6 px made OpenCV allocate 250 GB).
DIAMETER_MM_RANGE = (0.01, 50.0)
DIAMETER_PX_RANGE = (0.5, 256.0)
GATE_PX_RANGE = (0.01, 100.0)
RIGID_TOLERANCE_MM_RANGE = (0.001, 50.0)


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
        "case",
        nargs="+",
        help="the recorded-case folder (pre-calibrated views), or a bundled case's name (`planner3d cases`); "
        "several: frames of one recording (same views, frame 0 first), ambiguities decided by the bones' rigidity",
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
    parser.add_argument(
        "--rigid-tolerance-mm",
        type=in_range(*RIGID_TOLERANCE_MM_RANGE),
        default=DEFAULT_RIGID_TOLERANCE_MM,
        help="several frames: beads of one bone keep their distances within this, mm "
        f"(default {DEFAULT_RIGID_TOLERANCE_MM})",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from planner3d.io.case import load_case
    from planner3d.io.json_output import dumps_strict
    from planner3d.workflow.marker_frames import track_frames
    from planner3d.workflow.markers import find_markers

    cases = [load_case(resolve_case(c)) for c in args.case]
    options = {"diameter_mm": args.diameter_mm, "diameter_px": args.diameter_px, "gate_px": args.epipolar_gate_px}
    if len(cases) > 1:
        tracking = track_frames(cases, tolerance_mm=args.rigid_tolerance_mm, **options)
        print(dumps_strict(tracking.to_dict()) if args.json else frames_report(tracking))
        for f in tracking.frames:
            for reason in f.result.reasons:
                print(f"planner3d markers: {f.case.folder}: {reason}", file=sys.stderr)
        return 0
    result = find_markers(cases[0], **options)
    if args.json:
        print(dumps_strict(result.to_dict()))
    else:
        print(report(result))
    for reason in result.reasons:
        print(f"planner3d markers: {reason}", file=sys.stderr)
    if not result.matched:
        print("planner3d markers: no marker was matched between the two views", file=sys.stderr)
    return 0


def report(result: MarkerResult) -> str:
    """The markers as a table: pixels in each view, world position, residuals."""
    names = list(result.detections)
    lines = [
        f"{n}: {len(d)} markers ({int(d.clipped.sum())} on a clipped background), expected {result.diameter_px[n]:.1f} "
        "px across"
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


def frames_report(tracking: FrameTracking) -> str:
    """Per frame: beads matched (by epipolar geometry alone, by rigidity), refused; per bone: its rigidity."""
    lines = []
    for k, f in enumerate(tracking.frames):
        matched = tracking.matched(k)
        by_rigidity = sum(how == "rigidity" for _, _, how in matched)
        refused = len({(d.view, d.detection) for d in tracking.undecided(k)})
        found = ", ".join(f"{n} {len(d)}" for n, d in f.result.detections.items())
        lines.append(
            f"frame {k} ({f.case.folder}): markers {found}; {len(matched)} matched "
            f"({len(matched) - by_rigidity} by the epipolar geometry alone, {by_rigidity} decided by rigidity), "
            f"{refused} ambiguous (refused)"
        )
        lines.append(
            f"  {'track':>5} {'bone':>4} " + "".join(f"{n + ' (px)':>20}" for n in f.names) + f"{'world (mm)':>28}"
        )
        for m, track, how in sorted(matched, key=lambda item: (item[1] is None, item[1] or 0)):
            bone = tracking.track_bone.get(track) if track is not None else None
            pixels = "".join(f"{m.px[n][0]:10.1f}{m.px[n][1]:10.1f}" for n in f.names)
            world = "".join(f"{v:9.2f}" for v in m.world_mm)
            lines.append(f"  {track or '-':>5} {bone or '-':>4} {pixels}{world}  {how}")
    for bone in tracking.bones:
        rigid = "; ".join(
            f"frames 0-{k}: rigid-fit RMS {b.fit_rms_mm:.3f} mm, "
            f"inter-bead distance change RMS {b.distance_rms_mm:.3f} mm"
            for k, b in bone.pairs
        )
        lines.append(f"bone {bone.id}: {len(bone.tracks)} beads; {rigid}")
    return "\n".join(lines)
