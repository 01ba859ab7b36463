"""``planner3d bench degenerate``: degenerate geometries must be refused or flagged (issue 11).

Each kind below turns a copy of a bundled case into a geometry that must not give a confident
plan (orbital hints swapped, M1/M2 swapped in both views, target images swapped, joint angles
not read, θ2 = 720°, absurd read-out steps, a level of the calibration object hidden, collinear
markers, entry = target, ...). Every variant is calibrated and planned as ``planner3d plan`` does
and ends as one of: refused (a ``PlannerError``: the command line's one-line reason), flagged (a
plan that is not reachable, or has reasons or flags), unflagged (a plain reachable plan), or a
traceback (any other exception). For unflagged plans the true miss is measured: the needle line
the arm really makes when set to the plan's displayed angles (the case's ground-truth base pose,
forward kinematics) against the true target. Next to them, as the reference, each case as
recorded (which must plan without a new flag). Target: 0 tracebacks, 0 plans wrong by more than
5 mm without a flag.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from planner3d.arm.description import load_arm
from planner3d.errors import PlannerError
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.targeting.miss import miss_distance, set_needle_line
from planner3d.workflow.calibrate import CaseCalibration, calibrate_case
from planner3d.workflow.case_plan import plan_case

#: Cases with their own calibration images (the variants edit them).
CASES = ("rep1-run1", "accuracy-7mm", "phantom2-calyx1")
QUICK_CASES = ("rep1-run1",)
#: A plan whose true target miss exceeds this is wrong, mm (issue 11).
WRONG_MM = 5.0


def _views(data: dict) -> tuple[dict, dict]:
    return data["views"][0], data["views"][1]


def swap_orbital(folder: Path, data: dict) -> None:
    a, b = _views(data)
    a["orbital_deg"], b["orbital_deg"] = b["orbital_deg"], a["orbital_deg"]


def swap_hints(folder: Path, data: dict) -> None:
    swap_orbital(folder, data)
    a, b = _views(data)
    a["lateral_mm"], b["lateral_mm"] = b["lateral_mm"], a["lateral_mm"]


def swap_markers(first: str, second: str) -> Callable[[Path, dict], None]:
    def mutate(folder: Path, data: dict) -> None:
        for view in data["selections"].values():
            picks = view["wrist_markers"]
            picks[first], picks[second] = picks[second], picks[first]

    return mutate


def swap_target_images(folder: Path, data: dict) -> None:
    a, b = _views(data)
    a["target_image"], b["target_image"] = b["target_image"], a["target_image"]


def set_angles(values: Callable[[list], list]) -> Callable[[Path, dict], None]:
    def mutate(folder: Path, data: dict) -> None:
        data["joint_angles_deg"] = values(list(data["joint_angles_deg"]))

    return mutate


def set_step(step: float) -> Callable[[Path, dict], None]:
    def mutate(folder: Path, data: dict) -> None:
        data["joint_step_deg"] = [step] * 5

    return mutate


def hide_level(folder: Path, data: dict) -> None:
    """Inpaint every sphere of the object's first level in the first view's calibration image."""
    view = _views(data)[0]
    lines = [
        line.split(",")
        for line in (folder / data["calibration_object"]).read_text().splitlines()
        if line and not line.startswith("#")
    ]
    header, rows = lines[0], lines[1:]
    level = [row[header.index("level")] for row in rows]
    centres = np.asarray(data["ground_truth"]["views"][view["name"]]["sphere_blob_centres_px"])
    path = folder / view["calibration_image"]
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    mask = np.zeros_like(image)
    for centre, group in zip(centres, level):
        if group == level[0]:
            cv2.circle(mask, tuple(int(v) for v in np.round(centre)), 20, 255, -1)
    cv2.imwrite(str(path), cv2.inpaint(image, mask, 5, cv2.INPAINT_TELEA))


def collinear_marker_picks(folder: Path, data: dict) -> None:
    """The four marker picks of each view put evenly on the line from M1's pick to M2's."""
    for view in data["selections"].values():
        picks = view["wrist_markers"]
        start, end = np.asarray(picks["M1"], dtype=float), np.asarray(picks["M2"], dtype=float)
        for k, marker in enumerate(("M1", "M3", "M4", "M2")):
            picks[marker] = (start + (end - start) * k / 3).round(1).tolist()


def collinear_marker_file(folder: Path, data: dict) -> None:
    """The marker file's four centres moved onto one line (x = y = 0)."""
    path = folder / data["wrist_markers"]
    lines = path.read_text().splitlines()
    header = next(line.split(",") for line in lines if line.startswith("id,"))
    out, k = [], 0
    for line in lines:
        parts = line.split(",")
        if line.startswith("#") or parts == header or len(parts) != len(header):
            out.append(line)
            continue
        parts[header.index("x_mm")] = parts[header.index("y_mm")] = "0.000"
        parts[header.index("z_mm")] = f"{10.0 * k:.3f}"
        out.append(",".join(parts))
        k += 1
    path.write_text("\n".join(out) + "\n")


def entry_on_target(folder: Path, data: dict) -> None:
    for view in data["selections"].values():
        view["entry"] = list(view["target"])


def as_recorded(folder: Path, data: dict) -> None:
    """No change: the reference (must plan without a new flag)."""


#: kind -> mutation of (copied folder, its case.json as a dict); applied in place on the copy.
KINDS: dict[str, Callable[[Path, dict], None]] = {
    "as recorded": as_recorded,
    "orbital hints swapped": swap_orbital,
    "orbital+lateral hints swapped": swap_hints,
    "M1/M2 swapped (both views)": swap_markers("M1", "M2"),
    "M3/M4 swapped (both views)": swap_markers("M3", "M4"),
    "target images swapped": swap_target_images,
    "joint angles all zero": set_angles(lambda theta: [0.0] * 5),
    "theta2 = 720 deg": set_angles(lambda theta: theta[:1] + [720.0] + theta[2:]),
    "joint_step 5 deg": set_step(5.0),
    "joint_step 1e300 deg": set_step(1e300),
    "a level hidden (view 1)": hide_level,
    "collinear marker picks": collinear_marker_picks,
    "collinear marker file": collinear_marker_file,
    "entry = target": entry_on_target,
}


#: The kinds that change what the calibration is made from (the others reuse the case's own).
CALIBRATION_KINDS = ("as recorded", "orbital hints swapped", "orbital+lateral hints swapped", "a level hidden (view 1)")


def make_variant(source: Path, work: Path, kind: str) -> Path:
    """A copy of the case ``source`` under ``work`` with ``KINDS[kind]`` applied (the source
    untouched; a borrowed calibration's sibling folder is copied beside it)."""
    work.mkdir(parents=True, exist_ok=True)
    folder = work / source.name
    shutil.copytree(source, folder)
    data = json.loads((folder / "case.json").read_text())
    sibling = data.get("calibration_from")
    if sibling:
        shutil.copytree(source.parent / sibling, work / sibling)
    KINDS[kind](folder, data)
    (folder / "case.json").write_text(json.dumps(data))
    return folder


@dataclass(frozen=True)
class Outcome:
    """How a variant ended: ``status`` refused / flagged / unflagged / traceback; ``reason`` the
    refusal, the first reason or flag, or the exception; ``miss_mm`` the true target miss of the
    plan as set (NaN when refused); ``notes`` every reason and flag of the plan and of the
    calibration; ``angles_deg`` the plan's angles (empty when refused)."""

    status: str
    reason: str
    miss_mm: float
    notes: tuple[str, ...] = ()
    angles_deg: tuple[float, ...] = ()


def run_variant(folder: Path, calibration: CaseCalibration | None = None, snap: bool = True) -> Outcome:
    """Calibrate and plan a case as ``planner3d plan`` does, and judge it (module docstring).

    Args:
        folder: the variant's case folder.
        calibration: the calibration to plan with when the variant leaves the calibration's
            inputs as recorded (``CALIBRATION_KINDS`` do not); None calibrates the variant.
        snap: snap entry and target to the feature under them (the planner's default).
    """
    try:
        case = load_case(folder)
        calibration = calibration or calibrate_case(case)
        plan = plan_case(case, calibration, snap=snap)
    except PlannerError as exc:
        return Outcome("refused", str(exc), float("nan"))
    except Exception as exc:  # noqa: BLE001 - a traceback is what this bench counts
        return Outcome("traceback", f"{type(exc).__name__}: {exc}", float("nan"))
    truth = case.ground_truth
    line = set_needle_line(load_arm(case.arm_path()), truth.T_world_base, plan.joint_angles_display)
    miss = float(miss_distance(line, truth.target_world_mm))
    notes = list(plan.reasons) + list(plan.flags)
    angles = tuple(plan.joint_angles_deg.tolist())
    if plan.reachable and not notes:
        return Outcome("unflagged", "", miss, (), angles)
    return Outcome(
        "flagged", notes[0] if notes else "not reachable", miss, tuple(notes + list(calibration.report.reasons)), angles
    )


def run(quick: bool = False, case_path: str | None = None) -> int:
    cases = (
        [Path(case_path)]
        if case_path
        else [assets_dir() / "cases" / name for name in (QUICK_CASES if quick else CASES)]
    )
    results: dict[str, list[Outcome]] = {kind: [] for kind in KINDS}
    with tempfile.TemporaryDirectory(prefix="planner3d-degenerate-") as tmp:
        for i, source in enumerate(cases):
            recorded = calibrate_case(load_case(source))
            for j, kind in enumerate(KINDS):
                outcome = run_variant(
                    make_variant(source, Path(tmp) / f"{i}-{j}", kind), None if kind in CALIBRATION_KINDS else recorded
                )
                results[kind].append(outcome)
                print(f"  {source.name:18s} {kind:32s} {outcome.status:10s} {outcome.reason[:110]}", flush=True)
    print(
        f"\nDegenerate geometries on {len(cases)} case(s): per kind, refused / flagged / unflagged, "
        "and the largest true target miss of the plans made (mm)"
    )
    print(
        f"  {'kind':32s}{'refused':>9s}{'flagged':>9s}{'unflagged':>11s}{'traceback':>11s}"
        "   miss max: unflagged | flagged"
    )
    degenerate = wrong = tracebacks = 0
    for kind, outcomes in results.items():
        count = {s: sum(o.status == s for o in outcomes) for s in ("refused", "flagged", "unflagged", "traceback")}
        misses = [o.miss_mm for o in outcomes if o.status == "unflagged"]
        flagged = [o.miss_mm for o in outcomes if o.status == "flagged"]
        cell = (f"{max(misses):.2f}" if misses else "-") + " | " + (f"{max(flagged):.1f}" if flagged else "-")
        print(
            f"  {kind:32s}{count['refused']:9d}{count['flagged']:9d}{count['unflagged']:11d}"
            f"{count['traceback']:11d}   {cell}"
        )
        tracebacks += count["traceback"]
        if kind != "as recorded":
            degenerate += len(outcomes)
            wrong += sum(m > WRONG_MM for m in misses)
    reference = [o.miss_mm for o in results["as recorded"]]
    print(f"\n  reference (cases as recorded): true target miss {', '.join(f'{m:.2f}' for m in reference)} mm")
    print(
        f"  {degenerate} degenerate variants: {tracebacks} tracebacks, "
        f"{wrong} plans wrong by more than {WRONG_MM:g} mm without a flag (target 0)"
    )
    return 0
