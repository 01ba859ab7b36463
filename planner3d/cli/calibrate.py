"""``planner3d calibrate CASE [--json] [--plot FILE]``: calibrate a case's two views (thesis 6.1)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from planner3d.cli.output import announce_written, check_writable_destination, progress_on_stderr
from planner3d.paths import resolve_case

if TYPE_CHECKING:
    from planner3d.workflow.calibrate import CaseCalibration

HELP = "calibrate both views of a recorded case and report the thesis's errors"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    from planner3d.geometry.calibration import MODELS
    from planner3d.geometry.quality import AcceptanceThresholds

    parser = subparsers.add_parser("calibrate", help=HELP)
    parser.add_argument("case", help="the recorded-case folder, or a bundled case's name (`planner3d cases`)")
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object on stdout (the command-line contract)"
    )
    parser.add_argument(
        "--plot", metavar="FILE", help="write a PNG of detected vs corrected sphere centres and residuals"
    )
    parser.add_argument(
        "--no-cache", action="store_true", help="calibrate afresh: neither read nor store the cached calibration"
    )
    parser.add_argument(
        "--model", choices=MODELS, default="intensifier", help="distortion model (default: intensifier)"
    )
    limits = AcceptanceThresholds()
    for field, unit, what in (
        ("ground_truth_std_mm", "MM", "std of the ground-truth error, mm"),
        ("backprojection_std_px", "PX", "std of the back-projection error in either view, px"),
        ("triangulation_std_px", "PX", "std of the triangulation error, px"),
    ):
        parser.add_argument(
            f"--max-{field[:-3].replace('_', '-')}-{unit.lower()}",
            type=positive_limit,
            default=getattr(limits, field),
            metavar=unit,
            help=f"acceptance: largest {what} (default %(default)g)",
        )
    parser.add_argument(
        "--export-mayacam",
        metavar="DIR",
        help="also write each view's calibration as MayaCam 2.0 (XMALab), with its distortion block",
    )
    parser.add_argument(
        "--export-dlt11",
        metavar="DIR",
        help="also write each view's calibration as 11 DLT coefficients (XMALab), with its distortion block",
    )
    parser.set_defaults(func=run)


#: An acceptance limit beyond this is no limit (a typo: 1e308 would accept anything), mm or px.
MAX_LIMIT = 1000.0


def positive_limit(text: str) -> float:
    """An acceptance limit: a finite number in (0, ``MAX_LIMIT``] (argparse names the option)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (0.0 < value <= MAX_LIMIT):
        raise argparse.ArgumentTypeError(f"expected a number > 0 and at most {MAX_LIMIT:g}, got {text!r}")
    return value


def run(args: argparse.Namespace) -> int:
    from planner3d.geometry.quality import AcceptanceThresholds
    from planner3d.io.case import load_case
    from planner3d.io.destinations import check_outside_cases
    from planner3d.io.json_output import dumps_strict
    from planner3d.workflow.calibrate import require_calibration_images
    from planner3d.workflow.calibration_cache import cached_calibrate_case

    if args.plot:
        check_writable_destination(Path(args.plot), "the plot")
        check_outside_cases(args.plot, "the calibration plot", option="--plot")
    for option, folder in (("--export-mayacam", args.export_mayacam), ("--export-dlt11", args.export_dlt11)):
        if folder:
            check_outside_cases(folder, "the calibration export", is_folder=True, option=option)
    case = load_case(resolve_case(args.case))
    require_calibration_images(case)  # a pre-calibrated case: its files are the calibration
    thresholds = AcceptanceThresholds(
        args.max_ground_truth_std_mm, args.max_backprojection_std_px, args.max_triangulation_std_px
    )
    result = cached_calibrate_case(
        case, model=args.model, thresholds=thresholds, progress=progress_on_stderr, use_cache=not args.no_cache
    )
    if args.plot:
        from planner3d.workflow.plots import write_calibration_plot

        write_calibration_plot(args.plot, case, result)
        announce_written(args.plot, "calibration plot")
    for fmt, folder in (("mayacam2", args.export_mayacam), ("dlt11", args.export_dlt11)):
        if folder:
            from planner3d.io.calibration_files import export_calibrations

            image = case.load_image(case.views[0].name, "calibration")
            for path in export_calibrations(folder, result.views, (image.shape[1], image.shape[0]), (fmt,)):
                announce_written(path, f"{fmt} calibration")
            progress_on_stderr(
                f"{fmt}: P maps to distortion-corrected pixels; undistort the raw images with each view's "
                "*_distortion.json first"
            )
    if args.json:
        print(dumps_strict(result.to_dict()))
    else:
        print(report_table(result))
    return 0


def report_table(result: CaseCalibration) -> str:
    """The thesis's error report (Table 7.1 layout) as text."""
    report = result.report
    names = list(result.views)
    lines = [f"Calibration {'ACCEPTED' if report.accepted else 'REJECTED'}"]
    lines += [f"  reason: {reason}" for reason in report.reasons]
    for name in names:
        view = result.results[name]
        missing = ", ".join(result.missing[name]) or "none"
        lines.append(
            f"  view {name}: {int(view.match.found.sum())} spheres found (missing: {missing}), "
            f"{len(view.match.spurious)} spurious blobs, model {view.calibration.distortion.name}, "
            f"raw reprojection RMS {view.calibration.rms_px:.3f} px"
            + (
                ""
                if view.calibration.held_out_rms_px is None
                else f" (held out {view.calibration.held_out_rms_px:.3f})"
            )
        )
    header = f"  {'':38s}" + "".join(f"{h:>10s}" for h in ("min", "mean", "max", "std"))
    rows = [
        (
            f"ground truth, {'held out' if report.ground_truth_in_fit_mm is not None else 'in fit'} (mm)",
            report.ground_truth_mm,
        )
    ]
    if report.ground_truth_in_fit_mm is not None:
        rows.append(("ground truth, in fit (mm)", report.ground_truth_in_fit_mm))
    held = report.backprojection_in_fit_px is not None
    rows += [
        (f"back-projection {n}, {'held out' if held else 'in fit'} (px)", report.backprojection_px[n]) for n in names
    ]
    if held:
        rows += [(f"back-projection {n}, in fit (px)", report.backprojection_in_fit_px[n]) for n in names]
    rows += [(f"triangulation {n} (px)", report.triangulation_px[n]) for n in names + ["combined"]]
    lines.append(header)
    for label, s in rows:
        lines.append(f"  {label:38s}{s.min:10.3f}{s.mean:10.3f}{s.max:10.3f}{s.std:10.3f}")
    return "\n".join(lines)
