"""Plan the needle from refined picks of both target images (thesis Chapter 5, Section 6.2).

The targeting pipeline (``workflow.targeting``) makes the plan here (``checked_plan``) from the
picks it refined; ``workflow.case_plan.plan_case`` runs the pipeline on a case's recorded picks
(what ``planner3d plan`` prints). The steps:

1. Picks (raw pixels, both views): the four wrist markers, the entry and the target. Each is
   refined from the image first (``detection.snap``): markers to their blob centres, entry and
   target to the washer ring or calyx under them (switchable).
2. Triangulation of all six points in the calibration's world frame.
3. Wrist registration -> T_world_wrist: by default the marker file fitted to the markers of both
   target images while the second view's re-positioning error (thesis 7.4.1) is estimated with
   it (``targeting.view_refinement``, beyond the thesis: ``bench accuracy`` prints its target miss
   next to the plain rigid fit's); or the plain rigid fit to the triangulated markers; or the thesis's l1/l2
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

from planner3d.arm.description import ArmDescription
from planner3d.arm.inverse_kinematics import IKSolution, inverse_kinematics
from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.arm.readout_setting import GYRO_OFFSET_RANGE_MM, ReadoutSetting, readout_aware_setting, rounded_setting
from planner3d.arm.readout_spread import ReadoutSpread, readout_spread
from planner3d.detection.pick_consistency import pick_image_problems
from planner3d.detection.snap import SnapResult
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.epipolar import epipolar_lines, fundamental_from_projections, point_line_distance
from planner3d.geometry.markers import MARKER_IDS, MarkerSet, wrist_marker_centres
from planner3d.geometry.stereo import PICK_SIGMA_PX, triangulate_raw, triangulation_covariance_raw
from planner3d.geometry.transforms import invert_rigid, rigid_fit, transform_points
from planner3d.io.case import RecordedCase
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
from planner3d.workflow.calibrate import CaseCalibration

Array = npt.NDArray[np.float64]

REGISTRATIONS = (*WEIGHTINGS, "rigid", "thesis")
#: The wrist registration of every plan unless told otherwise: of the variants compared by
#: ``bench accuracy`` the best on the worst simulated family (``--family worst``; issue 21), at
#: both read-outs (``targeting.view_refinement``).
DEFAULT_REGISTRATION = "refined-robust-loose"
#: Quality limits: a flag is raised beyond them.
MARKER_REPROJECTION_LIMIT_PX = 1.5
#: the C-arm is re-positioned between calibration and targeting (thesis 7.4.1): a few px are normal
EPIPOLAR_LIMIT_PX = 6.0
#: Entry and target closer than this are refused, one outcome and one message: a pick (PICK_SIGMA_PX) triangulates
#: ~1 mm uncertain in depth (σ 0.9-1.0 mm on the bundled cases, 0.15 mm across), so two picks of one point lie
#: ~√2 x 1 = 1.4 mm apart (σ); 5 mm is past 3σ (4.2 mm): closer, the needle direction is picking noise.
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
    swapped_images: list[str] | None = None,
) -> Plan:
    """``plan_from_picks`` with the case's read-out set-up, flagged by the checks that need the case:
    the calibration's verdict and whether the picks belong to these images
    (``detection.pick_consistency``). ``planner3d plan`` and the viewer both plan through it.

    Args:
        picks: view name -> the refined picks (their ``snaps``, where known, feed the checks).
        marker_clicks: view name -> marker id -> (2,) the marker clicks as made, raw px.
        candidates: view name -> (K, 2) the marker blobs of that view's target image.
        theta_imaging_deg: (5,) the joint angles read at imaging.
        swapped_images: the target images' swap check (``pick_consistency.swapped_target_images``
            of ``candidates``), when the caller kept it; else computed.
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
    problems = rejected + pick_image_problems(marker_clicks, candidates, snaps, views, markers, swapped_images)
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
    if length < MIN_ENTRY_TARGET_MM:
        raise PlannerError(f"entry and target are only {length:.1f} mm apart: too close to give the needle a direction")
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
    flags = quality_flags(marker_px, epipolar)
    flags += tuple(sorted({f"{name}: {s.reason}" for name, p in picks.items() for s in p.snaps.values() if s.reason}))
    problems = unread_angle_problems(theta_imaging_deg) + base_pose_problems(T_world_base, target, arm) + label_problems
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


def quality_flags(marker_reprojection_px: float, epipolar_px: dict[str, float]) -> tuple[str, ...]:
    """Warnings a surgeon should see before setting the arm."""
    flags = []
    if marker_reprojection_px > MARKER_REPROJECTION_LIMIT_PX:
        flags.append(
            f"the wrist markers' picks are {marker_reprojection_px:.1f} px (RMS) from where the registered wrist puts "
            "them: check the marker picks"
        )
    for name, distance in epipolar_px.items():
        if distance > EPIPOLAR_LIMIT_PX:
            flags.append(
                f"{name}: the two picks are {distance:.1f} px off each other's epipolar line: they may not be the same "
                "point"
            )
    return tuple(flags)
