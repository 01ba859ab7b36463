"""Plan the needle from a case's target images (thesis Chapter 5, Section 6.2).

``plan_case`` is what ``planner3d plan`` prints and what the viewer re-runs after every pick:

1. Picks (raw pixels, both views): the four wrist markers, the entry and the target. Each is
   refined from the image first (``detection.snap``): markers to their blob centres, entry and
   target to the washer ring or calyx under them (switchable).
2. Triangulation of all six points in the calibration's world frame.
3. Wrist registration -> T_world_wrist: by default the marker file fitted to the markers of both
   target images while the second view's re-positioning error (thesis 7.4.1) is estimated with
   it (``targeting.view_refinement``, beyond the thesis: on 12 fresh simulated sessions it takes
   the median target miss from 1.18 to 0.72 mm at 10-bit read-out and from 0.77 to 0.15 mm at
   12-bit, against the plain rigid fit); or the plain rigid fit to the triangulated markers; or the thesis's l1/l2
   construction (5.2.2).
4. World -> base through the wrist (eqs. 5.1, 5.3) with the joint angles read at imaging.
5. The needle along entry -> target, the gyro-centre ``gyro_offset_mm`` before the entry, IK
   (5.3.1), the insertion depth from the gyro-centre to the target.
6. The set-up on the LCD grid (``arm.readout_setting``, beyond the thesis): the readings, and
   the gyro-centre offset within ``gyro_offset_range_mm`` of the requested one, whose needle line
   at the counts' centres passes closest to entry and target -- not each angle rounded alone.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS, ArmDescription, load_arm
from planner3d.arm.inverse_kinematics import IKSolution, inverse_kinematics
from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.arm.readout_setting import GYRO_OFFSET_RANGE_MM, ReadoutSetting, readout_aware_setting, rounded_setting
from planner3d.arm.readout_spread import ReadoutSpread, readout_spread
from planner3d.detection.pick_consistency import pick_image_problems
from planner3d.detection.snap import SnapResult, snap_entry_target, snap_pick
from planner3d.detection.viewing_circle import find_viewing_circle
from planner3d.detection.wrist_markers import (
    MarkerLabelling,
    label_wrist_markers,
    marker_candidates,
    measure_clicked_marker,
    snap_to_candidate,
)
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.epipolar import epipolar_lines, fundamental_from_projections, point_line_distance
from planner3d.geometry.markers import MARKER_IDS, MarkerSet, wrist_marker_centres
from planner3d.geometry.stereo import PICK_SIGMA_PX, triangulate_raw, triangulation_covariance_raw
from planner3d.geometry.transforms import invert_rigid, rigid_fit, transform_points
from planner3d.io.case import CASE_FILE, RecordedCase, ViewSelection
from planner3d.targeting.pick_uncertainty import PredictedMiss, predicted_pick_miss
from planner3d.targeting.plausibility import (
    base_pose_problems,
    imaging_readout_problems,
    resolve_labelling,
    unread_angle_problems,
)
from planner3d.targeting.registration import (
    T_base_world,
    line_intersection_2d,
    marker_tilt_deg,
    thesis_wrist_frame,
)
from planner3d.targeting.view_refinement import WEIGHTINGS, refine_target_views
from planner3d.workflow.calibrate import CaseCalibration, expected_radius_px

Array = npt.NDArray[np.float64]

REGISTRATIONS = (*WEIGHTINGS, "rigid", "thesis")
#: The wrist registration of every plan unless told otherwise: of the variants compared by
#: ``bench accuracy`` the best at 12 bit and in the 10-bit tail (``targeting.view_refinement``).
DEFAULT_REGISTRATION = "refined-fixed"
#: Quality limits: a flag is raised beyond them.
MARKER_REPROJECTION_LIMIT_PX = 1.5
#: the C-arm is re-positioned between calibration and targeting (thesis 7.4.1): a few px are normal
EPIPOLAR_LIMIT_PX = 6.0
MIN_ENTRY_TARGET_MM = 5.0


@dataclass(frozen=True, eq=False)
class Picks:
    """The refined picks of one view: marker id -> (2,), entry (2,), target (2,), raw px, and the snaps."""

    wrist_markers: dict[str, Array]
    entry: Array
    target: Array
    snaps: dict[str, SnapResult] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Plan:
    """The five angles to set, and everything they were made from.

    Attributes:
        joint_angles_deg: shape (5,), θ1…θ5 from IK (the closest alternative if unreachable), exact.
        joint_angles_display: shape (5,), the LCD readings to set: ``setting.theta_deg``.
        reachable, reasons: IK's verdict and why not.
        requested_gyro_centre_base_mm, requested_needle_direction_base: the gyro-centre
            ``gyro_offset_mm`` before the entry and the entry -> target direction, base frame.
        requested_insertion_depth_mm: that gyro-centre to the target, mm.
        setting: the arm as set by its LCD (``arm.readout_setting``): the read-out-aware choice of
            readings and gyro-centre offset, with the needle line it gives and its predicted miss.
        rounding: the same for each IK angle rounded to its nearest reading (for comparison).
        readout_spread: the miss the LCD's resolution alone leaves (``arm.readout_spread``: imaging
            readings and set readings each anywhere within their count), at the planned points.
        entry_world_mm, target_world_mm: triangulated entry and target, world mm.
        markers_world_mm: marker id -> (3,), triangulated markers, world mm.
        T_world_wrist, T_world_base: (4, 4) registration results.
        registration_rms_mm: RMS residual of the rigid fit of the marker file to the triangulated
            markers, mm (re-positioning of the C-arm inflates it; see ``marker_reprojection_px``).
        marker_reprojection_px: RMS distance of the registered markers from their picks, both
            views, raw px: the check of the marker picks.
        epipolar_px: point name -> distance of the view-2 pick from the view-1 pick's epipolar line, px.
        covariance_mm2: "entry" / "target" -> (3, 3) for ``PICK_SIGMA_PX``.
        flags: quality warnings, one sentence each.
        picks: view name -> the refined picks used.
        ik: the IK solution record.
    """

    joint_angles_deg: Array
    joint_angles_display: Array
    reachable: bool
    reasons: tuple[str, ...]
    requested_gyro_centre_base_mm: Array
    requested_needle_direction_base: Array
    requested_insertion_depth_mm: float
    entry_world_mm: Array
    target_world_mm: Array
    markers_world_mm: dict[str, Array]
    T_world_wrist: Array
    T_world_base: Array
    registration_rms_mm: float
    marker_reprojection_px: float
    epipolar_px: dict[str, float]
    covariance_mm2: dict[str, Array]
    flags: tuple[str, ...]
    picks: dict[str, Picks]
    ik: IKSolution
    setting: ReadoutSetting
    rounding: ReadoutSetting
    readout_spread: ReadoutSpread
    predicted_miss: PredictedMiss | None = None  # the picks' uncertainty (targeting.pick_uncertainty)

    @property
    def gyro_centre_base_mm(self) -> Array:
        """(3,) the gyro-centre of the arm set to the readings (``setting``), base frame, mm."""
        return self.setting.gyro_centre_mm

    @property
    def needle_direction_base(self) -> Array:
        """(3,) the unit direction the tip advances along, as set (``setting``), base frame."""
        return self.setting.needle_direction

    @property
    def insertion_depth_mm(self) -> float:
        """Gyro-centre to the target along the needle as set (``setting``), mm."""
        return self.setting.insertion_depth_mm

    def to_dict(self) -> dict:
        """The JSON object of ``planner3d plan --json`` (assets/spec/recorded-case.md).

        ``joint_angles_deg``, ``gyro_centre_base_mm``, ``needle_direction_base`` and
        ``insertion_depth_mm`` describe the set-up chosen on the LCD grid exactly (``setting``);
        ``joint_angles_ik_deg`` and ``requested`` the exact request it approximates.
        """
        return {
            "joint_angles_deg": self.setting.theta_deg.tolist(),
            "reachable": self.reachable,
            "reasons": list(self.reasons),
            "gyro_centre_base_mm": self.gyro_centre_base_mm.tolist(),
            "needle_direction_base": self.needle_direction_base.tolist(),
            "insertion_depth_mm": self.insertion_depth_mm,
            "joint_angles_display_deg": self.joint_angles_display.tolist(),
            "joint_angles_ik_deg": self.joint_angles_deg.tolist(),
            "requested": {
                "gyro_centre_base_mm": self.requested_gyro_centre_base_mm.tolist(),
                "needle_direction_base": self.requested_needle_direction_base.tolist(),
                "insertion_depth_mm": self.requested_insertion_depth_mm,
            },
            "readout_setting": {
                "gyro_offset_mm": self.setting.gyro_offset_mm,
                "predicted_miss_mm": {"entry": self.setting.entry_miss_mm, "target": self.setting.target_miss_mm},
                "rounding_miss_mm": {"entry": self.rounding.entry_miss_mm, "target": self.rounding.target_miss_mm},
                "readout_spread_mm": self.readout_spread.to_dict(),
            },
            "entry_world_mm": self.entry_world_mm.tolist(),
            "target_world_mm": self.target_world_mm.tolist(),
            "T_world_base": self.T_world_base.tolist(),
            "registration_rms_mm": self.registration_rms_mm,
            "marker_reprojection_px": self.marker_reprojection_px,
            "epipolar_px": self.epipolar_px,
            "flags": list(self.flags),
            "predicted_miss": None if self.predicted_miss is None else self.predicted_miss.to_dict(),
            "picks": {
                name: {
                    "wrist_markers": {k: v.tolist() for k, v in p.wrist_markers.items()},
                    "entry": p.entry.tolist(),
                    "target": p.target.tolist(),
                    "snaps": {
                        k: {"feature": s.feature, "moved_px": s.moved_px, "reason": s.reason}
                        for k, s in p.snaps.items()
                    },
                }
                for name, p in self.picks.items()
            },
        }


def marker_candidates_of(
    case: RecordedCase, image: np.ndarray, markers: MarkerSet, source: str = "target image"
) -> Array:
    """Sub-pixel centres (K, 2) of every blob of the wrist markers' size in a target image."""
    circle = find_viewing_circle(image, source)
    return marker_candidates(image, circle, expected_radius_px(case, float(np.median(markers.diameters_mm))))


def label_markers_of(
    case: RecordedCase,
    views: dict[str, ViewCalibration],
    images: dict[str, np.ndarray],
    candidates: dict[str, Array],
    markers: MarkerSet,
) -> MarkerLabelling:
    """M1-M4 labelled in both target images (``label_wrist_markers``), with the case's images (to
    recover a marker the detector missed) and its arm at the imaging angles (to tell the marker
    file's near-symmetric labellings apart)."""
    theta = case.joint_angles_deg
    T_base_wrist = forward_kinematics(load_arm(case.arm_path()), np.asarray(theta)) if theta is not None else None
    radius = expected_radius_px(case, float(np.median(markers.diameters_mm)))
    return label_wrist_markers(
        candidates, views, markers, images=images, radius_range_px=radius, T_base_wrist=T_base_wrist
    )


def refine_picks(
    image: np.ndarray,
    selection: ViewSelection,
    markers: MarkerSet,
    candidates: Array,
    snap: bool,
    radius_range_px: tuple[float, float] | None = None,
) -> Picks:
    """Refine a view's picks from the image (thesis 6.2, improved).

    Marker clicks take the sub-pixel centre of the marker candidate within 5 px (the thesis's
    rule); a click with none is measured where it is by the model fit when the markers' imaged
    radius range is given (``feature_snap``), else it stays as clicked and is reported; entry and
    target snap to the feature under them if ``snap``.
    """
    missing = [m for m in markers.ids if m not in selection.wrist_markers]
    if missing or selection.entry is None or selection.target is None:
        absent = missing + [k for k in ("entry", "target") if getattr(selection, k) is None]
        raise PlannerError(f"picks missing: {', '.join(absent)}")
    snaps, wrist = {}, {}
    for marker_id in markers.ids:
        snaps[marker_id] = feature_snap(
            image, candidates, marker_id, selection.wrist_markers[marker_id], radius_range_px
        )
        wrist[marker_id] = np.array(snaps[marker_id].point_px)
    points = {name: np.asarray(getattr(selection, name), dtype=np.float64) for name in ("entry", "target")}
    if snap:  # the two snapped together: they never merge into one ring
        snaps["entry"], snaps["target"] = snap_entry_target(image, points["entry"], points["target"])
        points = {name: np.array(snaps[name].point_px) for name in ("entry", "target")}
    return Picks(wrist, points["entry"], points["target"], snaps)


def feature_snap(
    image: np.ndarray,
    candidates: Array,
    kind: str,
    click_px: npt.ArrayLike,
    radius_range_px: tuple[float, float] | None = None,
) -> SnapResult:
    """The feature snap of one pick, the planner's policy (thesis 6.2, improved): a wrist-marker
    click takes the marker candidate within 5 px (``candidates`` (K, 2)), or with
    ``radius_range_px`` (the markers' imaged radius range) and none there, the marker the detector
    missed measured within 5 px (``measure_clicked_marker``); an entry or target click the washer
    ring or calyx blob under it (``snap_pick``). ``feature == "none"``: nothing found, the click
    stands. The viewer's feature snap is this function."""
    click = np.asarray(click_px, dtype=np.float64).reshape(2)
    if kind in ("entry", "target"):
        return snap_pick(image, click, "auto")
    centre = snap_to_candidate(candidates, click)
    if centre is None and radius_range_px is not None:
        centre = measure_clicked_marker(image, candidates, click, radius_range_px)
    point = click if centre is None else centre
    return SnapResult(
        tuple(point), tuple(click), "none" if centre is None else "marker", float(np.linalg.norm(point - click))
    )


def plan_case(
    case: RecordedCase,
    calibration: CaseCalibration,
    selections: dict[str, ViewSelection] | None = None,
    joint_angles_deg: npt.ArrayLike | None = None,
    snap: bool = True,
    registration: str = DEFAULT_REGISTRATION,
    images: dict[str, np.ndarray] | None = None,
    arm: ArmDescription | None = None,
) -> Plan:
    """The five joint angles for a case (module docstring).

    Args:
        case: the case (target images, marker file, gyro offset, read-out step, arm).
        calibration: its calibrated views.
        selections: view name -> picks; None = the case's recorded selections.
        joint_angles_deg: (5,) θ1…θ5 at imaging; None = the case's.
        snap: refine entry and target to the image feature under them.
        registration: a weighting of ``targeting.view_refinement.WEIGHTINGS`` (the marker file
            fitted while the second target view's re-positioning is estimated; default
            ``DEFAULT_REGISTRATION``), ``"rigid"`` (the
            rigid fit of the marker file to the triangulated markers) or ``"thesis"`` (5.2.2).
        images: view name -> target image (already loaded), else read from the case.
        arm: the arm description; None = the case's (or the bundled prototype).

    Raises:
        PlannerError: missing picks, joint angles or gyro offset; an unknown registration.
    """
    check_registration(registration)
    selections = selections if selections is not None else (case.selections or {})
    names = list(calibration.views)
    where = str(case.folder / CASE_FILE) if case.folder is not None else f"case {case.title!r}"
    absent = [n for n in names if n not in selections]
    if absent:
        raise PlannerError(f"{where}: field 'selections': no picks for view(s) {', '.join(absent)}")
    theta = joint_angles_deg if joint_angles_deg is not None else case.joint_angles_deg
    if theta is None or np.shape(theta) != (N_JOINTS,):
        raise PlannerError(
            f"{where}: field 'joint_angles_deg': the joint angles read at imaging ({N_JOINTS} values) are needed"
        )
    if case.gyro_offset_mm is None:
        raise PlannerError(f"{where}: field 'gyro_offset_mm' is needed to place the gyro-centre before the entry")
    arm = arm or load_arm(case.arm_path())
    markers = case.load_wrist_markers()
    for n in names:
        lacking = [m for m in markers.ids if m not in selections[n].wrist_markers]
        lacking += [k for k in ("entry", "target") if getattr(selections[n], k) is None]
        if lacking:
            raise PlannerError(f"{where}: field 'selections.{n}': picks missing: {', '.join(lacking)}")
    images = images or {n: case.load_image(n, "target") for n in names}
    candidates = {n: marker_candidates_of(case, images[n], markers, str(case.image_path(n, "target"))) for n in names}
    radius = expected_radius_px(case, float(np.median(markers.diameters_mm)))
    picks = {n: refine_picks(images[n], selections[n], markers, candidates[n], snap, radius) for n in names}
    clicks = {n: selections[n].wrist_markers for n in names}
    return checked_plan(
        case, calibration, picks, clicks, candidates, np.asarray(theta, dtype=np.float64), arm, markers, registration
    )


def checked_plan(
    case: RecordedCase,
    calibration: CaseCalibration,
    picks: dict[str, Picks],
    marker_clicks: dict[str, dict[str, npt.ArrayLike]],
    candidates: dict[str, Array],
    theta_imaging_deg: Array,
    arm: ArmDescription,
    markers: MarkerSet,
    registration: str = DEFAULT_REGISTRATION,
) -> Plan:
    """``plan_from_picks`` with the case's read-out set-up, flagged by the checks that need the case:
    the calibration's verdict and whether the picks belong to these images
    (``detection.pick_consistency``). ``planner3d plan`` and the viewer both plan through it.

    Args:
        picks: view name -> the refined picks (their ``snaps``, where known, feed the checks).
        marker_clicks: view name -> marker id -> (2,) the marker clicks as made, raw px.
        candidates: view name -> (K, 2) the marker blobs of that view's target image.
        theta_imaging_deg: (5,) the joint angles read at imaging.
    """
    offset_range = GYRO_OFFSET_RANGE_MM if case.gyro_offset_range_mm is None else case.gyro_offset_range_mm
    views = calibration.views
    plan = plan_from_picks(
        views,
        picks,
        markers,
        theta_imaging_deg,
        case.gyro_offset_mm,
        np.asarray(case.joint_step_deg),
        arm,
        registration,
        offset_range,
    )
    rejected = (
        [] if calibration.accepted else ["the calibration was rejected: " + "; ".join(calibration.report.reasons)]
    )
    snaps = {n: picks[n].snaps for n in picks if picks[n].snaps}
    predicted = predicted_pick_miss(
        views,
        picks,
        MARKER_IDS,
        wrist_marker_centres(markers),
        plan.readout_spread,
        case.extra.get("target_radius_mm"),
        registration,
    )
    plan = replace(plan, predicted_miss=predicted)
    problems = rejected + pick_image_problems(marker_clicks, candidates, snaps, views, markers)
    return flagged(plan, problems, [predicted.flag] if predicted.flag else [])


def check_registration(registration: str) -> None:
    """PlannerError unless ``registration`` is one of ``REGISTRATIONS``."""
    if registration not in REGISTRATIONS:
        raise PlannerError(f"unknown registration {registration!r} (expected one of {', '.join(REGISTRATIONS)})")


def plan_from_picks(
    views: dict[str, ViewCalibration],
    picks: dict[str, Picks],
    markers: MarkerSet,
    theta_imaging_deg: Array,
    gyro_offset_mm: float,
    joint_step_deg: Array,
    arm: ArmDescription,
    registration: str = DEFAULT_REGISTRATION,
    gyro_offset_range_mm: float = GYRO_OFFSET_RANGE_MM,
    lcd_grid_deg: npt.ArrayLike | None = None,
) -> Plan:
    """Steps 2-6 of the module docstring on already refined picks, with the arm's plausibility
    checks (``targeting.plausibility``: read-out refused, marker labels resolved, base checked).

    ``lcd_grid_deg``: (5,) any reading of the LCD, which fixes its grid's shift; None (as in
    theatre) = the imaging angles, read off it. (An error budget that knows the true imaging
    angles passes them as ``theta_imaging_deg`` and the LCD's reading here.)

    Raises:
        PlannerError: an unknown ``registration`` (``REGISTRATIONS``); imaging angles or read-out
            steps the arm cannot have.
        ConvergenceError: the refined registration's fit did not converge.
    """
    check_registration(registration)
    refused = imaging_readout_problems(theta_imaging_deg, joint_step_deg, arm, readout_range_deg(arm))
    if refused:
        raise PlannerError("; ".join(refused))
    (n1, v1), (n2, v2) = views.items()
    labels = list(MARKER_IDS) + ["entry", "target"]
    x1 = np.array([picks[n1].wrist_markers[m] for m in MARKER_IDS] + [picks[n1].entry, picks[n1].target])
    x2 = np.array([picks[n2].wrist_markers[m] for m in MARKER_IDS] + [picks[n2].entry, picks[n2].target])
    X = triangulate_raw(v1, v2, x1, x2)
    model = wrist_marker_centres(markers)
    order, label_notes, label_problems = resolve_labelling(model, X[:4], theta_imaging_deg, arm, MARKER_IDS)
    x1[:4], x2[:4], X[:4] = x1[:4][list(order)], x2[:4][list(order)], X[:4][list(order)]
    markers_world = X[:4]
    entry, target = X[4], X[5]
    F = fundamental_from_projections(v1.P, v2.P)
    lines = epipolar_lines(F, v1.distortion.to_corrected(x1))
    epipolar = dict(zip(labels, np.abs(point_line_distance(lines, v2.distortion.to_corrected(x2))).tolist()))
    T_world_wrist, rms = rigid_fit(model, markers_world)  # its residual is the quality check of the marker picks
    if registration in WEIGHTINGS:
        refined = refine_target_views(v1, v2, model, x1[:4], x2[:4], x1[4:], x2[4:], X[4:], markers_world, registration)
        T_world_wrist, (entry, target) = refined.T_world_wrist, refined.points_world_mm
        marker_px = refined.marker_rms_px
    else:  # "rigid" keeps the plain fit
        if registration == "thesis":
            T_world_wrist = thesis_registration(v1, v2, x1[:4], x2[:4], markers_world, markers)
        marker_px = marker_reprojection_rms(v1, v2, transform_points(T_world_wrist, model), x1[:4], x2[:4])
    T_base_wrist = forward_kinematics(arm, theta_imaging_deg)
    T_bw = T_base_world(T_world_wrist, T_base_wrist)
    T_world_base = invert_rigid(T_bw)
    entry_base, target_base = transform_points(T_bw, np.array([entry, target]))
    axis = target_base - entry_base
    length = float(np.linalg.norm(axis))
    if length == 0:
        raise PlannerError("entry and target triangulate to the same point: pick two distinct points")
    direction = axis / length
    gyro = entry_base - gyro_offset_mm * direction
    ik = inverse_kinematics(arm, gyro, direction)
    # the LCD's readings lie on a grid shifted by each potentiometer's zero (thesis 7.4.4); the
    # imaging-time angles were read off it, so they fix the shift (plain multiples of the step
    # would put the surgeon up to a whole count off)
    grid = theta_imaging_deg if lcd_grid_deg is None else np.asarray(lcd_grid_deg, dtype=np.float64)
    rounding = rounded_setting(arm, ik.theta_deg, grid, joint_step_deg, entry_base, target_base)
    setting = None
    if ik.reachable:
        setting = readout_aware_setting(
            arm, entry_base, target_base, gyro_offset_mm, grid, joint_step_deg, gyro_offset_range_mm
        )
    setting = setting or rounding
    covariance = triangulation_covariance_raw(v1, v2, X[4:], PICK_SIGMA_PX)
    flags = quality_flags(marker_px, epipolar, length)
    flags += tuple(sorted({f"{name}: {s.reason}" for name, p in picks.items() for s in p.snaps.values() if s.reason}))
    problems = (
        unread_angle_problems(theta_imaging_deg)
        + base_pose_problems(T_world_base, target, arm)
        + label_problems
        + entry_target_problems(length)
    )
    return flagged(
        Plan(
            joint_angles_deg=ik.theta_deg,
            joint_angles_display=setting.theta_deg,
            reachable=ik.reachable,
            reasons=ik.reasons,
            requested_gyro_centre_base_mm=gyro,
            requested_needle_direction_base=direction,
            requested_insertion_depth_mm=float(np.linalg.norm(target_base - gyro)),
            entry_world_mm=entry,
            target_world_mm=target,
            markers_world_mm=dict(zip(MARKER_IDS, markers_world)),
            T_world_wrist=T_world_wrist,
            T_world_base=T_world_base,
            registration_rms_mm=float(rms),
            marker_reprojection_px=float(marker_px),
            epipolar_px=epipolar,
            covariance_mm2={"entry": covariance[0], "target": covariance[1]},
            flags=flags,
            picks=picks,
            ik=ik,
            setting=setting,
            rounding=rounding,
            readout_spread=readout_spread(
                arm, theta_imaging_deg, setting.theta_deg, joint_step_deg, entry_base, target_base
            ),
        ),
        problems,
        label_notes,
    )


def flagged(plan: Plan, problems: list[str], notes: list[str] = ()) -> Plan:
    """The plan with plausibility problems (not reachable, each a reason and a flag) and notes of
    corrections made (a reason and a flag each, the verdict unchanged)."""
    extra = tuple(problems) + tuple(notes)
    if not extra:
        return plan
    return replace(
        plan,
        reachable=plan.reachable and not problems,
        reasons=plan.reasons + extra,
        flags=plan.flags + tuple(e for e in extra if e not in plan.flags),
    )


def readout_range_deg(arm: ArmDescription) -> Array | None:
    """(5,) the electrical travel of the arm's potentiometers, from its description's ``readout``
    section; None when it has none."""
    try:
        return load_readout_mapping(arm.source).range_deg if arm.source else None
    except PlannerError:
        return None


def thesis_registration(
    v1: ViewCalibration, v2: ViewCalibration, m1: Array, m2: Array, markers_world: Array, markers: MarkerSet
) -> Array:
    """The thesis's wrist frame (5.2.2): gyro-centre from the marker lines' intersection in each
    (corrected) image, triangulated; axes from l1, l2 and the tilt (derived from the marker file)."""
    gyro_px = []
    for view, m in ((v1, m1), (v2, m2)):
        c = view.distortion.to_corrected(m)  # rows M1, M2, M3, M4
        gyro_px.append(view.distortion.to_raw(line_intersection_2d(c[[2, 3]], c[[1, 0]])[None])[0])
    gyro_world = triangulate_raw(v1, v2, gyro_px[0][None], gyro_px[1][None])[0]
    return thesis_wrist_frame(markers_world, gyro_world, tilt_deg=marker_tilt_deg(markers))


def marker_reprojection_rms(
    v1: ViewCalibration, v2: ViewCalibration, markers_world: Array, m1_raw: Array, m2_raw: Array
) -> float:
    """RMS distance (px) of registered marker centres (4, 3) from their picks in both views."""
    r = np.concatenate([v1.project_raw(markers_world) - m1_raw, v2.project_raw(markers_world) - m2_raw])
    return float(np.sqrt(np.mean(np.sum(r**2, axis=1))))


def quality_flags(
    marker_reprojection_px: float, epipolar_px: dict[str, float], entry_target_mm: float
) -> tuple[str, ...]:
    """Warnings a surgeon should see before setting the arm."""
    flags = []
    if marker_reprojection_px > MARKER_REPROJECTION_LIMIT_PX:
        flags.append(
            f"the wrist markers' picks are {marker_reprojection_px:.1f} px (RMS) from where the registered wrist puts them: "
            "check the marker picks"
        )
    for name, distance in epipolar_px.items():
        if distance > EPIPOLAR_LIMIT_PX:
            flags.append(
                f"{name}: the two picks are {distance:.1f} px off each other's epipolar line: they may not be the same point"
            )
    return tuple(flags + entry_target_problems(entry_target_mm))


def entry_target_problems(entry_target_mm: float) -> list[str]:
    """Entry and target too close to give the needle a direction (a flag, and the plan not reachable)."""
    if entry_target_mm < MIN_ENTRY_TARGET_MM:
        return [f"entry and target are only {entry_target_mm:.1f} mm apart: the needle direction is poorly determined"]
    return []
