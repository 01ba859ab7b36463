"""Is the registered arm physically possible? (issue 11 item 3, beyond the thesis)

The registration (thesis 5.2.2, eq. 5.1/5.3) puts the base where the wrist markers and the
imaging-time joint angles say it is: T_world_base = T_world_wrist · FK(θ_imaging)⁻¹. Nothing in
that algebra knows that the base is clamped to the bed rail, so a mislabelled marker or an angle
not read off the arm gives a base tilted or upside down, and a confident wrong plan. Checks:

- the imaging-time read-out itself (``imaging_readout_problems``, refused): every θ within its
  joint's limits (arm description), ``joint_step_deg`` one count of the arm's own potentiometers
  at 10 or 12 bits (``readout`` section of the arm description); all five exactly zero is a
  read-out not taken (``unread_angle_problems``);
- the base against the set-up (``base_pose_problems``): upright (its z axis within
  ``UPRIGHT_TOLERANCE_DEG`` of the world's, the calibration object's z, up at the 0° pose), its
  plate below the target, the target within the arm's reach;
- the labelling of the four markers (``resolve_labelling``): the marker layout is nearly
  symmetric (a 180° turn about the M3-M4 axis maps it almost onto itself), so a relabelling of
  the triangulated markers can fit the marker file as well as the picked one. Every permutation
  whose rigid-fit residual is within ``RELABEL_MARGIN_MM`` of the best is tried, and the one that
  puts the base upright (the wrist pose consistent with the imaging angles) is kept; when two do,
  that is said.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.arm.kinematics import forward_kinematics
from planner3d.geometry.transforms import invert_rigid, rigid_fit, transform_points

Array = npt.NDArray[np.float64]

#: The base is clamped to the bed rail: its z axis within this of the world's (the bed may be
#: tilted a little, and the calibration object stands on it), degrees.
UPRIGHT_TOLERANCE_DEG = 15.0
#: A relabelling of the markers is a candidate when its rigid-fit RMS is within this of the
#: best labelling's (the near-symmetric layout: a swap of M1 and M2 costs ~0.3 mm), mm.
RELABEL_MARGIN_MM = 0.5
#: ... and below this at all (as ``detection.wrist_markers.ACCEPT_RMS_MM``), mm.
RELABEL_MAX_RMS_MM = 1.0
#: Two upright labellings whose base tilts differ by less than this are both consistent with the
#: arm (the true one's tilt is the bed's and the registration's error, a degree or two), degrees.
AMBIGUITY_DEG = 5.0
#: A read-out step matches a converter when within this relative difference of range / (2^bits - 1).
STEP_RELATIVE_TOLERANCE = 0.01
ADC_BITS = (10, 12)


def _theta(i: int) -> str:
    return f"θ{i + 1}"


def imaging_readout_problems(
    theta_deg: npt.ArrayLike, step_deg: npt.ArrayLike, arm: ArmDescription, range_deg: npt.ArrayLike | None = None
) -> list[str]:
    """Reasons the imaging-time joint angles or the read-out step cannot be this arm's.

    Args:
        theta_deg: shape (5,), θ1…θ5 read at imaging (``joint_angles_deg``).
        step_deg: shape (5,), the read-out step per joint (``joint_step_deg``).
        arm: the arm description (joint limits).
        range_deg: shape (5,), the potentiometers' electrical travel (the arm's ``readout``
            section), or None when the arm has none (then only finiteness and sign are checked).
    """
    theta, step = np.asarray(theta_deg, dtype=np.float64), np.asarray(step_deg, dtype=np.float64)
    problems = []
    for i, (value, (low, high)) in enumerate(zip(theta, arm.joint_limits_deg)):
        slack = step[i] if np.isfinite(step[i]) and 0 < step[i] < 1 else 0.0  # one count of read-out noise
        if not np.isfinite(value) or not low - slack <= value <= high + slack:
            problems.append(
                f"field 'joint_angles_deg[{i}]': {_theta(i)} = {value:g}° is outside the joint's range "
                f"[{low:g}, {high:g}]°: it cannot have been read off this arm"
            )
    if range_deg is None:
        bad = [i for i, s in enumerate(step) if not (np.isfinite(s) and 0 < s <= 1.0)]
        problems += [
            f"field 'joint_step_deg[{i}]': {step[i]:g}° is not a read-out step (expected a fraction of a degree)"
            for i in bad
        ]
        return problems
    ranges = np.asarray(range_deg, dtype=np.float64)
    common, wrong = set(ADC_BITS), []
    for i, (s, span) in enumerate(zip(step, ranges)):
        bits = {
            b
            for b in ADC_BITS
            if np.isfinite(s) and abs(s - span / ((1 << b) - 1)) <= STEP_RELATIVE_TOLERANCE * span / ((1 << b) - 1)
        }
        common &= bits
        if not bits:
            wrong.append(i)
    if wrong:
        counts = ", ".join(
            f"{span:g}°/{(1 << b) - 1}" for span in dict.fromkeys(ranges[wrong].tolist()) for b in ADC_BITS
        )
        problems.append(
            f"field 'joint_step_deg': joint_step_deg {', '.join(f'[{i}] = {step[i]:g}°' for i in wrong)} does not "
            "match the arm's read-out "
            f"(one count of its potentiometers at 10 or 12 bits: {counts})"
        )
    elif not common:
        problems.append("field 'joint_step_deg': it mixes 10-bit and 12-bit steps: one converter reads every joint")
    return problems


def unread_angle_problems(theta_deg: npt.ArrayLike) -> list[str]:
    """A reason when the imaging-time angles look like a read-out not taken (all exactly zero)."""
    theta = np.asarray(theta_deg, dtype=np.float64)
    if np.all(np.abs(theta) < 1e-9):  # deg: zeros as written (0, -0.0, 1e-12), far below one count (~0.1°)
        return [
            "the joint angles look unread: all zero (joint_angles_deg): "
            "read θ1…θ5 off the arm while the target images are taken"
        ]
    return []


def base_tilt_deg(T_world_base: npt.ArrayLike) -> float:
    """Angle of the base's z axis from the world's z axis, degrees."""
    return float(np.degrees(np.arccos(np.clip(np.asarray(T_world_base, dtype=np.float64)[2, 2], -1.0, 1.0))))


def max_reach_mm(arm: ArmDescription) -> float:
    """An upper bound of the distance from the shoulder (frame 1) to the needle's tip, mm: the
    links beyond joint 1 stretched out, plus the needle (``links.needle_length_mm``, else 0)."""
    return float(
        np.sum(np.abs(arm.a_mm[1:]))
        + np.sum(np.abs(arm.d_mm[1:]))
        + np.abs(arm.a_mm[0])
        + arm.links.get("needle_length_mm", 0.0)
    )


def base_pose_problems(T_world_base: npt.ArrayLike, target_world_mm: npt.ArrayLike, arm: ArmDescription) -> list[str]:
    """Reasons the registered base cannot be where it is (module docstring)."""
    problems = []
    tilt = base_tilt_deg(T_world_base)
    if tilt > UPRIGHT_TOLERANCE_DEG:
        state = "upside down" if tilt > 90 else "tilted"
        problems.append(
            f"the registered arm base is {state}: its z axis is {tilt:.0f}° from vertical "
            f"(at most {UPRIGHT_TOLERANCE_DEG:g}° for a base clamped "
            "to the bed rail): the marker labels or the joint angles read at imaging are wrong"
        )
    target_base = transform_points(
        invert_rigid(np.asarray(T_world_base, dtype=np.float64)), np.asarray(target_world_mm, dtype=np.float64)
    )
    if target_base[2] < 0:
        problems.append(
            f"the target lies {-target_base[2]:.0f} mm below the arm's base plate: "
            "the base is registered above the bed top"
        )
    shoulder = np.array([0.0, 0.0, arm.d_mm[0]])
    distance = float(np.linalg.norm(target_base - shoulder))
    if distance > max_reach_mm(arm):
        problems.append(
            f"the target is {distance:.0f} mm from the arm's shoulder, "
            f"beyond its reach ({max_reach_mm(arm):.0f} mm with the needle)"
        )
    return problems


@dataclass(frozen=True)
class Labelling:
    """A labelling of the triangulated markers.

    Attributes:
        order: shape (4,), marker k of the file is triangulated point ``order[k]`` (identity = as picked).
        rms_mm: RMS residual of the rigid fit of the marker file to the points in that order.
        tilt_deg: the base's tilt from vertical that this labelling implies.
    """

    order: tuple[int, ...]
    rms_mm: float
    tilt_deg: float


def labellings(model_mm: Array, markers_world_mm: Array, T_base_wrist: Array) -> list[Labelling]:
    """Every relabelling whose rigid fit is within ``RELABEL_MARGIN_MM`` of the best, best first.

    Args:
        model_mm: shape (4, 3), the marker file (wrist frame), M1…M4.
        markers_world_mm: shape (4, 3), the triangulated markers, as labelled by the picks.
        T_base_wrist: shape (4, 4), forward kinematics at the imaging angles.
    """
    fits = []
    for order in itertools.permutations(range(len(model_mm))):
        T_world_wrist, rms = rigid_fit(model_mm, markers_world_mm[list(order)])
        fits.append(Labelling(order, rms, base_tilt_deg(T_world_wrist @ invert_rigid(T_base_wrist))))
    best = min(f.rms_mm for f in fits)
    return sorted(
        (f for f in fits if f.rms_mm <= min(best + RELABEL_MARGIN_MM, RELABEL_MAX_RMS_MM)), key=lambda f: f.rms_mm
    )


def describe_relabelling(order: tuple[int, ...], ids: tuple[str, ...]) -> str:
    """In words: "M1 and M2 look swapped" for a transposition, else the whole mapping."""
    moved = [k for k, j in enumerate(order) if j != k]
    if len(moved) == 2:
        return f"{ids[moved[0]]} and {ids[moved[1]]} look swapped"
    return (
        "the marker labels look permuted ("
        + ", ".join(f"the pick labelled {ids[order[k]]} is {ids[k]}" for k in moved)
        + ")"
    )


def resolve_labelling(
    model_mm: Array,
    markers_world_mm: Array,
    theta_imaging_deg: npt.ArrayLike,
    arm: ArmDescription,
    ids: tuple[str, ...],
) -> tuple[tuple[int, ...], list[str], list[str]]:
    """The marker labelling consistent with an upright base (module docstring).

    Returns:
        (order (4,) as ``Labelling.order``, notes: corrections made, problems: ambiguities).
        Angles that look unread (``unread_angle_problems``) keep the picks' labelling.
    """
    identity = tuple(range(len(model_mm)))
    if unread_angle_problems(theta_imaging_deg):
        return identity, [], []  # no read-out to be consistent with
    T_base_wrist = forward_kinematics(arm, theta_imaging_deg)
    candidates = labellings(
        np.asarray(model_mm, dtype=np.float64), np.asarray(markers_world_mm, dtype=np.float64), T_base_wrist
    )
    upright = sorted((c for c in candidates if c.tilt_deg <= UPRIGHT_TOLERANCE_DEG), key=lambda c: c.tilt_deg)
    if not upright:
        return identity, [], []  # no labelling helps: base_pose_problems says why
    rivals = [c for c in upright[1:] if c.tilt_deg - upright[0].tilt_deg < AMBIGUITY_DEG]
    as_picked = next((c for c in candidates if c.order == identity), None)
    if rivals:
        fits = [upright[0]] + rivals
        listed = ", ".join(
            f"{describe_relabelling(c.order, ids) if c.order != identity else 'as picked'} "
            f"({c.rms_mm:.2f} mm, base {c.tilt_deg:.0f}° from vertical)"
            for c in fits
        )
        chosen = identity if as_picked in fits else upright[0].order
        return (
            chosen,
            [],
            [f"two marker labellings fit the marker file and an upright base: {listed}: check the marker labels"],
        )
    chosen = upright[0]
    if chosen.order == identity:
        return identity, [], []
    picked = (
        f"base {as_picked.tilt_deg:.0f}° from vertical" if as_picked is not None else "no fit within the marker file"
    )
    return (
        chosen.order,
        [
            f"{describe_relabelling(chosen.order, ids)}: relabelled (as picked: {picked}; "
            f"relabelled: {chosen.tilt_deg:.0f}°, "
            f"rigid fit {chosen.rms_mm:.2f} mm)"
        ],
        [],
    )
