"""``planner3d calibrate CASE [--json] [--plot FILE]``: calibrate a case's two views (thesis 6.1)."""

from __future__ import annotations

import argparse
import json
import sys

from planner3d.geometry.calibration import MODELS
from planner3d.geometry.quality import AcceptanceThresholds
from planner3d.io.case import load_case
from planner3d.workflow.calibrate import CaseCalibration, calibrate_case


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("calibrate", help="calibrate both views of a recorded case and report the thesis's errors")
    parser.add_argument("case", help="the recorded-case folder")
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout (the command-line contract)")
    parser.add_argument("--plot", metavar="FILE", help="write a PNG of detected vs corrected sphere centres and residuals")
    parser.add_argument("--model", choices=MODELS, default="intensifier", help="distortion model (default: intensifier)")
    limits = AcceptanceThresholds()
    parser.add_argument("--max-ground-truth-std-mm", type=float, default=limits.ground_truth_std_mm)
    parser.add_argument("--max-backprojection-std-px", type=float, default=limits.backprojection_std_px)
    parser.add_argument("--max-triangulation-std-px", type=float, default=limits.triangulation_std_px)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    case = load_case(args.case)
    thresholds = AcceptanceThresholds(args.max_ground_truth_std_mm, args.max_backprojection_std_px, args.max_triangulation_std_px)
    result = calibrate_case(case, model=args.model, thresholds=thresholds, progress=lambda stage, _: print(f"  {stage}", file=sys.stderr))
    if args.plot:
        from planner3d.io.plots import write_calibration_plot

        write_calibration_plot(args.plot, case, result)
    if args.json:
        print(json.dumps(result.to_dict()))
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
        lines.append(f"  view {name}: {int(view.match.found.sum())} spheres found (missing: {missing}), "
                     f"{len(view.match.spurious)} spurious blobs, model {view.calibration.distortion.name}, "
                     f"raw reprojection RMS {view.calibration.rms_px:.3f} px")
    header = f"  {'':30s}" + "".join(f"{h:>10s}" for h in ("min", "mean", "max", "std"))
    rows = [(f"ground truth, {'held out' if report.ground_truth_in_fit_mm is not None else 'in fit'} (mm)", report.ground_truth_mm)]
    if report.ground_truth_in_fit_mm is not None:
        rows.append(("ground truth, in fit (mm)", report.ground_truth_in_fit_mm))
    rows += [(f"back-projection {n} (px)", report.backprojection_px[n]) for n in names]
    rows += [(f"triangulation {n} (px)", report.triangulation_px[n]) for n in names + ["combined"]]
    lines.append(header)
    for label, s in rows:
        lines.append(f"  {label:30s}{s.min:10.3f}{s.mean:10.3f}{s.max:10.3f}{s.std:10.3f}")
    return "\n".join(lines)
