"""``planner3d bench accuracy``: the thesis's Chapter 7 on the simulated theatre, end to end.

Every case runs the whole chain: rendered images, detection, calibration, the expert's recorded
picks (click noise), their refinement, triangulation, wrist registration, IK, and the simulated
surgeon setting the arm by its LCD (``bench.surgeon.set_arm``: the reading nearest the planner's
displayed angle, the true angle anywhere within that count). The needle line as set is then
taken from the ground truth (true base pose and forward kinematics of the true set angles) and
its miss measured at the true entry and target; success (thesis 7.2.1) = the line crosses both
washer planes within the washer's inner radius.

Printed:

1. Tables 7.1-7.5 (thesis Appendix D, min/mean/max/std) side by side with the thesis's own
   figures: the calibration and triangulation errors of the thesis's quality report and the
   insertion result, on the library's campaign (repeatability 1: three own calibrations;
   repeatability 2: one calibration, five positions; accuracy: one calibration, washers 7, 5, 4,
   3 mm) -- the bundled ``assets/cases`` when present, else the same campaign simulated afresh
   from the library's seed.
2. Over a batch of freshly seeded sessions: median and 95th-percentile target miss for 10-bit and
   12-bit read-out (the same images; only the read-out differs), entry/target snap off and on,
   the planner's default wrist registration and the plain rigid marker fit, and first-round
   success per washer size.
3. Joint quantisation: the planner's read-out-aware readings (``arm.readout_setting``) against
   each IK angle rounded alone, and a proposal (not what the planner does): setting each joint
   where its LCD flips between two counts (a sharp, findable angle, assumed to within a tenth of
   a count) at the best of the 4^5 nearest count edges.
4. The error budget: the same batch with one source switched off at a time (calibration: the
   true P and field of the calibration images; the local residual spline; click noise: true
   pixels as picks; detection: true blob centroids for spheres and markers; the distortion
   model: the thesis's radial model instead of ours; C-arm re-positioning: the target images
   re-rendered without it; joint quantisation: true read-out at imaging, joints set exactly),
   and all of them off; the read-out floor (all of them off but the LCD: read at imaging and set
   by it, as in theatre), which no vision can beat; plus the plan's own error terms
   (triangulated points, base pose).
5. Verification before insertion (``workflow.verify``) on a verify pair rendered after the
   surgeon set the arm: predicted against true miss, and the true miss after the second round.

``--family NAME`` draws the batch's sessions from that family of ``simulate.families`` (local
intensifier fields, off-axis re-positioning, image formation; the tables, which are the bundled
campaign of today's simulator, are then left out): the batch, the registrations and the error
budget of that family.
"""

from __future__ import annotations

import math
import os
import tempfile
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, fields, replace
from multiprocessing import get_context
from pathlib import Path
from typing import ClassVar

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription, load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_mapping import joint_step_deg, nearest_on_grid
from planner3d.arm.readout_setting import line_misses, needle_lines
from planner3d.bench.surgeon import set_arm, verify_shots, write_verify_case
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration, calibrate_view
from planner3d.geometry.camera import normalise_projection
from planner3d.geometry.markers import MARKER_IDS, MarkerSet
from planner3d.geometry.quality import QualityReport
from planner3d.geometry.transforms import invert_rigid, transform_points
from planner3d.io.case import RecordedCase, load_case, write_case
from planner3d.simulate.families import family_settings
from planner3d.simulate.intensifier import IntensifierField
from planner3d.simulate.library import GYRO_OFFSET_MM, LIBRARY_SEED, library_dir, library_plan, make_scene
from planner3d.simulate.scene import Phantom1
from planner3d.simulate.theatre import (
    Targeting,
    blob_centres_raw,
    calibration_shots,
    draw_session,
    make_case,
    stream,
    targeting,
)
from planner3d.targeting.miss import miss_distance, plane_crossing_offset, set_needle_line
from planner3d.workflow.calibrate import CaseCalibration, calibrate_case
from planner3d.workflow.case_plan import marker_candidates_of, marker_radius_px, refine_picks
from planner3d.workflow.plan import DEFAULT_REGISTRATION, REGISTRATIONS, Picks, Plan, plan_from_picks
from planner3d.workflow.verify import parse_verify, second_round_advice, verify_case

Array = npt.NDArray[np.float64]

#: The thesis's own figures (Appendix D, Tables D.1-D.5): (min, mean, max, std) of camera 1 and
#: camera 2 back-projection (px) and ground truth (mm) for the calibration, then camera 1,
#: camera 2 and combined back-projection (px) for the triangulation.
THESIS_TABLES = {
    "7.1": (
        (0.1, 1.2, 2.8, 0.6),
        (0.4, 1.5, 3.9, 0.9),
        (0.2, 0.9, 2.2, 0.6),
        (0.1, 1.2, 2.8, 0.6),
        (0.1, 1.4, 3.9, 1.0),
        (0.1, 1.3, 3.9, 0.8),
    ),
    "7.2": (
        (0.2, 1.2, 2.8, 0.7),
        (0.3, 1.9, 4.8, 1.0),
        (0.2, 1.1, 7.1, 1.2),
        (0.2, 1.2, 2.8, 0.7),
        (0.3, 1.2, 2.8, 0.6),
        (0.2, 1.2, 2.8, 0.7),
    ),
    "7.3": (
        (0.4, 1.2, 3.2, 0.7),
        (0.6, 2.8, 7.6, 1.7),
        (0.2, 1.0, 3.1, 0.7),
        (0.4, 1.2, 3.2, 0.7),
        (0.5, 1.6, 3.4, 0.8),
        (0.8, 1.4, 3.4, 0.8),
    ),
    "7.4": (
        (0.1, 1.7, 3.8, 0.9),
        (0.6, 1.9, 3.8, 0.8),
        (0.2, 1.0, 3.0, 0.7),
        (0.2, 1.7, 3.8, 0.9),
        (0.7, 1.8, 3.3, 0.7),
        (0.2, 1.7, 3.8, 0.8),
    ),
    "7.5": (
        (0.2, 1.7, 3.8, 0.9),
        (0.6, 1.9, 3.9, 0.8),
        (0.2, 1.0, 3.0, 0.7),
        (0.2, 1.7, 3.8, 0.9),
        (0.5, 1.8, 3.3, 0.7),
        (0.2, 1.7, 3.8, 0.8),
    ),
}
#: The thesis's insertion results (Tables 7.1-7.5 and the text of 7.2.2-7.2.3).
THESIS_INSERTIONS = {
    "rep1-run1": "successful",
    "rep1-run2": "successful",
    "rep1-run3": "successful",
    "rep2-pos1": "successful",
    **{f"rep2-pos{k}": "successful, 2 rounds" for k in range(2, 6)},
    "accuracy-7mm": "successful",
    "accuracy-5mm": "successful",
    "accuracy-4mm": "successful, 2 rounds",
    "accuracy-3mm": "unsuccessful after 2 rounds",
}
#: Which library cases make each table (Table 7.4: repeatability 2; Table 7.5: accuracy).
TABLE_CASES = {
    "7.1": ("repeatability 1, run 1", ("rep1-run1",)),
    "7.2": ("repeatability 1, run 2", ("rep1-run2",)),
    "7.3": ("repeatability 1, run 3", ("rep1-run3",)),
    "7.4": ("repeatability 2 (one calibration, five positions)", tuple(f"rep2-pos{k}" for k in range(1, 6))),
    "7.5": (
        "accuracy (one calibration, washers 7, 5, 4, 3 mm)",
        ("accuracy-7mm", "accuracy-5mm", "accuracy-4mm", "accuracy-3mm"),
    ),
}
QUICK_TABLE_CASES = ("rep1-run1",)
WASHERS_MM = (7.0, 5.0, 4.0, 3.0)
#: Issue 12's targets for the batch: read-out bits -> (median, p95) target miss, mm.
TARGETS_MM = {10: (0.6, 1.2), 12: (0.3, 0.6)}
#: The wrist registrations compared in the batch (snap off).
REGISTRATION_VARIANTS = REGISTRATIONS
BATCH_SEEDS = 16
QUICK_BATCH_SEEDS = 1
BATCH_SEED0 = 5000
#: The switches of the error budget (module docstring), in print order.
BUDGET = (
    ("all sources on", "base"),
    ("calibration off (true P and field at calibration)", "true_calibration"),
    ("click noise off (true pixels as picks)", "clicks"),
    ("detection off (true blob centroids)", "detection"),
    ("  of which: calibration spheres only", "detection_spheres"),
    ("  of which: wrist markers only", "detection_markers"),
    ("distortion: thesis radial model, not ours", "thesis_model"),
    ("local residual spline off (parametric model only)", "parametric"),
    ("  and the former fixed-weight registration", "before"),
    ("C-arm re-positioning off", "reposition"),
    ("joint quantisation off (read and set exactly)", "quantisation"),
    ("  of which: read exactly at imaging only", "quantisation_read"),
    ("surgeon aims at the exact angle, not the display", "aim_exact"),
    ("display: each IK angle rounded alone (not read-out-aware)", "rounded"),
    ("set at count edges (LCD flips; best 4^5 around IK)", "edge"),
    ("all of the above off", "all_off"),
    ("read-out floor: all of the above off but the LCD", "readout_floor"),
)


@dataclass(frozen=True)
class CaseTruth:
    """The ground truth one targeting is judged by (from the case's ``ground_truth``).

    Attributes:
        entry_mm, target_mm: (3,) true washer centres, world mm.
        washer_normal: (3,) the washers' axis.
        washer_inner_mm: the washers' inner diameter.
        T_world_base: (4, 4) the arm's true base pose.
        theta_imaging_deg: (5,) true joint angles at the target images.
        readout_zero_deg: (5,) the potentiometers' zero offsets (10-bit grid).
    """

    entry_mm: Array
    target_mm: Array
    washer_normal: Array
    washer_inner_mm: float
    T_world_base: Array
    theta_imaging_deg: Array
    readout_zero_deg: Array


def case_truth(case: RecordedCase) -> CaseTruth:
    """The truth of a simulated phantom-1 case (``io.case`` docstring, ``ground_truth``)."""
    truth = case.ground_truth
    scene = dict(truth.scene or {}) if truth is not None else {}
    if truth is None or truth.T_world_base is None or scene.get("kind") != "phantom1":
        raise PlannerError(
            f"{case.folder}: the accuracy benchmark needs a simulated phantom-1 case with its ground truth"
        )
    names = {f.name for f in fields(Phantom1)}
    phantom = Phantom1(
        **{k: tuple(v) if isinstance(v, list) else v for k, v in dict(scene["phantom"]).items() if k in names}
    )
    T_world_bed = np.asarray(scene["T_world_bed"], dtype=np.float64)
    return CaseTruth(
        np.asarray(truth.entry_world_mm),
        np.asarray(truth.target_world_mm),
        phantom.washer_normal_world(T_world_bed),
        phantom.washer_inner_mm,
        np.asarray(truth.T_world_base),
        np.asarray(truth.joint_angles_deg),
        np.asarray(scene["readout_zero_deg"], dtype=np.float64),
    )


@dataclass(frozen=True)
class Outcome:
    """One targeting judged by the truth (all mm).

    Attributes:
        case: the case's label.  variant: which switch / read-out / snap.
        washer_mm: inner diameter.  reachable, reasons: IK's verdict (the closest alternative is set if unreachable).
        miss_entry_mm, miss_target_mm: perpendicular miss of the set line at the true points.
        washer_offsets_mm: (2,) where the line crosses each washer's plane, from its centre.
        point_error_mm: (2,) |triangulated - true| entry, target.
        base_error_mm: (2,) |T_base_world estimate - truth| applied to the true entry and target:
            the error of the points in the base frame, which is what the arm sees.
    """

    case: str
    variant: str
    washer_mm: float
    reachable: bool
    reasons: tuple[str, ...]
    miss_entry_mm: float
    miss_target_mm: float
    washer_offsets_mm: tuple[float, float]
    point_error_mm: tuple[float, float]
    base_error_mm: tuple[float, float]

    @property
    def success(self) -> bool:
        """The set line passes both washers (judged on the angles set, even if IK flagged them unreachable)."""
        return max(self.washer_offsets_mm) < self.washer_mm / 2


@dataclass(frozen=True)
class Inputs:
    """What a plan is made from, ready for ``plan_from_picks``."""

    views: dict[str, ViewCalibration]
    picks: dict[str, Picks]
    theta_imaging_deg: Array
    lcd_grid_deg: Array | None = None  # a reading of the LCD when theta_imaging_deg is not one (``plan_from_picks``)


def judge(
    label: str,
    variant: str,
    inputs: Inputs,
    case: RecordedCase,
    truth: CaseTruth,
    markers: MarkerSet,
    arm: ArmDescription,
    adc_bits: int,
    rng: np.random.Generator,
    quantised: bool = True,
    aim_exact: bool = False,
    rounded: bool = False,
    edge: bool = False,
    registration: str | None = None,
) -> Outcome:
    """Plan from ``inputs``, let the surgeon set the arm, and measure the set line against the truth.

    ``registration``: the plan's wrist registration (None: the planner's default).
    """
    step = np.asarray(joint_step_deg(adc_bits))
    options = {} if registration is None else {"registration": registration}
    plan = plan_from_picks(
        inputs.views,
        inputs.picks,
        markers,
        inputs.theta_imaging_deg,
        case.gyro_offset_mm,
        step,
        arm,
        lcd_grid_deg=inputs.lcd_grid_deg,
        **options,
    )
    theta_set = surgeon_sets(plan, truth, adc_bits, rng, quantised, aim_exact, rounded, arm if edge else None)
    line = set_needle_line(arm, truth.T_world_base, theta_set)
    miss_entry, miss_target = miss_distance(line, np.array([truth.entry_mm, truth.target_mm]))
    offsets = tuple(plane_crossing_offset(line, c, truth.washer_normal) for c in (truth.entry_mm, truth.target_mm))
    T_bw_true = invert_rigid(truth.T_world_base)
    T_bw_plan = invert_rigid(plan.T_world_base)
    true_pts = np.array([truth.entry_mm, truth.target_mm])
    planned = np.array([plan.entry_world_mm, plan.target_world_mm])
    base_err = np.linalg.norm(transform_points(T_bw_plan, planned) - transform_points(T_bw_true, true_pts), axis=1)
    return Outcome(
        label,
        variant,
        truth.washer_inner_mm,
        plan.reachable,
        tuple(plan.reasons),
        float(miss_entry),
        float(miss_target),
        offsets,  # type: ignore[arg-type]
        tuple(np.linalg.norm(planned - true_pts, axis=1).tolist()),
        tuple(base_err.tolist()),
    )


def surgeon_sets(
    plan: Plan,
    truth: CaseTruth,
    adc_bits: int,
    rng: np.random.Generator,
    quantised: bool = True,
    aim_exact: bool = False,
    rounded: bool = False,
    edge: ArmDescription | None = None,
) -> Array:
    """The true angles (5,) after the surgeon set the arm to the plan by an ``adc_bits`` LCD (``surgeon.set_arm``).

    ``aim_exact``: aim at the exact IK angles instead of the display; ``rounded``: aim at each IK
    angle rounded alone (``plan.rounding``); ``edge`` (the arm): set each joint where its LCD flips
    between two counts (``best_count_edges``), to within ``EDGE_FLICKER_COUNTS``.
    """
    zero = zero_for_bits(truth.readout_zero_deg, adc_bits)
    step = np.asarray(joint_step_deg(adc_bits))
    if edge is not None:
        # set at the angle where the LCD flips between two counts, found to within the flicker band
        return (
            best_count_edges(plan, edge, zero, step) + rng.uniform(-EDGE_FLICKER_COUNTS, EDGE_FLICKER_COUNTS, 5) * step
        )
    if rounded:
        wanted = plan.rounding.theta_deg
    else:
        wanted = plan.joint_angles_deg if (aim_exact or not quantised) else plan.joint_angles_display
    return set_arm(wanted, zero, step, rng, quantised=quantised)


#: Half-width of the band where the LCD flickers between two counts, in counts (an assumption:
#: potentiometer and converter noise of about a tenth of a count).
EDGE_FLICKER_COUNTS = 0.1
#: (1024, 5): the four count edges nearest each joint's angle, in every combination.
_EDGES = np.stack(np.meshgrid(*[(-1.5, -0.5, 0.5, 1.5)] * 5, indexing="ij"), axis=-1).reshape(-1, 5)


def _closest_line(plan: Plan, arm: ArmDescription, candidates: Array) -> Array:
    """The candidate joint angles (5,) of ``candidates`` (K, 5) whose needle line passes closest
    (worst of entry and target) to the planned points in the plan's base frame."""
    points = transform_points(invert_rigid(plan.T_world_base), np.array([plan.entry_world_mm, plan.target_world_mm]))
    miss, _ = line_misses(*needle_lines(arm, candidates), points)
    return candidates[int(np.argmin(miss.max(axis=1)))]


def best_count_edges(plan: Plan, arm: ArmDescription, zero_deg: Array, step_deg: Array) -> Array:
    """The count edges (5,) (angles where the LCD flips, ``zero + (k + 1/2) step``) near the plan whose
    needle line passes closest to the planned points: a proposed way of setting (module docstring)."""
    return _closest_line(plan, arm, nearest_on_grid(plan.joint_angles_deg, zero_deg, step_deg) + _EDGES * step_deg)


def zero_for_bits(zero_10bit_deg: Array, adc_bits: int) -> Array:
    """The read-out zero offsets on an ``adc_bits`` grid: the same pots, drawn as ``draw_session`` does."""
    return np.asarray(zero_10bit_deg) * np.asarray(joint_step_deg(adc_bits)) / np.asarray(joint_step_deg(10))


def recorded_picks(
    case: RecordedCase, images: dict, candidates: dict, markers: MarkerSet, snap: bool, selections=None
) -> dict[str, Picks]:
    """The case's recorded (or the given) selections refined as ``plan_case`` does."""
    selections = selections if selections is not None else case.selections
    radius = marker_radius_px(case, markers)
    return {n: refine_picks(images[n], selections[n], markers, candidates[n], snap, radius) for n in images}


@dataclass(frozen=True)
class Loaded:
    """A case loaded once for many plans."""

    case: RecordedCase
    truth: CaseTruth
    images: dict
    candidates: dict
    markers: MarkerSet


def load_for_bench(case: RecordedCase) -> Loaded:
    markers = case.load_wrist_markers()
    images = {v.name: case.load_image(v.name, "target") for v in case.views}
    candidates = {n: marker_candidates_of(case, img, markers) for n, img in images.items()}
    return Loaded(case, case_truth(case), images, candidates, markers)


def table_outcomes(label: str, loaded: Loaded, calibration: CaseCalibration, arm: ArmDescription) -> list[Outcome]:
    """A library case as recorded (10-bit): snap off and on with the planner's default registration, and the rigid
    fit."""
    out = []
    theta = np.asarray(loaded.case.joint_angles_deg)
    bits = 12 if loaded.case.joint_step_deg[0] < 0.1 else 10
    for snap, registration in ((False, None), (True, None), (False, "rigid")):
        picks = recorded_picks(loaded.case, loaded.images, loaded.candidates, loaded.markers, snap)
        rng = stream(LIBRARY_SEED, 70, zlib.crc32(label.encode()) % 1000)
        variant = f"snap {'on' if snap else 'off'}" + (f" {registration}" if registration else "")
        out.append(
            judge(
                label,
                variant,
                Inputs(calibration.views, picks, theta),
                loaded.case,
                loaded.truth,
                loaded.markers,
                arm,
                bits,
                rng,
                registration=registration,
            )
        )
    return out


# ----------------------------------------------------------------------------------------------
# Work units (run in worker processes)


@dataclass(frozen=True)
class GroupResult:
    """One calibration and the targetings that use it."""

    names: tuple[str, ...]
    report: QualityReport
    outcomes: tuple[Outcome, ...]
    seconds: float
    verifications: tuple[VerifyOutcome, ...] = ()


@dataclass(frozen=True)
class VerifyOutcome:
    """The verify round of one targeting (10-bit, snap off): predicted vs true miss, and the second round (mm).

    Attributes:
        true_mm: (target, entry) true miss of the arm as set.
        predicted_mm: (target, entry) from the verify images at the planned points.
        repicked_mm: (target, entry) at the points re-picked in the verify images (clicks as made).
        repicked_snap_mm: the same with the re-picked points snapped to the washers.
        second_round_mm: (target, entry) true miss after setting the second round's angles.
        advised: whether the verification advised the second round (``workflow.verify.second_round_advice``).
    """

    true_mm: tuple[float, float]
    predicted_mm: tuple[float, float]
    repicked_mm: tuple[float, float]
    repicked_snap_mm: tuple[float, float]
    second_round_mm: tuple[float, float]
    advised: bool = False


def library_group(names: tuple[str, ...], folder: str | None, work: str) -> GroupResult:
    """Tables 7.1-7.5: the library cases ``names`` (one calibration), bundled in ``folder`` or simulated in ``work``."""
    start = time.perf_counter()
    arm = load_arm()
    if folder is not None:
        cases = [load_case(Path(folder) / n) for n in names]
    else:
        planned = {p.name: p for p in library_plan(LIBRARY_SEED)}
        first = planned[names[0]]
        session = draw_session(first.session_seed)
        shots = calibration_shots(session)
        cases = []
        for n in names:
            p = planned[n]
            scene = make_scene(p.kind, session, washer_mm=p.washer_mm, position_mm=p.position_mm)
            target = targeting(session, scene, p.index, GYRO_OFFSET_MM[p.kind])
            case, files = make_case(session, p.title, shots, target)
            cases.append(write_case(case, Path(work) / n, files))
    owner = next(c for c in cases if c.calibration_from is None)
    calibration = calibrate_case(owner)
    outcomes = []
    for n, case in zip(names, cases):
        outcomes += table_outcomes(n, load_for_bench(case), calibration, arm)
    return GroupResult(names, calibration.report, tuple(outcomes), time.perf_counter() - start)


def parametric_calibration(calibration: CaseCalibration) -> dict[str, ViewCalibration]:
    """The views calibrated from the same detections with the parametric model alone (no local spline)."""
    objects = calibration.object
    views = {}
    for name, result in calibration.results.items():
        found = result.match.found
        views[name] = calibrate_view(
            objects.centres_mm[found],
            result.centres_raw_px[found],
            result.circle.centre_px,
            radius_px=result.circle.radius_px,
            local_residual=False,
        )
    return views


def truth_calibration(case: RecordedCase, calibration: CaseCalibration) -> dict[str, ViewCalibration]:
    """The views calibrated from the true sphere blob centroids instead of the detections."""
    objects = calibration.object
    views = {}
    for name, result in calibration.results.items():
        centres = np.asarray(case.ground_truth.views[name].sphere_blob_centres_px)
        views[name] = calibrate_view(
            objects.centres_mm, centres, result.circle.centre_px, radius_px=result.circle.radius_px
        )
    return views


@dataclass(frozen=True)
class TrueField:
    """The simulator's true field of a calibration image as a ``DistortionModel`` (an oracle for the budget)."""

    field: IntensifierField

    name: ClassVar[str] = "simulator_truth"
    direction: ClassVar[str] = "corrected_to_raw"

    def to_raw(self, corrected_px) -> Array:
        return self.field.distort(np.asarray(corrected_px, dtype=np.float64))

    def to_corrected(self, raw_px) -> Array:
        return self.field.undistort(np.asarray(raw_px, dtype=np.float64))


def exact_calibration(case: RecordedCase) -> dict[str, ViewCalibration]:
    """The views as the simulator made their calibration images: true P, true field (no calibration error)."""
    views = {}
    for name, truth in case.ground_truth.views.items():
        field = IntensifierField.from_json(dict(truth.calibration_distortion))
        views[name] = ViewCalibration(
            normalise_projection(np.asarray(truth.calibration_P)), TrueField(field), np.zeros((1, 2)), "truth"
        )
    return views


def true_marker_picks(
    target: Targeting, markers: MarkerSet, arm: ArmDescription, entry_target: dict
) -> dict[str, Picks]:
    """Picks with the markers at their true blob centroids and entry/target as given (view -> (2, 2))."""
    T_world_wrist = target.T_world_base @ forward_kinematics(arm, target.theta_true_deg)
    world = transform_points(T_world_wrist, markers.centres_mm)
    out = {}
    for name, shot in target.shots.items():
        blobs = dict(zip(markers.ids, blob_centres_raw(shot.exposure, world, markers.diameters_mm)))
        out[name] = Picks({m: blobs[m] for m in MARKER_IDS}, entry_target[name][0], entry_target[name][1])
    return out


def seed_run(seed: int, washer_mm: float, work: str, full: bool = True, family: str = "today") -> GroupResult:
    """One fresh session: a calibration and one targeting, every read-out, snap and budget variant.

    ``full=False`` (``--quick``) leaves out what needs more rendering: the re-positioning switch
    (and so "all off") and the verify round. ``family``: the theatre (``simulate.families``).
    """
    start = time.perf_counter()
    arm = load_arm()
    session = draw_session(seed, family_settings(family))
    shots = calibration_shots(session)
    scene = make_scene("phantom1", session, washer_mm=washer_mm)
    target = targeting(session, scene, 0, GYRO_OFFSET_MM["phantom1"])
    case, files = make_case(session, f"batch seed {seed}, {washer_mm:g} mm", shots, target)
    case = write_case(case, Path(work) / f"seed{seed}", files)
    calibration = calibrate_case(case)
    loaded = load_for_bench(case)
    truth, markers = loaded.truth, loaded.markers
    theta_true = truth.theta_imaging_deg
    label = f"seed {seed}"
    outcomes = []

    def reading(bits: int, theta: Array | None = None) -> Array:
        theta = theta_true if theta is None else theta
        return nearest_on_grid(theta, zero_for_bits(truth.readout_zero_deg, bits), joint_step_deg(bits))

    def run(variant: str, inputs_of_bits, bits: int, **options) -> None:
        rng = stream(seed, 71, bits)
        outcomes.append(
            judge(label, f"{variant} {bits}", inputs_of_bits(bits), case, truth, markers, arm, bits, rng, **options)
        )

    picks = {snap: recorded_picks(case, loaded.images, loaded.candidates, markers, snap) for snap in (False, True)}
    for bits in (10, 12):
        for registration in REGISTRATION_VARIANTS:
            run(
                f"registration {registration}",
                lambda b: Inputs(calibration.views, picks[False], reading(b)),
                bits,
                registration=registration,
            )
        for snap in (False, True):
            run(
                f"snap {'on' if snap else 'off'}",
                lambda b, s=snap: Inputs(calibration.views, picks[s], reading(b)),
                bits,
            )
            run(
                f"rigid snap {'on' if snap else 'off'}",
                lambda b, s=snap: Inputs(calibration.views, picks[s], reading(b)),
                bits,
                registration="rigid",
            )
    # error budget (snap off)
    gt = case.ground_truth.views
    true_points = {n: (np.asarray(gt[n].entry_px), np.asarray(gt[n].target_px)) for n in loaded.images}
    clicked = {n: (picks[False][n].entry, picks[False][n].target) for n in loaded.images}
    true_selection = {
        n: replace(case.selections[n], entry=tuple(true_points[n][0]), target=tuple(true_points[n][1]))
        for n in loaded.images
    }
    picks_true_px = recorded_picks(case, loaded.images, loaded.candidates, markers, False, true_selection)
    views_truth = truth_calibration(case, calibration)
    views_exact = exact_calibration(case)
    views_parametric = parametric_calibration(calibration)
    picks_true_blobs = true_marker_picks(target, markers, arm, clicked)
    thesis = calibrate_case(case, model="thesis_radial")
    for bits in (10, 12):
        run("base", lambda b: Inputs(calibration.views, picks[False], reading(b)), bits)
        run("clicks", lambda b: Inputs(calibration.views, picks_true_px, reading(b)), bits)
        run("detection", lambda b: Inputs(views_truth, picks_true_blobs, reading(b)), bits)
        run("detection_spheres", lambda b: Inputs(views_truth, picks[False], reading(b)), bits)
        run("detection_markers", lambda b: Inputs(calibration.views, picks_true_blobs, reading(b)), bits)
        run("true_calibration", lambda b: Inputs(views_exact, picks[False], reading(b)), bits)
        run("parametric", lambda b: Inputs(views_parametric, picks[False], reading(b)), bits)
        run("before", lambda b: Inputs(views_parametric, picks[False], reading(b)), bits, registration="refined-fixed")
        run("quantisation_read", lambda b: Inputs(calibration.views, picks[False], theta_true, reading(b)), bits)
        run("thesis_model", lambda b: Inputs(thesis.views, picks[False], reading(b)), bits)
        run("quantisation", lambda b: Inputs(calibration.views, picks[False], theta_true), bits, quantised=False)
        run("aim_exact", lambda b: Inputs(calibration.views, picks[False], reading(b)), bits, aim_exact=True)
        run("rounded", lambda b: Inputs(calibration.views, picks[False], reading(b)), bits, rounded=True)
        run("edge", lambda b: Inputs(calibration.views, picks[False], reading(b)), bits, edge=True)
    if not full:
        return GroupResult((label,), calibration.report, tuple(outcomes), time.perf_counter() - start)
    # the same targeting without C-arm re-positioning (TheatreSettings switch; same random streams)
    still = replace(
        session,
        settings=replace(
            session.settings,
            reposition_orbital_sd_deg=0.0,
            reposition_mm=0.0,
            reposition_angulation_sd_deg=0.0,  # with no turn the off-axis offset moves nothing (same draws)
            local_drift_rms_px=0.0,
        ),
    )
    target_still = targeting(still, scene, 0, GYRO_OFFSET_MM["phantom1"])
    case_still, files_still = make_case(still, f"batch seed {seed}, no re-positioning", shots, target_still)
    case_still = write_case(case_still, Path(work) / f"seed{seed}-still", files_still)
    loaded_still = load_for_bench(case_still)
    picks_still = recorded_picks(case_still, loaded_still.images, loaded_still.candidates, markers, False)
    still_theta = loaded_still.truth.theta_imaging_deg  # its arm pose may differ: drawn for other poses
    gt_still = case_still.ground_truth.views
    still_true = {n: (np.asarray(gt_still[n].entry_px), np.asarray(gt_still[n].target_px)) for n in loaded.images}
    picks_all_off = true_marker_picks(target_still, markers, arm, still_true)
    for bits in (10, 12):
        rng = stream(seed, 71, bits)
        outcomes.append(
            judge(
                label,
                f"reposition {bits}",
                Inputs(calibration.views, picks_still, reading(bits, still_theta)),
                case_still,
                loaded_still.truth,
                markers,
                arm,
                bits,
                rng,
            )
        )
        rng = stream(seed, 71, bits)
        outcomes.append(
            judge(
                label,
                f"all_off {bits}",
                Inputs(views_truth, picks_all_off, still_theta),
                case_still,
                loaded_still.truth,
                markers,
                arm,
                bits,
                rng,
                quantised=False,
            )
        )
        # perfect vision, but read at imaging and set by the LCD: what the read-out alone leaves
        rng = stream(seed, 71, bits)
        outcomes.append(
            judge(
                label,
                f"readout_floor {bits}",
                Inputs(views_truth, picks_all_off, reading(bits, still_theta)),
                case_still,
                loaded_still.truth,
                markers,
                arm,
                bits,
                rng,
            )
        )
    verification = verify_round(
        seed,
        session,
        target,
        case,
        calibration,
        Inputs(calibration.views, picks[False], reading(10)),
        truth,
        markers,
        arm,
        work,
    )
    return GroupResult((label,), calibration.report, tuple(outcomes), time.perf_counter() - start, (verification,))


def verify_round(
    seed: int,
    session,
    target: Targeting,
    case: RecordedCase,
    calibration: CaseCalibration,
    inputs: Inputs,
    truth: CaseTruth,
    markers: MarkerSet,
    arm: ArmDescription,
    work: str,
) -> VerifyOutcome:
    """Set the arm to the plan (10-bit), take the verify pair, verify, and set the second round too."""
    step = np.asarray(joint_step_deg(10))
    plan = plan_from_picks(
        inputs.views, inputs.picks, markers, inputs.theta_imaging_deg, case.gyro_offset_mm, step, arm
    )
    theta_set = surgeon_sets(plan, truth, 10, stream(seed, 71, 10))
    shots, selections = verify_shots(session, target, theta_set)
    zero = zero_for_bits(truth.readout_zero_deg, 10)
    verify = write_verify_case(
        case, Path(work) / f"seed{seed}-verify", shots, selections, nearest_on_grid(theta_set, zero, step), theta_set
    )
    block = parse_verify(verify)
    result = verify_case(verify, calibration, plan, snap=False, block=block)
    snapped = verify_case(verify, calibration, plan, snap=True, block=block)
    points = np.array([truth.target_mm, truth.entry_mm])
    true = miss_distance(set_needle_line(arm, truth.T_world_base, theta_set), points)
    second = surgeon_sets(result.second_round, truth, 10, stream(seed, 72, 10))
    second_miss = miss_distance(set_needle_line(arm, truth.T_world_base, second), points)
    return VerifyOutcome(
        tuple(true.tolist()),
        (result.miss_target_mm, result.miss_entry_mm),
        (result.miss_target_repicked_mm, result.miss_entry_repicked_mm),
        (snapped.miss_target_repicked_mm, snapped.miss_entry_repicked_mm),
        tuple(second_miss.tolist()),
        second_round_advice(result)[0],
    )


# ----------------------------------------------------------------------------------------------
# Printing


def _stats_cell(ours: float, thesis: float) -> str:
    return f"{ours:6.3f} |{thesis:4.1f}"


def print_table(key: str, title: str, group: GroupResult | None) -> None:
    print(f"\nTable {key}: {title}   (ours | thesis Table D.{key[-1]})")
    if group is None:
        print("  not run (--quick or --family)")
        return
    r = group.report
    n1, n2 = list(r.backprojection_px)
    rows = (
        ("calibration  cam 1 back-projection px", r.backprojection_px[n1]),
        ("calibration  cam 2 back-projection px", r.backprojection_px[n2]),
        ("calibration  ground truth mm", r.ground_truth_mm),
        ("triangulation cam 1 back-projection px", r.triangulation_px[n1]),
        ("triangulation cam 2 back-projection px", r.triangulation_px[n2]),
        ("triangulation combined px", r.triangulation_px["combined"]),
    )
    print(f"  {'':40s}{'min':>13s}{'mean':>13s}{'max':>13s}{'std':>13s}")
    for (name, stats), thesis in zip(rows, THESIS_TABLES[key]):
        cells = [_stats_cell(getattr(stats, k), t) for k, t in zip(("min", "mean", "max", "std"), thesis)]
        print(f"  {name:40s}" + " ".join(cells))
    print("  insertion (first targeting; miss at target / entry mm; washer offsets mm)      thesis")
    for name in group.names:
        for o in (o for o in group.outcomes if o.case == name):
            verdict = ("success" if o.success else "FAIL") + ("" if o.reachable else "*")
            print(
                f"    {name:14s}{o.washer_mm:4.0f} mm  {o.variant:15s} {verdict:8s} "
                f"{o.miss_target_mm:5.2f} / {o.miss_entry_mm:5.2f}"
                f"   ({o.washer_offsets_mm[0]:.2f}, {o.washer_offsets_mm[1]:.2f})      "
                f"{THESIS_INSERTIONS.get(name, '')}"
            )
            if not o.reachable:
                print(
                    f"      * IK flagged the plan unreachable (the closest alternative was set): {'; '.join(o.reasons)}"
                )


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def print_batch(outcomes: list[Outcome], n_seeds: int) -> None:
    print(
        f"\nTarget miss over {n_seeds} fresh session(s), first targeting (mm)      targets (issue 12): median / p95 "
        f"<= {TARGETS_MM[10][0]} / {TARGETS_MM[10][1]} (10-bit), <= {TARGETS_MM[12][0]} / {TARGETS_MM[12][1]} (12-bit)"
    )
    print(
        f"  {'read-out':9s}{'snap (registration)':15s}{'median':>8s}{'p95':>8s}{'max':>8s}{'entry med':>11s}   success "
        "by washer (n ok / n)"
    )
    for bits in (10, 12):
        for snap, prefix in (
            ("off", "snap off"),
            ("on", "snap on"),
            ("off (rigid)", "rigid snap off"),
            ("on (rigid)", "rigid snap on"),
        ):
            rows = [o for o in outcomes if o.variant == f"{prefix} {bits}"]
            t = [o.miss_target_mm for o in rows]
            e = [o.miss_entry_mm for o in rows]
            by = "  ".join(
                f"{w:g} mm {sum(o.success for o in rows if o.washer_mm == w)}/{sum(o.washer_mm == w for o in rows)}"
                for w in WASHERS_MM
                if any(o.washer_mm == w for o in rows)
            )
            flagged = sum(not o.reachable for o in rows)
            print(
                f"  {bits:2d}-bit   {snap:15s}{_pct(t, 50):8.3f}{_pct(t, 95):8.3f}{max(t, default=math.nan):8.3f}"
                f"{_pct(e, 50):11.3f}   {by}" + (f"   (IK flagged {flagged} unreachable)" if flagged else "")
            )


def print_registrations(outcomes: list[Outcome], n_seeds: int) -> None:
    print(
        f"\nWrist registration variants, snap off, {n_seeds} session(s): target miss (mm)   (default "
        f"{DEFAULT_REGISTRATION!r})"
    )
    print(
        f"  {'registration':16s}{'10-bit med':>11s}{'p95':>7s}{'12-bit med':>12s}{'p95':>7s}   10-bit success by washer"
    )
    for registration in REGISTRATION_VARIANTS:
        cells, by = [], ""
        for bits in (10, 12):
            rows = [o for o in outcomes if o.variant == f"registration {registration} {bits}"]
            t = [o.miss_target_mm for o in rows]
            cells.append(f"{_pct(t, 50):11.3f}{_pct(t, 95):7.3f}")
            if bits == 10:
                by = "  ".join(
                    f"{w:g} mm {sum(o.success for o in rows if o.washer_mm == w)}/{sum(o.washer_mm == w for o in rows)}"
                    for w in WASHERS_MM
                    if any(o.washer_mm == w for o in rows)
                )
        print(f"  {registration:16s}{cells[0]} {cells[1]}   {by}")


def print_budget(outcomes: list[Outcome], n_seeds: int) -> None:
    print(f"\nError budget: target miss (mm) with one source off at a time, snap off, {n_seeds} session(s)")
    print(
        f"  {'':50s}{'10-bit med':>11s}{'p95':>7s}{'12-bit med':>12s}{'p95':>7s}   "
        f"{'gain 10/12 (median of per-case drop)':s}"
    )
    base = {bits: {o.case: o.miss_target_mm for o in outcomes if o.variant == f"base {bits}"} for bits in (10, 12)}
    for title, key in BUDGET:
        cells, gains = [], []
        if not any(o.variant == f"{key} 10" for o in outcomes):
            print(f"  {title:50s}   not run (--quick)")
            continue
        for bits in (10, 12):
            rows = [o for o in outcomes if o.variant == f"{key} {bits}"]
            t = [o.miss_target_mm for o in rows]
            cells.append(f"{_pct(t, 50):11.3f}{_pct(t, 95):7.3f}")
            gains.append(_pct([base[bits][o.case] - o.miss_target_mm for o in rows if o.case in base[bits]], 50))
        print(f"  {title:50s}{cells[0]}{' ' + cells[1]}   {gains[0]:+.3f} / {gains[1]:+.3f}")
    rows = [o for o in outcomes if o.variant == "base 10"]
    if rows:
        pe = np.array([o.point_error_mm for o in rows])
        be = np.array([o.base_error_mm for o in rows])
        print(
            "  plan error terms (median, all sources on): triangulated entry/target vs truth "
            f"{np.median(pe[:, 0]):.2f} / {np.median(pe[:, 1]):.2f} mm; the same in the base frame (after "
            f"registration) {np.median(be[:, 0]):.2f} / {np.median(be[:, 1]):.2f} mm"
        )


def print_verify(verifications: list[VerifyOutcome]) -> None:
    if not verifications:
        print("\nVerification before insertion: not run (--quick)")
        return
    true = np.array([v.true_mm for v in verifications])
    pred = np.array([v.predicted_mm for v in verifications])
    rep = np.array([v.repicked_mm for v in verifications])
    rep_snap = np.array([v.repicked_snap_mm for v in verifications])
    second = np.array([v.second_round_mm for v in verifications])
    print(
        f"\nVerification before insertion ({len(verifications)} session(s), 10-bit, snap off): |predicted - true| "
        "miss, mm"
    )
    print(f"  {'':44s}{'target med':>11s}{'max':>7s}{'entry med':>11s}{'max':>7s}")
    for title, values in (
        ("at the planned points", pred),
        ("at the points re-picked in the verify pair", rep),
        ("the same, re-picked points snapped", rep_snap),
    ):
        d = np.abs(values - true)
        print(
            f"  {title:44s}{np.median(d[:, 0]):11.3f}{d[:, 0].max():7.3f}{np.median(d[:, 1]):11.3f}{d[:, 1].max():7.3f}"
        )
    print(
        f"  true miss at the target: first round median {np.median(true[:, 0]):.3f} (max {true[:, 0].max():.3f}), "
        f"after the second round (plan re-run on the verify pair) median {np.median(second[:, 0]):.3f} (max "
        f"{second[:, 0].max():.3f})"
    )
    advised = np.array([v.advised for v in verifications])
    chosen = np.where(advised, second[:, 0], true[:, 0])
    print(
        f"  the second round only where the verification advised it ({advised.sum()} of {len(advised)}): median "
        f"{np.median(chosen):.3f} (max {chosen.max():.3f})"
    )


def _workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))


def run(
    quick: bool = False, case_path: str | None = None, sessions: int | None = None, family: str | None = None
) -> int:
    """Print the tables (module docstring). ``case_path``: a folder of library cases (default: bundled);
    ``sessions``: how many fresh sessions in the batch (default 16, 1 with ``quick``); ``family``:
    the batch's theatre (``simulate.families``; the tables are then left out)."""
    start = time.perf_counter()
    family_settings(family or "today")  # an unknown family fails before any work
    load_start = os.getloadavg()[0]
    folder = Path(case_path) if case_path else library_dir()
    table_keys = [k for k in TABLE_CASES if family is None and (not quick or TABLE_CASES[k][1][0] in QUICK_TABLE_CASES)]
    groups = [TABLE_CASES[k][1] for k in table_keys]
    bundled = all((folder / n / "case.json").is_file() for g in groups for n in g)
    n_seeds = sessions or (QUICK_BATCH_SEEDS if quick else BATCH_SEEDS)
    seeds = [(BATCH_SEED0 + k, WASHERS_MM[k % len(WASHERS_MM)]) for k in range(n_seeds)]
    with tempfile.TemporaryDirectory(prefix="planner3d-accuracy-") as work:
        with ProcessPoolExecutor(_workers(), mp_context=get_context("spawn")) as pool:
            seed_jobs = [pool.submit(seed_run, s, w, work, not quick, family or "today") for s, w in seeds]
            group_jobs = [pool.submit(library_group, g, str(folder) if bundled else None, work) for g in groups]
            tables = dict(zip(table_keys, (j.result() for j in group_jobs)))
            batch = [j.result() for j in seed_jobs]
    source = (
        f"bundled cases in {folder}"
        if bundled
        else f"the library's campaign simulated afresh (seed {LIBRARY_SEED}; no bundled cases in {folder})"
    )
    print(f"Accuracy on the simulated theatre (thesis Chapter 7): tables from {source}")
    print(
        f"Batch family: {family or 'today'} (simulate.families); load average {load_start:.1f} at the start, "
        f"{os.getloadavg()[0]:.1f} at the end, on {os.cpu_count()} cores"
    )
    print(
        "Success = the set needle line crosses both washer planes within the inner radius (thin needle); angles set by "
        "the LCD (10-bit unless said)."
    )
    print(
        f"Registration: the planner's default ({DEFAULT_REGISTRATION!r}) unless a row says 'rigid' (the plain marker "
        "fit)."
    )
    for key, (title, _) in TABLE_CASES.items():
        print_table(key, title, tables.get(key))
    outcomes = [o for g in batch for o in g.outcomes]
    print_batch(outcomes, len(batch))
    print_registrations(outcomes, len(batch))
    print_budget(outcomes, len(batch))
    print_verify([v for g in batch for v in g.verifications])
    print(
        f"\n({time.perf_counter() - start:.0f} s wall, {_workers()} worker(s); per session "
        f"{np.median([g.seconds for g in batch]):.0f} s)"
    )
    return 0
