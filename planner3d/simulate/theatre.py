"""The simulated theatre session (thesis 7.1, 7.4): from a seed to recorded cases with their ground truth.

A *session* fixes what stays put between one calibration and its targetings: the C-arm's true
calibration poses (differing from the scale readings by a degree and some millimetres), the
calibration object's place on the bed (which defines the world frame), the arm's clamp on the
bed rail, the tube (its magnetic surroundings and local distortion) and the potentiometers' zero offsets. Each
*targeting* then moves the C back to each pose (re-positioning error, thesis 7.4.1), sets the arm
roughly above the target (a few degrees off the pose that would point the needle at it), reads
the joints through the ADC (thesis 7.4.4) and records an expert's clicks (about 1 px of noise,
thesis 7.4.3). Every image has its own noise stream derived from the seed, so a seed
reproduces a case bit for bit.
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from planner3d.arm.description import N_JOINTS, ArmDescription, load_arm
from planner3d.arm.kinematics import forward_kinematics, frame_poses
from planner3d.arm.readout_mapping import joint_step_deg
from planner3d.errors import PlannerError
from planner3d.geometry.carm import CArmGeometry, CArmPose, c_transform, carm_camera, carm_projection
from planner3d.geometry.markers import MarkerSet
from planner3d.geometry.optimise import converged
from planner3d.geometry.transforms import invert_rigid, rotation_z, transform_from, transform_points
from planner3d.io.case import (
    CArmNominal,
    CaseView,
    GroundTruth,
    RecordedCase,
    ViewSelection,
    ViewTruth,
)
from planner3d.io.marker_files import read_calibration_object, read_wrist_markers
from planner3d.paths import assets_dir
from planner3d.simulate.conics import raw_blob_centroid
from planner3d.simulate.field_distortion import draw_local_build, drift_amplitudes
from planner3d.simulate.intensifier import IntensifierBuild, VideoChain, field_for_pose
from planner3d.simulate.render import Exposure, render_image
from planner3d.simulate.scene import (
    BED_TOP_MM,
    Phantom1,
    Phantom2,
    PorcineKidney,
    arm_bodies,
    bed_bodies,
    calibration_object_bodies,
)

Array = npt.NDArray[np.float64]
Scene = Phantom1 | Phantom2 | PorcineKidney

#: (name, orbital_deg, lateral_mm) of the two nominal poses (thesis 4.3.1).
NOMINAL_VIEWS = (("0deg", 0.0, 0.0), ("20deg", 20.0, 40.0))
#: File names of a view's images in a case folder.
IMAGE_NAMES = {"0deg": ("cal_0.png", "tgt_0.png"), "20deg": ("cal_20.png", "tgt_20.png")}
#: How far inside the field edge every sphere, marker and picked point must image, px.
FIELD_MARGIN_PX = 25.0
#: The least margin accepted for calibration spheres' centres (just more than an imaged radius), px.
SPHERE_MARGIN_PX = 16.0


@dataclass(frozen=True)
class TheatreSettings:
    """The spread of everything theatre adds (standard deviations unless said otherwise).

    Attributes:
        geometry: the C-arm's build.
        chain: the video chain.
        orbital_sd_deg, lateral_sd_mm: true calibration pose vs the scale reading.
        angulation_sd_deg, shift_sd_mm: the C's other small misplacements.
        roll_deg, roll_sd_deg: the detector's in-plane rotation (mean, spread).
        principal_sd_px: principal point vs image centre.
        reposition_orbital_sd_deg, reposition_mm: re-positioning error between calibration and targeting.
        reposition_angulation_sd_deg: the same about the bed's x axis.
        reposition_axis_offset_mm: the re-positioning's rotations turn about axes this far from the
            C's pivot, in a random direction drawn per targeting (a worn bearing, a C pushed by its
            end: ``reposition``); 0 turns them about the pivot.
        local_correlation_px, local_static_rms_px, local_field_rms_px, local_modes: the tube's
            local distortion (``field_distortion.draw_local_build``).
        local_drift_rms_px: the local distortion's change between the calibration and each target
            image (drift, hysteresis), vector RMS, px.
        placement_sd_mm, placement_yaw_sd_deg: where the calibration object lands on the bed.
        arm_set_sd_deg: how far the arm's imaging pose is from the pose pointing at the target.
        click_sd_px: an expert's click noise per coordinate.
        adc_bits: the joint read-out's converter (10 or 12).
    """

    geometry: CArmGeometry = field(default_factory=CArmGeometry)
    chain: VideoChain = field(default_factory=VideoChain)
    orbital_sd_deg: float = 1.0
    lateral_sd_mm: float = 6.0
    angulation_sd_deg: float = 0.4
    shift_sd_mm: float = 3.0
    roll_deg: float = 0.6
    roll_sd_deg: float = 0.3
    principal_sd_px: float = 3.0
    reposition_orbital_sd_deg: float = 0.25
    reposition_mm: float = 0.8
    reposition_angulation_sd_deg: float = 0.1
    reposition_axis_offset_mm: float = 0.0
    placement_sd_mm: float = 3.0
    placement_yaw_sd_deg: float = 1.0
    arm_set_sd_deg: float = 3.0
    click_sd_px: float = 0.6
    adc_bits: int = 10
    local_correlation_px: float = 200.0
    local_static_rms_px: float = 0.22
    local_field_rms_px: float = 0.25
    local_modes: int = 16
    local_drift_rms_px: float = 0.0


def stream(seed: int, *keys: int) -> np.random.Generator:
    """An independent random stream for (seed, keys): the same keys give the same numbers."""
    return np.random.default_rng(np.random.SeedSequence([seed, *keys]))


@dataclass(frozen=True, eq=False)
class Session:
    """What one calibration fixes (module docstring); frames as in ``carm`` and ``scene``.

    Attributes:
        seed: the session's seed.
        settings: the spreads used.
        calibration_poses: view name -> true pose at the calibration images.
        T_world_bed: (4, 4) the bed frame in the world (calibration-object) frame.
        rail_x_mm: where the arm's base is clamped across the bed (its x in the bed frame), mm; the
            clamp slides along the rail (y) to suit each target.
        build: the tube's surroundings (distortion of every pose follows from it).
        readout_zero_deg: (5,) potentiometer zero offsets: read-out = zero + step * round((θ - zero)/step).
        spheres: the calibration object.
        markers: the wrist markers.
        arm: the arm.
    """

    seed: int
    settings: TheatreSettings
    calibration_poses: dict[str, CArmPose]
    T_world_bed: Array
    rail_x_mm: float
    build: IntensifierBuild
    readout_zero_deg: Array
    spheres: MarkerSet
    markers: MarkerSet
    arm: ArmDescription

    def exposure(self, pose: CArmPose, drift_key: tuple[int, ...] | None = None) -> Exposure:
        """Camera, distortion and field stop of a true pose.

        ``drift_key``: keys of an image taken after the calibration (its own draw of the local
        distortion's drift, ``TheatreSettings.local_drift_rms_px``); None for a calibration image.
        """
        g = self.settings.geometry
        _, R_cam_bed, _ = carm_camera(g, pose)
        drift = None
        if drift_key is not None and self.settings.local_drift_rms_px > 0 and self.build.local is not None:
            modes = len(self.build.local.phases_rad)
            drift = drift_amplitudes(stream(self.seed, 8, *drift_key), self.settings.local_drift_rms_px, modes)
        fld = field_for_pose(
            self.build, g.image_centre_px, g.focal_px, g.pixel_mm, R_cam_bed, g.field_diameter_px / 2, drift
        )
        P = carm_projection(g, pose, self.T_world_bed)
        chain = self.settings.chain
        return Exposure(P, fld, g.width_px, g.height_px, chain.field_centre_px, chain.field_radius_px)


def _in_field(exposure: Exposure, raw_px: Array, margin_px: float = FIELD_MARGIN_PX) -> bool:
    r = np.hypot(raw_px[:, 0] - exposure.field_centre_px[0], raw_px[:, 1] - exposure.field_centre_px[1])
    return bool(np.all(r < exposure.field_radius_px - margin_px))


def draw_session(
    seed: int,
    settings: TheatreSettings | None = None,
    spheres: MarkerSet | None = None,
    markers: MarkerSet | None = None,
    arm: ArmDescription | None = None,
) -> Session:
    """Draw a session from ``seed``; the calibration poses keep all spheres inside the field.

    Args:
        seed: the seed.
        settings: spreads (default ``TheatreSettings()``).
        spheres, markers, arm: the hardware (default: the bundled prototype's files).
    """
    settings = settings or TheatreSettings()
    hardware = assets_dir() / "hardware"
    spheres = spheres or read_calibration_object(hardware / "calibration_object.csv")
    markers = markers or read_wrist_markers(hardware / "wrist_markers.csv")
    arm = arm or load_arm()
    rng = stream(seed, 1)
    s = settings
    yaw = rng.normal(0.0, s.placement_yaw_sd_deg)
    T_bed_world = transform_from(
        rotation_z(yaw), [rng.normal(0, s.placement_sd_mm), rng.normal(0, s.placement_sd_mm), 0.0]
    )
    T_world_bed = invert_rigid(T_bed_world)
    rail_x = float(rng.normal(-280.0, 3.0))
    heading = rng.uniform(0, 2 * np.pi)
    build = IntensifierBuild(
        earth_field_ut=(11.0 * np.cos(heading), 11.0 * np.sin(heading), 23.6),  # Cape Town: 26 µT, inclination -65°
        s_per_ut_rad=5.0e-4,
        s_intrinsic_rad=float(rng.normal(0.003, 0.001)),
        deflection_per_ut_px=0.15,
        centre_offset_px=tuple(rng.normal(0.0, 3.0, 2)),
        local=draw_local_build(  # its own stream: the rest of the session is as it was
            stream(seed, 6), s.local_correlation_px, s.local_static_rms_px, s.local_field_rms_px, modes=s.local_modes
        ),
    )
    roll = rng.normal(s.roll_deg, s.roll_sd_deg)
    principal = tuple(rng.normal(0.0, s.principal_sd_px, 2))
    readout_zero = rng.uniform(0.0, 1.0, N_JOINTS) * np.array(joint_step_deg(s.adc_bits))
    # The corner spheres image near the field's edge at 20°: ask first for a comfortable margin with
    # the C where the scales put it; failing that, the radiographer moves the C over the object as
    # it was placed (its offset on the bed added to the C's shift) and every sphere must be wholly
    # inside (a 5 mm ball images with a radius of 11-14 px).
    placement = np.array([T_bed_world[0, 3], T_bed_world[1, 3], 0.0])
    for attempt in range(200):
        recentred = attempt >= 100
        margin = SPHERE_MARGIN_PX if recentred else FIELD_MARGIN_PX
        poses = {
            name: CArmPose(
                orbital_deg=orbital + rng.normal(0.0, s.orbital_sd_deg),
                lateral_mm=lateral + rng.normal(0.0, s.lateral_sd_mm),
                angulation_deg=rng.normal(0.0, s.angulation_sd_deg),
                shift_mm=tuple(rng.normal(0.0, s.shift_sd_mm, 3) + (placement if recentred else 0.0)),
                roll_deg=roll,
                principal_offset_px=principal,
            )
            for name, orbital, lateral in NOMINAL_VIEWS
        }
        session = Session(seed, s, poses, T_world_bed, rail_x, build, readout_zero, spheres, markers, arm)
        exposures = [session.exposure(p) for p in poses.values()]
        if all(_in_field(e, e.raw_of_world(spheres.centres_mm), margin) for e in exposures):
            return session
    raise PlannerError(f"seed {seed}: could not draw C-arm poses that keep the calibration object in the field")


def reposition(session: Session, pose: CArmPose, rng: np.random.Generator) -> CArmPose:
    """The pose reached when the C is moved back to ``pose`` by its analogue scales (thesis 7.4.1).

    With ``reposition_axis_offset_mm`` the orbital and angulation errors turn the C about an axis
    through a point that far from its pivot (random direction): the same rotation about the
    pivot followed by the shift (I - dR) offset, dR the rotation's change.
    """
    s = session.settings
    moved = replace(
        pose,
        orbital_deg=pose.orbital_deg + rng.normal(0.0, s.reposition_orbital_sd_deg),
        lateral_mm=pose.lateral_mm + rng.normal(0.0, s.reposition_mm),
        angulation_deg=pose.angulation_deg + rng.normal(0.0, s.reposition_angulation_sd_deg),
        shift_mm=tuple(np.asarray(pose.shift_mm) + rng.normal(0.0, s.reposition_mm / 2, 3)),
    )
    if s.reposition_axis_offset_mm <= 0:
        return moved
    g = s.geometry
    (R0, _), (R1, _) = c_transform(g, pose), c_transform(g, moved)
    direction = rng.normal(0.0, 1.0, 3)
    offset = s.reposition_axis_offset_mm * direction / np.linalg.norm(direction)
    extra = (np.eye(3) - R1 @ R0.T) @ offset
    return replace(moved, shift_mm=tuple(np.asarray(moved.shift_mm) + extra))


def read_out(session: Session, theta_deg: npt.ArrayLike) -> Array:
    """The angles the LCD shows: the true angles quantised to one ADC count per joint (thesis 7.4.4)."""
    step = np.array(joint_step_deg(session.settings.adc_bits))
    zero = session.readout_zero_deg
    return zero + step * np.round((np.asarray(theta_deg) - zero) / step)


def pointing_pose(arm: ArmDescription, gyro_base_mm: Array, needle_base: Array) -> Array | None:
    """Joint angles (5,) putting the gyro-centre at a point with the needle along a direction, or None.

    Solved numerically on the forward kinematics within the joint limits (no closed form: the
    planner's inverse kinematics is what this simulator's cases test). Only elbow-up poses count
    (the elbow above the shoulder-gyro line).
    """
    lo, hi = arm.joint_limits_deg[:, 0], arm.joint_limits_deg[:, 1]

    def residual(theta: Array) -> Array:
        T = forward_kinematics(arm, theta)
        return np.concatenate([T[:3, 3] - gyro_base_mm, 100.0 * (-T[:3, 0] - needle_base)])

    heading = np.degrees(np.arctan2(gyro_base_mm[1], gyro_base_mm[0]))
    best = None
    for t4 in (0.0, 90.0, -90.0, 170.0):
        start = np.clip([heading, 40.0, -80.0, t4, 0.0], lo + 1e-6, hi - 1e-6)
        fit = least_squares(residual, start, bounds=(lo, hi), xtol=1e-12, ftol=1e-12, gtol=1e-12)
        if (
            converged(fit)
            and np.max(np.abs(fit.fun)) < 1e-5
            and _elbow_up(arm, fit.x)
            and (best is None or fit.cost < best.cost)
        ):
            best = fit
    return None if best is None else best.x


def _elbow_up(arm: ArmDescription, theta: Array) -> bool:
    o = frame_poses(arm, theta)[:, :3, 3]
    shoulder, elbow, gyro = o[1], o[2], o[5]
    along = (elbow - shoulder) @ (gyro - shoulder) / max(np.sum((gyro - shoulder) ** 2), 1e-9)
    return bool(elbow[2] > shoulder[2] + along * (gyro[2] - shoulder[2]))


@dataclass(frozen=True, eq=False)
class Shot:
    """One rendered image with the truth of its exposure."""

    image: npt.NDArray[np.uint8]
    pose: CArmPose
    exposure: Exposure


def _text(
    pose_name: str, nominal: tuple[float, float], when: _dt.datetime, rng: np.random.Generator
) -> tuple[str, ...]:
    kv = int(round(rng.normal(62, 3)))
    return (
        "PHILIPS  BV Pulsera",
        f"{kv} kV  {rng.uniform(1.5, 3.0):.1f} mA",
        f"E {nominal[0]:+.0f} deg  A {nominal[1]:.0f} mm  ({pose_name})",
        when.strftime("%d-%m-%Y %H:%M:%S"),
        "planner3d simulated theatre",
    )


def _session_time(session: Session, minutes: float) -> _dt.datetime:
    start = _dt.datetime(2026, 3, 2, 9, 0, 0) + _dt.timedelta(days=int(session.seed % 200))
    return start + _dt.timedelta(minutes=minutes)


def calibration_shots(session: Session) -> dict[str, Shot]:
    """The calibration images: the object alone on the bed, at each true calibration pose."""
    bodies = calibration_object_bodies(session.spheres) + bed_bodies(session.T_world_bed)
    shots = {}
    for i, (name, orbital, lateral) in enumerate(NOMINAL_VIEWS):
        pose = session.calibration_poses[name]
        exposure = session.exposure(pose)
        rng = stream(session.seed, 2, i)
        text = _text(name, (orbital, lateral), _session_time(session, 2 * i), rng)
        shots[name] = Shot(render_image(bodies, exposure, session.settings.chain, rng, text), pose, exposure)
    return shots


@dataclass(frozen=True, eq=False)
class Targeting:
    """One targeting: the target images, the arm, the truth and the expert's picks."""

    scene: Scene
    shots: dict[str, Shot]
    theta_true_deg: Array
    theta_read_deg: Array
    theta_plan_deg: Array
    T_world_base: Array
    entry_world_mm: Array
    target_world_mm: Array
    gyro_offset_mm: float
    selections: dict[str, ViewSelection]


#: Horizontal distances from the base's joint-1 axis to the gyro-centre tried when clamping the
#: arm, mm: about 390 mm keeps link 3 near horizontal so that joint 5 can point the needle down.
CLAMP_REACH_MM = (390.0, 400.0, 380.0, 370.0, 405.0, 360.0, 350.0)


def plan_arm(
    session: Session, scene: Scene, gyro_offset_mm: float, rng: np.random.Generator
) -> tuple[Array, Array, Array, Array]:
    """Clamp the arm on the rail within reach of the target and find the pose pointing through it.

    Returns:
        (entry (3,), target (3,), T_world_base (4, 4), joint angles (5,) pointing the needle
        through entry and target with the gyro-centre ``gyro_offset_mm`` before the entry).

    Raises:
        PlannerError: no clamp position along the rail lets the arm reach the target.
    """
    entry, target = scene.entry_target_world(session.T_world_bed)
    u = (target - entry) / np.linalg.norm(target - entry)
    gyro = entry - gyro_offset_mm * u
    gyro_bed = transform_points(invert_rigid(session.T_world_bed), [gyro])[0]
    dx = gyro_bed[0] - session.rail_x_mm
    yaw = rng.normal(0.0, 1.0)
    for reach in CLAMP_REACH_MM:
        if reach <= abs(dx):
            continue
        y = gyro_bed[1] - np.sqrt(reach**2 - dx**2) + rng.normal(0.0, 3.0)
        T_world_base = session.T_world_bed @ transform_from(rotation_z(yaw), [session.rail_x_mm, y, BED_TOP_MM])
        T_base_world = invert_rigid(T_world_base)
        theta = pointing_pose(session.arm, transform_points(T_base_world, [gyro])[0], T_base_world[:3, :3] @ u)
        if theta is not None:
            return entry, target, T_world_base, theta
    raise PlannerError(
        f"{scene.kind}: the arm, clamped anywhere on the rail at x = {session.rail_x_mm:.0f} mm, cannot place its "
        f"gyro-centre at {np.round(gyro, 1).tolist()} (world mm) with the needle along {np.round(u, 3).tolist()} "
        "within its joint limits, elbow up"
    )


def targeting(session: Session, scene: Scene, index: int, gyro_offset_mm: float) -> Targeting:
    """Re-position the C, set the arm roughly above the target, image, read out, click.

    Args:
        session: the calibration session.
        scene: the phantom or kidney (placed in the bed frame).
        index: which targeting of the session (selects independent random streams).
        gyro_offset_mm: gyro-centre distance before the entry point, mm.

    Raises:
        PlannerError: the target is out of the arm's reach, or no arm pose near it keeps the
            wrist markers and both picked points inside both fields.
    """
    rng = stream(session.seed, 3, index)
    entry, target, T_world_base, theta_plan = plan_arm(session, scene, gyro_offset_mm, rng)
    poses = {name: reposition(session, session.calibration_poses[name], rng) for name, _, _ in NOMINAL_VIEWS}
    exposures = {name: session.exposure(p, (index, i)) for i, (name, p) in enumerate(poses.items())}
    for name, e in exposures.items():
        if not _in_field(e, e.raw_of_world(np.vstack([entry, target]))):
            raise PlannerError(
                f"{scene.kind}: the entry or target images outside the {name} field (move the phantom inwards)"
            )
    lo, hi = session.arm.joint_limits_deg.T
    for _ in range(200):
        theta = np.clip(theta_plan + rng.normal(0.0, session.settings.arm_set_sd_deg, N_JOINTS), lo, hi)
        T_world_wrist = T_world_base @ forward_kinematics(session.arm, theta)
        markers_world = transform_points(T_world_wrist, session.markers.centres_mm)
        above = T_world_wrist[2, 3] > entry[2] + 10.0
        visible = all(
            _in_field(e, e.raw_of_world(np.vstack([markers_world, entry, target]))) for e in exposures.values()
        )
        if above and visible:
            break
    else:
        raise PlannerError(f"{scene.kind}: no arm pose near the target keeps the wrist markers in both fields")
    bodies = (
        scene.bodies(session.T_world_bed)
        + bed_bodies(session.T_world_bed)
        + arm_bodies(session.arm, theta, T_world_base, session.markers)
    )
    shots, selections = {}, {}
    for i, (name, orbital, lateral) in enumerate(NOMINAL_VIEWS):
        e = exposures[name]
        noise = stream(session.seed, 4, index, i)
        text = _text(name, (orbital, lateral), _session_time(session, 10 + 6 * index + 2 * i), noise)
        shots[name] = Shot(render_image(bodies, e, session.settings.chain, noise, text), poses[name], e)
        selections[name] = _clicks(session, e, markers_world, entry, target, stream(session.seed, 5, index, i))
    return Targeting(
        scene,
        shots,
        theta,
        read_out(session, theta),
        theta_plan,
        T_world_base,
        entry,
        target,
        gyro_offset_mm,
        selections,
    )


def blob_centres_raw(exposure: Exposure, centres_mm: Array, diameters_mm: Array) -> Array:
    """(N, 2) area centroid of each sphere's silhouette in the raw image (``conics.raw_blob_centroid``)."""
    return np.array(
        [raw_blob_centroid(exposure.P, exposure.field.distort, c, d / 2) for c, d in zip(centres_mm, diameters_mm)]
    )


def _clicks(session: Session, e: Exposure, markers_world: Array, entry: Array, target: Array, rng) -> ViewSelection:
    sd = session.settings.click_sd_px
    blobs = blob_centres_raw(e, markers_world, session.markers.diameters_mm)
    picks = e.raw_of_world(np.vstack([entry, target]))

    def click(xy: Array) -> tuple[float, float]:
        noisy = xy + rng.normal(0.0, sd, 2)
        return (round(float(noisy[0]), 1), round(float(noisy[1]), 1))

    return ViewSelection({m: click(b) for m, b in zip(session.markers.ids, blobs)}, click(picks[0]), click(picks[1]))


def _view_truth(session: Session, cal: Shot, tgt: Targeting | None, name: str) -> ViewTruth:
    e = cal.exposure
    fields: dict = dict(
        calibration_P=e.P,
        calibration_distortion=e.field.to_json(),
        sphere_centres_px=e.raw_of_world(session.spheres.centres_mm),
        sphere_blob_centres_px=blob_centres_raw(e, session.spheres.centres_mm, session.spheres.diameters_mm),
    )
    if tgt is not None:
        e = tgt.shots[name].exposure
        T_world_wrist = tgt.T_world_base @ forward_kinematics(session.arm, tgt.theta_true_deg)
        markers_world = transform_points(T_world_wrist, session.markers.centres_mm)
        entry_px, target_px = e.raw_of_world(np.vstack([tgt.entry_world_mm, tgt.target_world_mm]))
        fields.update(
            target_P=e.P,
            target_distortion=e.field.to_json(),
            marker_centres_px=e.raw_of_world(markers_world),
            marker_blob_centres_px=blob_centres_raw(e, markers_world, session.markers.diameters_mm),
            entry_px=entry_px,
            target_px=target_px,
        )
    return ViewTruth(**fields)


def _pose_json(pose: CArmPose) -> dict:
    return {
        "orbital_deg": pose.orbital_deg,
        "lateral_mm": pose.lateral_mm,
        "angulation_deg": pose.angulation_deg,
        "shift_mm": list(pose.shift_mm),
        "roll_deg": pose.roll_deg,
        "principal_offset_px": list(pose.principal_offset_px),
    }


def make_case(
    session: Session,
    title: str,
    calibration: dict[str, Shot],
    target: Targeting | None,
    calibration_from: str | None = None,
    with_selections: bool = True,
) -> tuple[RecordedCase, dict]:
    """A recorded case and its files (for ``write_case``) from rendered shots.

    Args:
        session: the session the shots came from.
        title: the case's title.
        calibration: the session's calibration shots (their truth is recorded in every case of the
            session; their images are written only when ``calibration_from`` is None).
        target: the targeting, or None for a calibration-only case.
        calibration_from: sibling case folder whose calibration images this case uses.
        with_selections: record the expert's picks (False: a trainee's case).
    """
    files: dict = {
        "calibration_object.csv": Path(session.spheres.source),
        "wrist_markers.csv": Path(session.markers.source),
    }
    views = []
    for name, orbital, lateral in NOMINAL_VIEWS:
        cal_name, tgt_name = IMAGE_NAMES[name]
        if calibration_from is None:
            files[cal_name] = calibration[name].image
        if target is not None:
            files[tgt_name] = target.shots[name].image
        views.append(
            CaseView(
                name,
                orbital,
                lateral,
                cal_name if calibration_from is None else None,
                tgt_name if target is not None else None,
            )
        )
    truth_views = {name: _view_truth(session, calibration[name], target, name) for name, _, _ in NOMINAL_VIEWS}
    scene = {
        "kind": target.scene.kind if target else "calibration",
        "session_seed": session.seed,
        "calibration_poses": {n: _pose_json(p) for n, p in session.calibration_poses.items()},
        "T_world_bed": session.T_world_bed.tolist(),
        "readout_zero_deg": session.readout_zero_deg.tolist(),
        "rail_x_mm": session.rail_x_mm,
        "theatre": asdict(session.settings),
    }
    if target is not None:
        scene["phantom"] = target.scene.to_json()
        scene["target_poses"] = {n: _pose_json(s.pose) for n, s in target.shots.items()}
    scene = json.loads(json.dumps(scene))  # tuples as lists, as read back
    plan = None
    if target is not None:
        T_plan = forward_kinematics(session.arm, target.theta_plan_deg)
        plan = {
            "joint_angles_deg": target.theta_plan_deg.tolist(),
            "gyro_centre_base_mm": T_plan[:3, 3].tolist(),
            "needle_direction_base": (-T_plan[:3, 0]).tolist(),
            "insertion_depth_mm": float(
                target.gyro_offset_mm + np.linalg.norm(target.target_world_mm - target.entry_world_mm)
            ),
        }
    truth = GroundTruth(
        entry_world_mm=target.entry_world_mm if target else None,
        target_world_mm=target.target_world_mm if target else None,
        joint_angles_deg=target.theta_true_deg if target else None,
        T_world_base=target.T_world_base if target else None,
        views=truth_views,
        scene=scene,
        plan=plan,
    )
    g = session.settings.geometry
    case = RecordedCase(
        title=title,
        carm=CArmNominal(g.sid_mm, g.sod_mm, g.pixel_mm, (g.width_px, g.height_px)),
        views=tuple(views),
        joint_angles_deg=tuple(round(float(v), 4) for v in target.theta_read_deg) if target else None,
        joint_step_deg=joint_step_deg(session.settings.adc_bits),
        gyro_offset_mm=target.gyro_offset_mm if target else None,
        selections=target.selections if (target and with_selections) else None,
        ground_truth=truth,
        calibration_from=calibration_from,
    )
    return case, files
