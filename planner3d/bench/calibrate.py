"""``planner3d bench calibrate [CASE]``: detection, correspondence and calibration of a view pair.

Per stage and view, the median wall time (ms) of our pipeline next to the thesis's Canny +
minEnclosingCircle detector, and, where the case carries ground truth, each detector's centre
error against the true blob centres (RMS px). Target: under 1 s for the pair in all.

Then the leave-one-out back-projection error at held-out spheres (issue 12.2): each sphere in
turn is left out, the view calibrated on the others, and the left-out sphere predicted in the raw
image; parametric model alone vs parametric + local residual spline, side by side, measured
against the detected centre and (where the case has ground truth) the true blob centre.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from planner3d.detection.correspondence import match_spheres
from planner3d.detection.spheres import detect_spheres, detect_spheres_thesis
from planner3d.detection.viewing_circle import find_viewing_circle
from planner3d.geometry.calibration import calibrate_view
from planner3d.geometry.quality import quality_report
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.workflow.calibrate import expected_radius_px, nominal_projection

REPEATS = 5


def timed(function, repeats: int = REPEATS):
    """(result of the last call, median wall time in ms)."""
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - start)
    return result, 1e3 * float(np.median(times))


def centre_error_rms(found: np.ndarray, truth: np.ndarray) -> tuple[float, int]:
    """RMS distance of each true centre to its nearest detection (within 3 px), and the misses."""
    d = (
        np.min(np.linalg.norm(truth[:, None] - found[None], axis=2), axis=1)
        if len(found)
        else np.full(len(truth), np.inf)
    )
    hit = d < 3.0
    return float(np.sqrt(np.mean(d[hit] ** 2))) if hit.any() else float("nan"), int((~hit).sum())


def default_case() -> Path:
    cases = sorted(p.parent for p in (assets_dir() / "cases").glob("*/case.json"))
    for folder in cases:
        if '"calibration_image"' in (folder / "case.json").read_text():
            return folder
    raise SystemExit("no bundled case with calibration images under assets/cases")


def run(quick: bool = False, case_path: str | None = None) -> int:
    case = load_case(case_path or default_case())
    objects = case.load_calibration_object()
    radius_range = expected_radius_px(case, float(np.median(objects.diameters_mm)))
    print(f"Case {case.name}: {len(objects)} spheres, median of {REPEATS} runs (ms)")
    print(
        f"  {'view':8s}{'circle':>9s}{'ours':>9s}{'thesis':>9s}{'match':>9s}{'calib':>9s}   centre error RMS px (misses): ours | thesis"
    )
    total, views, centres = 0.0, {}, {}
    for view in case.views:
        image = case.load_image(view.name, "calibration")
        circle, t_circle = timed(lambda: find_viewing_circle(image))
        ours, t_ours = timed(lambda: detect_spheres(image, circle, radius_range))
        thesis, t_thesis = timed(lambda: detect_spheres_thesis(image, circle, radius_range))
        P_nominal = nominal_projection(case, view.name, image.shape)
        match, t_match = timed(lambda: match_spheres(objects.centres_mm, ours.centres_px, P_nominal, circle.centre_px))
        found = match.found
        x = ours.centres_px[match.detection_of_sphere[found]]
        calibration, t_cal = timed(
            lambda: calibrate_view(objects.centres_mm[found], x, circle.centre_px, radius_px=circle.radius_px)
        )
        views[view.name], centres[view.name] = calibration, (found, x)
        total += t_circle + t_ours + t_match + t_cal
        truth = None
        if case.ground_truth is not None and view.name in case.ground_truth.views:
            truth = case.ground_truth.views[view.name].sphere_blob_centres_px
        errors = "n/a"
        if truth is not None:
            (e_ours, m_ours), (e_thesis, m_thesis) = (
                centre_error_rms(ours.centres_px, truth),
                centre_error_rms(thesis.centres_px, truth),
            )
            errors = f"{e_ours:.3f} ({m_ours}) | {e_thesis:.3f} ({m_thesis})"
        print(f"  {view.name:8s}{t_circle:9.1f}{t_ours:9.1f}{t_thesis:9.1f}{t_match:9.1f}{t_cal:9.1f}   {errors}")
    (n1, (f1, _)), (n2, (f2, _)) = centres.items()
    both = f1 & f2  # the thesis's report uses the spheres found in both views
    rows = {}
    for name, (found, x) in centres.items():
        full = np.full((len(objects), 2), np.nan)
        full[found] = x
        rows[name] = full[both]
    report = quality_report(objects.centres_mm[both], rows, views)
    print(f"  pair total (ours: circle + detection + correspondence + calibration): {total:.0f} ms (target < 1000 ms)")
    print(
        f"  ground-truth error {report.ground_truth_mm.mean:.3f} mm mean, back-projection {report.backprojection_px[n1].mean:.3f} / {report.backprojection_px[n2].mean:.3f} px mean"
    )
    print_leave_one_out(case, objects.centres_mm, centres, views, stride=5 if quick else 1)
    return 0


def leave_one_out_px(
    X_world: np.ndarray, x_raw: np.ndarray, centre_px, radius_px: float, local: bool, stride: int = 1
) -> np.ndarray:
    """(M, 2) predicted - measured raw position of each held-out sphere (every ``stride``-th), px."""
    out = []
    for i in range(0, len(X_world), stride):
        keep = np.arange(len(X_world)) != i
        view = calibrate_view(X_world[keep], x_raw[keep], centre_px, radius_px=radius_px, local_residual=local)
        out.append(view.project_raw(X_world[i : i + 1])[0] - x_raw[i])
    return np.array(out)


def print_leave_one_out(case, X_all: np.ndarray, centres: dict, views: dict, stride: int = 1) -> None:
    """The leave-one-out back-projection table (module docstring)."""
    print(
        f"  leave-one-out back-projection at held-out spheres (every {stride}{'st' if stride == 1 else 'th'}), RMS / max px:"
    )
    print(
        f"  {'view':8s}{'against':>16s}{'parametric':>18s}{'param + local':>18s}   local model (smoothing, in-sample LOO px)"
    )
    rms = lambda e: f"{np.sqrt(np.mean(np.sum(e**2, axis=1))):8.3f} /{np.max(np.linalg.norm(e, axis=1)):6.3f}  "
    for name, (found, x) in centres.items():
        result = views[name]
        circle = find_viewing_circle(case.load_image(name, "calibration"))
        X = X_all[found]
        errors = {
            local: leave_one_out_px(X, x, circle.centre_px, circle.radius_px, local, stride) for local in (False, True)
        }
        d = result.distortion
        about = (
            f"{d.smoothing:.1e}, {d.loo_rms_base_px:.3f} -> {d.loo_rms_px:.3f}"
            if hasattr(d, "smoothing")
            else "none (LOO chose no local term)"
        )
        print(f"  {name:8s}{'detected':>16s}  {rms(errors[False])}  {rms(errors[True])}  {about}")
        if case.ground_truth is not None and name in case.ground_truth.views:
            truth = np.asarray(case.ground_truth.views[name].sphere_blob_centres_px)[found][::stride]
            shift = x[::stride] - truth  # detected - true: the prediction error against the truth
            print(f"  {'':8s}{'true blob centre':>16s}  {rms(errors[False] + shift)}  {rms(errors[True] + shift)}")
