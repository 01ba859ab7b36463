"""Scenes by name, one simulated case on demand, and the bundled library of the thesis's test campaign.

The library (``assets/cases``, thesis Chapter 7) is made by ``build_library`` from one seed, so it
can be re-made bit for bit (``planner3d cases --rebuild``):

- repeatability 1 (7.2.2): three full calibrate-and-target runs, 8 mm washers, the phantom
  unchanged on the bed (each run re-places the calibration object, so the world frame moves);
- repeatability 2 (7.2.2): one calibration, five phantom positions, four on the border of the
  calibrated volume (cases 2-5 take the calibration of case 1 through ``calibration_from``);
- accuracy (7.2.3): one calibration, washers of 7, 5, 4 and 3 mm;
- phantom 2 (7.2.4): one calibration, calyces 1 (vertical), 2 (45°), 3 (horizontal);
- the porcine-like kidney (7.3).

Each case has its ground truth and the expert's selections; each has a ``-trainee`` sibling
without selections, which takes its calibration images from the expert's case.

One case (``VERIFIED_CASE``, and so its trainee copy) also carries a verification pair
(``workflow.verify``'s ``verify`` block): the surgeon set the arm by its LCD to the pose through
the true entry and target (``simulate.verify_pair.set_arm``) and took a new stereo pair; the arm's
true angles as set are the block's ground truth. A trainee's verification measures the same arm as
set against the trainee's own planned points.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from planner3d.arm.readout_mapping import joint_step_deg, nearest_on_grid
from planner3d.errors import PlannerError
from planner3d.io.case import CASE_FILE, RecordedCase, load_case, load_case_json, trainee_copy, write_case
from planner3d.paths import assets_dir
from planner3d.simulate.placements import with_second_placement
from planner3d.simulate.scene import Phantom1, Phantom2, PorcineKidney, centred_on_wrist
from planner3d.simulate.theatre import (
    Session,
    Targeting,
    TheatreSettings,
    calibration_shots,
    draw_session,
    make_case,
    stream,
    targeting,
)
from planner3d.simulate.verify_pair import SET_STREAM, VERIFY_IMAGES, set_arm, verify_shots

SCENES = ("calibration", "phantom1", "phantom2", "porcine")
#: Gyro-centre distance before the entry: 40 mm over the washers, more where an abdomen is in the way.
GYRO_OFFSET_MM = {"phantom1": 40.0, "phantom2": 110.0, "porcine": 110.0}
LIBRARY_SEED = 2026
TRAINEE_SUFFIX = "-trainee"
#: The library's case with a verification pair (self-calibrated: its trainee copy borrows the calibration).
VERIFIED_CASE = "rep1-run3"


def library_dir() -> Path:
    """``assets/cases`` of the repository."""
    return assets_dir() / "cases"


def make_scene(
    kind: str,
    session: Session,
    *,
    washer_mm: float = 8.0,
    calyx: int = 1,
    position_mm: tuple[float, float] = (0.0, 0.0),
    shape_seed: int = 7,
):
    """A scene by name, placed on the bed at ``position_mm`` (x, y in the bed frame).

    Phantom 1's washer midpoint goes there; phantom 2 and the kidney are placed so that the
    target and the gyro-centre straddle it (``centred_on_wrist``).
    """
    if kind == "phantom1":
        return Phantom1(washer_inner_mm=washer_mm, centre_bed_mm=(position_mm[0], position_mm[1], -80.0), yaw_deg=20.0)
    if kind == "phantom2":
        if calyx not in (1, 2, 3):
            raise PlannerError(f"phantom 2 has calyces 1, 2 and 3, not {calyx}")
        scene = Phantom2(calyx=calyx, yaw_deg=10.0)
    elif kind == "porcine":
        scene = PorcineKidney(shape_seed=shape_seed, yaw_deg=-15.0)
    else:
        raise PlannerError(f"unknown scene {kind!r} (expected one of {', '.join(SCENES)})")
    return centred_on_wrist(scene, session.T_world_bed, GYRO_OFFSET_MM[kind], position_mm)


def simulate_case(
    folder: str | Path,
    kind: str,
    seed: int,
    *,
    washer_mm: float = 8.0,
    calyx: int = 1,
    position_mm: tuple[float, float] = (0.0, 0.0),
    settings: TheatreSettings | None = None,
    with_selections: bool = True,
    overwrite: bool = False,
    second_placement: bool = False,
) -> RecordedCase:
    """Simulate one calibrate-and-target session and write it as a case folder.

    Args:
        folder: the case folder to create.
        kind: one of ``SCENES`` ("calibration" makes a calibration-only case).
        seed: the session's seed (same seed, same case, bit for bit).
        washer_mm: phantom 1's washer inner diameter, mm.
        calyx: phantom 2's target calyx (1 vertical, 2 at 45°, 3 horizontal).
        position_mm: where the phantom lies on the bed (x, y), mm.
        settings: the theatre's spreads (default ``TheatreSettings()``).
        with_selections: record the expert's picks.
        overwrite: replace an existing folder.
        second_placement: add a second calibration image per view, the object moved on the bed
            (``simulate.placements``, issue 21.3).

    Returns:
        the case as written.
    """
    if kind not in SCENES:
        raise PlannerError(f"unknown scene {kind!r} (expected one of {', '.join(SCENES)})")
    session = draw_session(seed, settings)
    calibration = calibration_shots(session)
    target = None
    title = f"simulated calibration, seed {seed}"
    if kind != "calibration":
        scene = make_scene(kind, session, washer_mm=washer_mm, calyx=calyx, position_mm=position_mm)
        target = targeting(session, scene, 0, GYRO_OFFSET_MM[kind])
        title = f"simulated {_scene_title(scene)}, seed {seed}"
    case, files = make_case(session, title, calibration, target, with_selections=with_selections)
    if second_placement:
        case, files = with_second_placement(session, case, files)
    return write_case(case, folder, files, overwrite=overwrite)


def _scene_title(scene) -> str:
    if isinstance(scene, Phantom1):
        x, y, _ = scene.centre_bed_mm
        return f"phantom 1, {scene.washer_inner_mm:g} mm washers at ({x:.0f}, {y:.0f}) mm"
    if isinstance(scene, Phantom2):
        return f"phantom 2, calyx {scene.calyx} ({['vertical', '45 degrees', 'horizontal'][scene.calyx - 1]})"
    return "porcine-like kidney in the foam abdomen"


@dataclass(frozen=True)
class PlannedCase:
    """One case of the library: its folder name, title and how to make it."""

    name: str
    title: str
    session_seed: int
    kind: str
    washer_mm: float = 8.0
    calyx: int = 1
    position_mm: tuple[float, float] = (0.0, 0.0)
    calibration_from: str | None = None
    index: int = 0


def library_plan(seed: int = LIBRARY_SEED) -> tuple[PlannedCase, ...]:
    """The cases of the bundled library, calibration owners before the cases that borrow from them."""
    plan = []
    for run in range(1, 4):
        plan.append(
            PlannedCase(
                f"rep1-run{run}",
                f"repeatability 1, run {run}: phantom 1, 8 mm washers, own calibration",
                seed + run,
                "phantom1",
            )
        )
    border = [(0.0, 0.0), (75.0, 0.0), (0.0, 75.0), (-75.0, 0.0), (0.0, -75.0)]
    for k, xy in enumerate(border, 1):
        where = (
            "centre of the calibrated volume"
            if k == 1
            else f"border of the calibrated volume ({xy[0]:.0f}, {xy[1]:.0f}) mm"
        )
        plan.append(
            PlannedCase(
                f"rep2-pos{k}",
                f"repeatability 2, position {k}: phantom 1, 8 mm washers, {where}",
                seed + 10,
                "phantom1",
                position_mm=xy,
                calibration_from=None if k == 1 else "rep2-pos1",
                index=k - 1,
            )
        )
    for k, washer in enumerate((7.0, 5.0, 4.0, 3.0)):
        plan.append(
            PlannedCase(
                f"accuracy-{washer:g}mm",
                f"accuracy: phantom 1, {washer:g} mm washers, one calibration",
                seed + 20,
                "phantom1",
                washer_mm=washer,
                calibration_from=None if k == 0 else "accuracy-7mm",
                index=k,
            )
        )
    for calyx in (1, 2, 3):
        plan.append(
            PlannedCase(
                f"phantom2-calyx{calyx}",
                f"phantom 2: calyx {calyx} ({['vertical', '45 degrees', 'horizontal'][calyx - 1]})",
                seed + 30,
                "phantom2",
                calyx=calyx,
                calibration_from=None if calyx == 1 else "phantom2-calyx1",
                index=calyx - 1,
            )
        )
    plan.append(
        PlannedCase(
            "porcine-kidney",
            "porcine-like kidney with contrast-filled calyces in the foam abdomen",
            seed + 40,
            "porcine",
        )
    )
    return tuple(plan)


def build_library(
    folder: str | Path | None = None,
    seed: int = LIBRARY_SEED,
    overwrite: bool = False,
    progress: Callable[[str], None] = lambda _: None,
    only: Collection[str] | None = None,
) -> list[Path]:
    """Make the bundled library (module docstring) in ``folder`` (default ``assets/cases``).

    ``only``: make just these cases (and their trainee copies; each needs its calibration's owner
    made too, or already in ``folder``); None: all.

    Returns:
        the case folders written (experts' and trainees'), in order.
    """
    folder = Path(folder) if folder is not None else library_dir()
    sessions: dict[int, Session] = {}
    calibrations: dict[int, dict] = {}
    written = []
    for planned in library_plan(seed):
        if planned.session_seed not in sessions:
            sessions[planned.session_seed] = draw_session(planned.session_seed)
        session = sessions[planned.session_seed]
        own = planned.calibration_from is None
        if own:
            calibrations[planned.session_seed] = calibration_shots(session)
        scene = make_scene(
            planned.kind, session, washer_mm=planned.washer_mm, calyx=planned.calyx, position_mm=planned.position_mm
        )
        if only is not None and planned.name not in only:
            continue
        target = targeting(session, scene, planned.index, GYRO_OFFSET_MM[planned.kind])
        case, files = make_case(
            session,
            planned.title,
            calibrations[planned.session_seed],
            target,
            calibration_from=planned.calibration_from,
        )
        if planned.name == VERIFIED_CASE:
            block, images = verify_block(session, target)
            case = replace(case, extra={**case.extra, "verify": block})
            files = {**files, **images}
        written.append(write_case(case, folder / planned.name, files, overwrite=overwrite).folder)
        trainee = trainee_copy(folder / planned.name, folder / (planned.name + TRAINEE_SUFFIX), overwrite=overwrite)
        written.append(trainee.folder)
        progress(f"{planned.name}: written with its trainee copy")
    return written


def verify_block(session: Session, target: Targeting) -> tuple[dict, dict]:
    """The ``verify`` block (``workflow.verify``'s format) and its images for one targeting.

    The surgeon sets the arm by its LCD to the pose through the true entry and target
    (``theta_plan_deg``); the LCD reading at the verify images is the nearest grid value.

    Returns:
        (the block as written in ``case.json``, file name -> image (H, W)).
    """
    step = np.asarray(joint_step_deg(session.settings.adc_bits))
    zero = session.readout_zero_deg
    theta_set = set_arm(target.theta_plan_deg, zero, step, stream(session.seed, SET_STREAM, 0))
    shots, selections = verify_shots(session, target, theta_set)
    block = {
        "views": {name: {"target_image": VERIFY_IMAGES[name]} for name in shots},
        "joint_angles_deg": [round(float(v), 4) for v in nearest_on_grid(theta_set, zero, step)],
        "selections": {
            name: {
                "wrist_markers": {k: list(v) for k, v in s.wrist_markers.items()},
                "entry": list(s.entry),
                "target": list(s.target),
            }
            for name, s in selections.items()
        },
        "ground_truth": {"joint_angles_deg": [float(v) for v in theta_set]},
    }
    return block, {VERIFY_IMAGES[name]: shot.image for name, shot in shots.items()}


@dataclass(frozen=True)
class CaseSummary:
    """One line of ``planner3d cases``."""

    name: str
    title: str
    scene: str
    has_selections: bool
    has_ground_truth: bool
    calibration_from: str | None

    def to_json(self) -> dict:
        return {
            "name": self.name,
            "title": self.title,
            "scene": self.scene,
            "has_selections": self.has_selections,
            "has_ground_truth": self.has_ground_truth,
            "calibration_from": self.calibration_from,
        }


def list_cases(folder: str | Path | None = None, validate: bool = False) -> list[CaseSummary]:
    """The cases in a folder of cases (default: the bundled library), sorted by name.

    Args:
        folder: a folder whose sub-folders are cases.
        validate: load each case fully (every file and image checked) instead of reading its JSON.
    """
    folder = Path(folder) if folder is not None else library_dir()
    if not folder.is_dir():
        raise PlannerError(f"{folder}: no such folder of cases")
    out = []
    for sub in sorted(p for p in folder.iterdir() if (p / CASE_FILE).is_file()):
        if validate:
            load_case(sub)
        data = load_case_json(sub)
        truth = data.get("ground_truth") or {}
        scene = (truth.get("scene") or {}).get("kind", "unknown") if isinstance(truth, dict) else "unknown"
        if not truth and _precalibrated(data):
            scene = "real" if (data.get("source") or {}).get("kind") == "real" else "pre-calibrated"
        out.append(
            CaseSummary(
                sub.name,
                str(data.get("title", "")),
                scene,
                bool(data.get("selections")),
                bool(truth),
                data.get("calibration_from"),
            )
        )
    return out


def _precalibrated(data: dict) -> bool:
    """True for a case.json whose views all carry another tool's calibration file (spec: pre-calibrated views)."""
    views = data.get("views")
    return isinstance(views, list) and bool(views) and all(isinstance(v, dict) and v.get("calibration") for v in views)
