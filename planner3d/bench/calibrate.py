"""``planner3d bench calibrate [--case CASE] [--family NAME] [--sessions N]``: the calibration, timed and measured.

Per stage and view, the median wall time (ms) of our pipeline next to the thesis's Canny +
minEnclosingCircle detector, and, where the case carries ground truth, each detector's centre
error against the true blob centres (RMS px). Target: under 1 s for the pair in all.

Then the leave-one-out back-projection error at held-out spheres (issue 12.2): each sphere in
turn is left out, the view calibrated on the others, and the left-out sphere predicted in the raw
image; parametric model alone vs parametric + local residual spline, side by side, measured
against the detected centre and (where the case has ground truth) the true blob centre.

Then the calibration measured where the needle goes (issue 21.2), on fresh simulated sessions of
every family of ``simulate.families`` (or one, ``--family``): the calibrated map world -> raw
pixel (P and distortion) against the simulator's true one (true P, true field), on a 5 mm grid
inside the convex hull of the calibration spheres: RMS and 95th percentile, px, for the
parametric model alone, the shipped model (parametric + local spline), and the same two fitted to
the true blob centres (what detection noise costs); beside them the held-out (leave-one-out)
back-projection at the spheres that the quality report gives, which is all theatre can measure;
and one placement of the object against two (issue 21.3: the same session's case with a second
calibration image per view, the object turned and slid on the bed, ``simulate.placements``),
both through the shipped pipeline. Beside them the sampling's floor: the best estimate of the
true local field any method could make from its exact values at the spheres (the Gaussian-process
posterior mean with the family's true covariance, squared-exponential of its correlation length:
the least mean-square error of any estimator of a Gaussian field), with one placement and with
two, and the share of the field's energy above the spheres' Nyquist frequency (pi / their median
nearest-neighbour spacing in the image).
"""

from __future__ import annotations

import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from planner3d.detection.correspondence import match_spheres
from planner3d.detection.spheres import detect_spheres, detect_spheres_thesis
from planner3d.detection.viewing_circle import find_viewing_circle
from planner3d.geometry.calibration import ViewCalibration, calibrate_view
from planner3d.geometry.camera import project
from planner3d.geometry.quality import quality_report
from planner3d.io.case import load_case, write_case
from planner3d.paths import assets_dir
from planner3d.simulate.families import FAMILIES, family_settings
from planner3d.simulate.field_distortion import LocalField
from planner3d.simulate.intensifier import IntensifierField
from planner3d.simulate.placements import session_second_placement, with_second_placement
from planner3d.simulate.theatre import SPHERE_MARGIN_PX, calibration_shots, draw_session, make_case
from planner3d.workflow.calibrate import calibrate_case, expected_radius_px, nominal_projection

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


def run(
    quick: bool = False, case_path: str | None = None, sessions: int | None = None, family: str | None = None
) -> int:
    """The case's timing and leave-one-out tables, then the map error per family (module docstring)."""
    if family is None or case_path is not None:
        run_case(quick, case_path)
    families = [family] if family else list(FAMILIES)
    for name in families:
        family_settings(name)  # an unknown name fails before any work
    print_map_errors(families, sessions or (1 if quick else 3))
    return 0


def run_case(quick: bool = False, case_path: str | None = None) -> None:
    """The timing and leave-one-out tables of one case (module docstring)."""
    case = load_case(case_path or default_case())
    objects = case.load_calibration_object()
    radius_range = expected_radius_px(case, float(np.median(objects.diameters_mm)))
    print(f"Case {case.name}: {len(objects)} spheres, median of {REPEATS} runs (ms)")
    print(
        f"  {'view':8s}{'circle':>9s}{'ours':>9s}{'thesis':>9s}{'match':>9s}{'calib':>9s}   centre error RMS px "
        "(misses): ours | thesis"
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
        f"  ground-truth error {report.ground_truth_mm.mean:.3f} mm mean, back-projection "
        f"{report.backprojection_px[n1].mean:.3f} / {report.backprojection_px[n2].mean:.3f} px mean"
    )
    print_leave_one_out(case, objects.centres_mm, centres, views, stride=5 if quick else 1)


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
        f"  leave-one-out back-projection at held-out spheres (every {stride}{'st' if stride == 1 else 'th'}), RMS / "
        "max px:"
    )
    print(
        f"  {'view':8s}{'against':>16s}{'parametric':>18s}{'param + local':>18s}   local model (smoothing, in-sample "
        "LOO px)"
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


#: Step of the grid inside the calibration object's hull on which the map is measured, mm.
GRID_STEP_MM = 5.0
#: The first seed of the map-error sessions (each family uses the same seeds).
MAP_SEED0 = 7000


def hull_grid(X_world: np.ndarray, step_mm: float = GRID_STEP_MM) -> np.ndarray:
    """(M, 3) points of a ``step_mm`` grid inside the convex hull of ``X_world`` (N, 3), mm."""
    lo, hi = X_world.min(axis=0), X_world.max(axis=0)
    axes = [np.arange(a, b + 1e-9, step_mm) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return grid[Delaunay(X_world).find_simplex(grid) >= 0]


def map_error_px(view: ViewCalibration, P_true: np.ndarray, field: IntensifierField, X_world: np.ndarray) -> np.ndarray:
    """(M,) |calibrated - true| raw pixel of world points (M, 3): the whole map, P and distortion, px."""
    return np.linalg.norm(view.project_raw(X_world) - field.distort(project(P_true, X_world)), axis=1)


#: The calibrations compared per view: (label, fitted to the true blob centres?, ``calibrate_view`` options).
MAP_VARIANTS = (
    ("parametric", False, {"local_residual": False}),
    ("shipped", False, None),
    ("spline by GCV", False, {"local_criterion": "gcv"}),
    ("spline by held-out", False, {"local_criterion": "held-out"}),
    ("param., true centres", True, {"local_residual": False}),
    ("shipped, true centres", True, {}),
)


#: The label of the two-placement calibration (issue 21.3) in the map error table: the same
#: session's case with a second calibration image per view (``simulate.placements``), the
#: shipped pipeline (detection included), beside "shipped".
TWO_PLACEMENTS = "shipped, 2 placements"
#: Whether a view's second image was used (one that cannot be matched is left out by the workflow).
BOTH_USED = "both placements used"


#: The labels of the sampling floor (module docstring), one placement and two.
FLOOR_ONE, FLOOR_TWO = "floor, 1 placement", "floor, 2 placements"
#: The share of the local field's energy above the spheres' Nyquist frequency.
ABOVE_NYQUIST = "energy above Nyquist"


def sampling_floor_px(
    local: LocalField, correlation_px: float, samples_px: np.ndarray, grid_px: np.ndarray
) -> np.ndarray:
    """(M,) |estimate - true| local displacement at ideal pixels ``grid_px`` (M, 2), px: the
    Gaussian-process posterior mean from the exact displacements at ``samples_px`` (N, 2) with the
    field's own covariance (squared-exponential, ``correlation_px``; module docstring)."""
    a = np.asarray(local.amplitudes_px)
    variance = float(np.sum(a**2)) / 4  # per component: E|d|^2 = sum |a_k|^2 / 2 over two components
    kernel = lambda A, B: np.exp(-np.sum((A[:, None] - B[None]) ** 2, axis=2) / (2 * correlation_px**2))
    K = variance * kernel(samples_px, samples_px) + 1e-9 * variance * np.eye(len(samples_px))
    estimate = variance * kernel(grid_px, samples_px) @ np.linalg.solve(K, local.displacement(samples_px))
    return np.linalg.norm(estimate - local.displacement(grid_px), axis=1)


def energy_above_nyquist(local: LocalField, samples_px: np.ndarray) -> float:
    """The share of ``local``'s energy in modes above pi / h, h the samples' (N, 2) median
    nearest-neighbour spacing, px."""
    h = float(np.median(cKDTree(samples_px).query(samples_px, k=2)[0][:, 1]))
    energy = np.sum(np.asarray(local.amplitudes_px) ** 2, axis=1)
    fast = np.linalg.norm(np.asarray(local.wavevectors_rad_per_px), axis=1) > np.pi / h
    return float(energy[fast].sum() / energy.sum())


def family_map_errors(family: str, seed: int, work: str) -> dict:
    """One fresh calibration session of ``family``: per view and variant, the map errors (M,) px,
    and the held-out back-projection RMS of the shipped calibration (px)."""
    session = draw_session(seed, family_settings(family))
    shots = calibration_shots(session)
    case, files = make_case(session, f"{family} seed {seed}", shots, None)
    case = write_case(case, Path(work) / f"{family}-{seed}", files)
    calibration = calibrate_case(case)
    two_case, two_files = with_second_placement(session, *make_case(session, f"{family} seed {seed}", shots, None))
    two_placements = calibrate_case(write_case(two_case, Path(work) / f"{family}-{seed}-two", two_files)).views
    objects = calibration.object
    grid = hull_grid(objects.centres_mm)
    T_second = session_second_placement(session)
    second_centres = objects.centres_mm @ T_second[:3, :3].T + T_second[:3, 3]
    out = {}
    for name, result in calibration.results.items():
        truth = case.ground_truth.views[name]
        field = IntensifierField.from_json(dict(truth.calibration_distortion))
        P_true = np.asarray(truth.calibration_P)
        found = result.match.found
        centres = {False: result.centres_raw_px[found], True: np.asarray(truth.sphere_blob_centres_px)[found]}
        errors = {}
        for label, true_centres, options in MAP_VARIANTS:
            if options is None:
                view = result.calibration
            else:
                view = calibrate_view(
                    objects.centres_mm[found],
                    centres[true_centres],
                    result.circle.centre_px,
                    radius_px=result.circle.radius_px,
                    **options,
                )
            errors[label] = map_error_px(view, P_true, field, grid)
        errors[TWO_PLACEMENTS] = map_error_px(two_placements[name], P_true, field, grid)
        errors[BOTH_USED] = np.array([float(two_placements[name].method == "two_placements")])
        if field.local is not None:  # the sampling's floor, at the spheres each placement showed
            firsts = project(P_true, objects.centres_mm[found])
            seconds = project(P_true, second_centres)
            r = np.linalg.norm(field.distort(seconds) - result.circle.centre_px, axis=1)
            both = np.vstack([firsts, seconds[r < result.circle.radius_px - SPHERE_MARGIN_PX]])
            ideal_grid = project(P_true, grid)
            correlation = FAMILIES[family].local_correlation_px
            errors[FLOOR_ONE] = sampling_floor_px(field.local, correlation, firsts, ideal_grid)
            errors[FLOOR_TWO] = sampling_floor_px(field.local, correlation, both, ideal_grid)
            errors[ABOVE_NYQUIST] = np.array([energy_above_nyquist(field.local, firsts)])
        held = result.calibration.held_out_residuals_px
        errors["held out at spheres"] = None if held is None else np.linalg.norm(held, axis=1)
        out[name] = errors
    return out


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values**2)))


def print_map_errors(families: list[str], sessions: int) -> None:
    """The map error table (module docstring), per family, over ``sessions`` fresh sessions each."""
    jobs = [(f, MAP_SEED0 + k) for f in families for k in range(sessions)]
    with tempfile.TemporaryDirectory(prefix="planner3d-calibrate-") as work:
        with ProcessPoolExecutor(max(1, min(2, os.cpu_count() or 1)), mp_context=get_context("spawn")) as pool:
            results = list(pool.map(family_map_errors, *zip(*jobs), [work] * len(jobs)))
    print(
        f"\nMap error inside the calibrated volume (grid {GRID_STEP_MM:g} mm in the spheres' hull) against the "
        f"simulator's true map, {sessions} session(s) per family, both views pooled: RMS / p95 px   (target: shipped "
        f"RMS <= 0.12 px); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    labels = [v[0] for v in MAP_VARIANTS] + [TWO_PLACEMENTS, FLOOR_ONE, FLOOR_TWO, "held out at spheres"]
    print(f"  {'family':14s}" + "".join(f"{label:>22s}" for label in labels))
    for family in families:
        rows = [r for (f, _), r in zip(jobs, results) if f == family]
        cells = []
        for label in labels:
            values = [v[label] for r in rows for v in r.values() if v.get(label) is not None]
            if not values:
                cells.append(f"{'n/a':>22s}")
                continue
            e = np.concatenate(values)
            cells.append(f"{_rms(e):13.3f} /{np.percentile(e, 95):7.3f}")
        used = [v[BOTH_USED][0] for r in rows for v in r.values()]
        above = [v[ABOVE_NYQUIST][0] for r in rows for v in r.values() if ABOVE_NYQUIST in v]
        nyquist = f"; local field's energy above the spheres' Nyquist {np.mean(above):.0%}" if above else ""
        print(
            f"  {family:14s}"
            + "".join(cells)
            + f"   (both placements used in {sum(used):.0f} of {len(used)} views{nyquist})"
        )
