"""``planner3d simulate OUT --scene KIND --seed N``: write one simulated recorded case (ground truth included)."""

from __future__ import annotations

import argparse
from pathlib import Path

from planner3d.cli.output import announce_written, check_writable_destination, progress_on_stderr
from planner3d.errors import PlannerError

HELP = "simulate a C-arm session and write it as a recorded case"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from planner3d.simulate.intensifier import VideoChain
    from planner3d.simulate.library import SCENES

    parser = subparsers.add_parser("simulate", help=HELP)
    parser.add_argument("out", help="the case folder to create")
    parser.add_argument("--scene", choices=SCENES, default="phantom1", help="what is imaged (default: phantom1)")
    parser.add_argument("--seed", type=int, default=0, help="the session's seed (same seed, same case)")
    parser.add_argument("--washer-mm", type=float, default=8.0, help="phantom 1: washer inner diameter, mm")
    parser.add_argument("--calyx", type=int, choices=(1, 2, 3), default=1, help="phantom 2: calyx to target")
    parser.add_argument(
        "--position",
        type=float,
        nargs=2,
        metavar=("X_MM", "Y_MM"),
        default=(0.0, 0.0),
        help="where the phantom lies on the bed, mm (default: centre of the calibrated volume)",
    )
    parser.add_argument("--adc-bits", type=int, choices=(10, 12), default=10, help="joint read-out converter")
    parser.add_argument(
        "--photons",
        type=float,
        default=VideoChain().photons_per_px,
        help="X-ray quanta per pixel of open beam: lower is noisier (default %(default)g)",
    )
    parser.add_argument("--trainee", action="store_true", help="leave the expert's selections out")
    parser.add_argument(
        "--second-placement",
        action="store_true",
        help="a second calibration image per view, the object moved on the bed (a denser calibration)",
    )
    parser.add_argument("--overwrite", action="store_true", help="replace an existing case folder")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        raise PlannerError(f"{out}: already exists; refusing to overwrite it (--overwrite replaces it)")
    if out.exists() and not out.is_dir():
        raise PlannerError(f"{out}: exists and is not a folder; a case is a folder")
    check_writable_destination(out, "the case")
    progress_on_stderr(f"simulating the {args.scene} session (seed {args.seed}): calibration and target images")
    from planner3d.io.json_output import dumps_strict
    from planner3d.simulate.intensifier import VideoChain
    from planner3d.simulate.library import simulate_case
    from planner3d.simulate.theatre import TheatreSettings

    case = simulate_case(
        args.out,
        args.scene,
        args.seed,
        washer_mm=args.washer_mm,
        calyx=args.calyx,
        position_mm=tuple(args.position),
        settings=TheatreSettings(adc_bits=args.adc_bits, chain=VideoChain(photons_per_px=args.photons)),
        with_selections=not args.trainee,
        overwrite=args.overwrite,
        second_placement=args.second_placement,
    )
    announce_written(case.folder, f"recorded case: {case.title}")
    if args.json:
        truth = case.ground_truth
        print(
            dumps_strict(
                {
                    "case": str(case.folder),
                    "title": case.title,
                    "scene": args.scene,
                    "seed": args.seed,
                    "joint_angles_deg": case.joint_angles_deg,
                    "entry_world_mm": None if truth.entry_world_mm is None else truth.entry_world_mm.tolist(),
                    "target_world_mm": None if truth.target_world_mm is None else truth.target_world_mm.tolist(),
                }
            )
        )
    return 0
