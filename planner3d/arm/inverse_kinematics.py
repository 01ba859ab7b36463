"""Inverse kinematics by kinematic decoupling (thesis Section 5.3.1, after Spong et al.).

The wrist's two axes meet at the gyro-centre, so θ1…θ3 place the gyro-centre and θ4, θ5 orient
the needle. Only the needle direction is prescribed; the roll about it (the thesis's θ6) is free,
so only the x column of R3_5 matters and no reference axis (the thesis's x_wrist × x_base, which
fails when the two are parallel) is needed.

Derivation from the DH table (the thesis's eq. 5.7/5.8 carry sign errors; proven by FK in tests).
With q_i = θ_i + offset_i and T_i = Rot_z(q_i) Trans_z(d_i) Trans_x(a_i) Rot_x(α_i), for the
structure α = (90, 0, 90, −90, 0)°, a = (0, a2, 0, 0, 0), d = (d1, 0, 0, d4, 0):
  * frame 1: x1 = (cos q1, sin q1, 0) (radial), y1 = z_base (up), joint 2 turns about z1;
  * in the (radial, up) plane of frame 1, link 2 points at angle q2 and link 3 (= z3, along which
    the gyro-centre sits d4 beyond the elbow) at q2 + q3 − 90°, so the gyro-centre is
    (r, s) = a2 (cos q2, sin q2) + d4 (cos φ, sin φ), φ = q2 + q3 − 90°: the planar two-link arm;
  * R3_5 = Rot_z(q4) Rot_x(−90°) Rot_z(q5), whose x column is (cos q4 cos q5, sin q4 cos q5, −sin q5):
    with u = R0_3ᵀ x_wrist (x_wrist = −needle), q5 = atan2(−u_z, √(u_x² + u_y²)) and
    q4 = atan2(u_y, u_x) (unique, as |q5| ≤ 50° < 90° keeps cos q5 > 0).
Elbow-up (the only solution used in theatre) is φ − q2 = q3 − 90° ≤ 0: link 3 bends down from link 2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.arm.kinematics import forward_kinematics, frame_poses, gyro_centre, needle_direction
from planner3d.errors import ConvergenceError, PlannerError
from planner3d.geometry.optimise import converged, require_converged

_STRUCTURE_ALPHA = (90.0, 0.0, 90.0, -90.0, 0.0)
_D_TOLERANCE = 1e-12  # |cos(elbow)| beyond 1 by rounding only


@dataclass(frozen=True, eq=False)
class IKSolution:
    """The joint angles for a desired gyro-centre and needle direction.

    Attributes:
        theta_deg: shape (5,), θ1…θ5 to set, degrees. When ``reachable`` is False this is the
            closest reachable alternative (nearest gyro-centre first, then nearest direction there).
        reachable: True when ``theta_deg`` reaches the request exactly, within the joint limits.
        reasons: why the request is unreachable (empty when reachable), one sentence each.
        gyro_centre_mm: shape (3,), the gyro-centre ``theta_deg`` gives, base frame, mm.
        needle_direction: shape (3,), the unit needle direction ``theta_deg`` gives, base frame.
        position_error_mm: distance from the requested gyro-centre, mm (0 when reachable).
        direction_error_deg: angle from the requested needle direction, degrees (0 when reachable).
    """

    theta_deg: npt.NDArray[np.float64]
    reachable: bool
    reasons: tuple[str, ...]
    gyro_centre_mm: npt.NDArray[np.float64]
    needle_direction: npt.NDArray[np.float64]
    position_error_mm: float
    direction_error_deg: float


def check_decoupled_structure(arm: ArmDescription) -> None:
    """Raise PlannerError unless the arm has the structure the closed-form IK assumes (module doc)."""
    expected = {
        "alpha_deg": (arm.alpha_deg, np.array(_STRUCTURE_ALPHA)),
        "a_mm (all but joint 2)": (arm.a_mm[[0, 2, 3, 4]], np.zeros(4)),
        "d_mm (joints 2, 3, 5)": (arm.d_mm[[1, 2, 4]], np.zeros(3)),
    }
    for field, (got, want) in expected.items():
        if not np.allclose(got, want, atol=1e-12):
            raise PlannerError(
                f"{arm.source}: the closed-form IK needs a wrist-partitioned arm: DH field {field} must be "
                f"{want.tolist()}, got {got.tolist()}"
            )
    if arm.a_mm[1] <= 0 or arm.d_mm[3] <= 0:
        raise PlannerError(f"{arm.source}: link lengths a2 and d4 must be > 0 mm, got {arm.a_mm[1]}, {arm.d_mm[3]}")


def elbow_cosine(arm: ArmDescription, gyro_centre_mm: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """D = cos(elbow angle) of the planar two-link solution (thesis 5.3.1); |D| > 1 is unreachable.

    Args:
        arm: the arm description.
        gyro_centre_mm: shape (..., 3), desired gyro-centre in the base frame, mm.

    Returns:
        shape (...), D = (r² + s² − a2² − d4²) / (2 a2 d4); D > 1 too far, D < −1 too close.
    """
    p = np.asarray(gyro_centre_mm, dtype=np.float64)
    r, s = np.hypot(p[..., 0], p[..., 1]), p[..., 2] - arm.d_mm[0]
    a2, d4 = arm.a_mm[1], arm.d_mm[3]
    return (r**2 + s**2 - a2**2 - d4**2) / (2.0 * a2 * d4)


def position_ik(
    arm: ArmDescription, gyro_centre_mm: npt.ArrayLike, reach_over: bool = False
) -> npt.NDArray[np.float64]:
    """θ1, θ2, θ3 (elbow-up) placing the gyro-centre; joint limits are not checked.

    Args:
        arm: the arm description (wrist-partitioned, see ``check_decoupled_structure``).
        gyro_centre_mm: shape (..., 3), desired gyro-centre, base frame, mm.
        reach_over: False for θ1 = atan2(y, x) (thesis 5.3.1, the arm reaching out towards the
            point); True for θ1 + 180°, the arm reaching back over the base axis (θ2 > 90°), which
            the prototype's θ2 range allows for points just behind or above the base axis.

    Returns:
        shape (..., 3), degrees, NaN where the point is out of reach (|D| > 1). On the base axis
        (r = 0) θ1 is 0 (or 180): any θ1 places the gyro-centre there.
    """
    p = np.asarray(gyro_centre_mm, dtype=np.float64)
    r, s = np.hypot(p[..., 0], p[..., 1]), p[..., 2] - arm.d_mm[0]
    a2, d4 = arm.a_mm[1], arm.d_mm[3]
    D = elbow_cosine(arm, p)
    D = np.where(np.abs(D) <= 1.0 + _D_TOLERANCE, np.clip(D, -1.0, 1.0), np.nan)
    beta = -np.arctan2(np.sqrt((1.0 - D) * (1.0 + D)), D)  # elbow-up: link 3 bends down, φ − q2 ≤ 0
    q1 = np.arctan2(p[..., 1], p[..., 0]) + (np.pi if reach_over else 0.0)
    r = -r if reach_over else r
    q2 = np.arctan2(s, r) - np.arctan2(d4 * np.sin(beta), a2 + d4 * np.cos(beta))
    q3 = beta + np.pi / 2.0
    return np.degrees(np.stack([q1, q2, q3], axis=-1)) - arm.theta_offset_deg[:3]


def orientation_ik(
    arm: ArmDescription, theta123_deg: npt.ArrayLike, needle_dir: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """θ4, θ5 pointing the needle along ``needle_dir`` once θ1…θ3 are set (roll left free).

    Args:
        arm: the arm description.
        theta123_deg: shape (..., 3), θ1…θ3, degrees.
        needle_dir: shape (..., 3), unit needle direction, base frame.

    Returns:
        shape (..., 2), θ4 in (−180, 180] − offset4 and θ5 with |q5| ≤ 90°, degrees; limits not checked.
    """
    theta123 = np.asarray(theta123_deg, dtype=np.float64)
    full = np.concatenate([theta123, np.zeros(theta123.shape[:-1] + (2,))], axis=-1)
    R0_3 = frame_poses(arm, full)[..., 3, :3, :3]
    u = np.einsum("...ji,...j->...i", R0_3, -np.asarray(needle_dir, dtype=np.float64))  # x_wrist in frame 3
    q4 = np.arctan2(u[..., 1], u[..., 0])
    q5 = np.arctan2(-u[..., 2], np.hypot(u[..., 0], u[..., 1]))
    return np.degrees(np.stack([q4, q5], axis=-1)) - arm.theta_offset_deg[3:]


def analytic_ik(
    arm: ArmDescription, gyro_centre_mm: npt.ArrayLike, needle_dir: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Closed-form elbow-up θ1…θ5, vectorised, each angle moved by 360° into its limits where possible.

    Of the two θ1 branches (reaching out, reaching over; ``position_ik``) the one within all
    joint limits is taken, reaching out when both or neither are.

    Args:
        arm: the arm description.
        gyro_centre_mm: shape (..., 3), desired gyro-centre, base frame, mm.
        needle_dir: shape (..., 3), desired unit needle direction, base frame.

    Returns:
        shape (..., 5), degrees; NaN rows where the gyro-centre is out of reach. Limits are not
        enforced: use ``within_limits`` or ``inverse_kinematics``.
    """
    check_decoupled_structure(arm)
    out, over = (_branch(arm, gyro_centre_mm, needle_dir, flag) for flag in (False, True))
    take_over = within_limits(arm, over) & ~within_limits(arm, out)
    return np.where(take_over[..., None], over, out)


def _branch(
    arm: ArmDescription, gyro_centre_mm: npt.ArrayLike, needle_dir: npt.ArrayLike, reach_over: bool
) -> np.ndarray:
    theta123 = position_ik(arm, gyro_centre_mm, reach_over)
    theta = np.concatenate([theta123, orientation_ik(arm, np.nan_to_num(theta123), needle_dir)], axis=-1)
    theta = np.where(np.isnan(theta123).any(axis=-1, keepdims=True), np.nan, theta)
    return wrap_into_limits(arm, theta)


def wrap_into_limits(
    arm: ArmDescription, theta_deg: npt.ArrayLike, joints: slice = slice(None)
) -> npt.NDArray[np.float64]:
    """Each revolute angle shifted by a multiple of 360° into [lower, upper] where one fits.

    Args:
        arm: the arm description.
        theta_deg: shape (..., k), degrees, for the joints ``joints`` (default all five).
        joints: which joints ``theta_deg`` holds.

    Returns:
        shape (..., k), degrees; angles with no equivalent inside the limits are left as given.
    """
    theta = np.asarray(theta_deg, dtype=np.float64)
    lo, hi = arm.joint_limits_deg[joints, 0], arm.joint_limits_deg[joints, 1]
    shifted = lo + np.mod(theta - lo, 360.0)
    return np.where(shifted <= hi + 1e-9, shifted, theta)


def within_limits(
    arm: ArmDescription, theta_deg: npt.ArrayLike, tol_deg: float = 1e-9, joints: slice = slice(None)
) -> npt.NDArray[np.bool_]:
    """Whether every joint angle lies inside its limits.

    Args:
        arm: the arm description.
        theta_deg: shape (..., k), degrees (NaN counts as outside), for the joints ``joints``.
        tol_deg: slack on each bound, degrees.
        joints: which joints ``theta_deg`` holds (default all five; ``slice(0, 3)`` for θ1…θ3).

    Returns:
        shape (...), bool.
    """
    theta = np.asarray(theta_deg, dtype=np.float64)
    lo, hi = arm.joint_limits_deg[joints, 0], arm.joint_limits_deg[joints, 1]
    return np.all((theta >= lo - tol_deg) & (theta <= hi + tol_deg), axis=-1)


def inverse_kinematics(arm: ArmDescription, gyro_centre_mm: npt.ArrayLike, needle_dir: npt.ArrayLike) -> IKSolution:
    """The joint angles for one desired gyro-centre and needle direction, with reasons if unreachable.

    Args:
        arm: the arm description.
        gyro_centre_mm: shape (3,), desired gyro-centre, base frame, mm.
        needle_dir: shape (3,), desired needle direction, base frame (normalised here).

    Returns:
        The solution; if unreachable, the closest reachable alternative: the gyro-centre nearest
        the request within θ1…θ3's limits, then the needle direction nearest the request there.

    Raises:
        PlannerError: wrong shapes, non-finite values, a zero direction, or an arm the closed-form
            IK does not cover.
    """
    check_decoupled_structure(arm)
    target, direction = _check_request(gyro_centre_mm, needle_dir)
    reasons = _reach_reasons(arm, target)
    theta123 = position_ik(arm, target)
    if not reasons:
        branches = [wrap_into_limits(arm, position_ik(arm, target, f), slice(0, 3)) for f in (False, True)]
        theta123, reasons = min(((t, _limit_reasons(arm, t, range(3))) for t in branches), key=lambda b: len(b[1]))
    if reasons:
        theta123 = _closest_position(arm, target, theta123)
    theta45 = wrap_into_limits(arm, orientation_ik(arm, theta123, direction), slice(3, 5))
    orientation_reasons = _limit_reasons(arm, theta45, range(3, 5), orientation=True)
    if orientation_reasons:
        theta45 = _closest_direction(arm, theta123, direction, theta45)
    theta = np.concatenate([theta123, theta45])
    T = forward_kinematics(arm, theta)
    reached, pointing = gyro_centre(T), needle_direction(T)
    return IKSolution(
        theta_deg=theta,
        reachable=not (reasons or orientation_reasons),
        reasons=tuple(reasons + orientation_reasons),
        gyro_centre_mm=reached,
        needle_direction=pointing,
        position_error_mm=float(np.linalg.norm(reached - target)),
        direction_error_deg=float(angle_between_deg(pointing, direction)),
    )


def angle_between_deg(u: npt.ArrayLike, v: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Angle between direction vectors, accurate near 0 and 180°.

    Args:
        u: shape (..., 3).
        v: shape (..., 3).

    Returns:
        shape (...), degrees.
    """
    u, v = np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, axis=-1)))


def _check_request(gyro_centre_mm: npt.ArrayLike, needle_dir: npt.ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    target = np.asarray(gyro_centre_mm, dtype=np.float64)
    direction = np.asarray(needle_dir, dtype=np.float64)
    if target.shape != (3,) or direction.shape != (3,):
        raise PlannerError(
            "IK request: gyro-centre and needle direction must have shape (3,), "
            f"got {target.shape} and {direction.shape}"
        )
    if not (np.all(np.isfinite(target)) and np.all(np.isfinite(direction))):
        raise PlannerError("IK request: gyro-centre and needle direction must be finite")
    norm = np.linalg.norm(direction)
    if norm < 1e-12:
        raise PlannerError("IK request: the needle direction is a zero vector (entry and target coincide?)")
    return target, direction / norm


def _reach_reasons(arm: ArmDescription, target: np.ndarray) -> list[str]:
    a2, d4 = arm.a_mm[1], arm.d_mm[3]
    distance = float(np.linalg.norm(target - [0.0, 0.0, arm.d_mm[0]]))
    if distance > a2 + d4 + 1e-9:
        return [f"too far: the gyro-centre is {distance:.1f} mm from the shoulder, the arm reaches {a2 + d4:.1f} mm"]
    if distance < abs(a2 - d4) - 1e-9:
        return [
            f"too close: the gyro-centre is {distance:.1f} mm from the shoulder, "
            f"the arm folds to {abs(a2 - d4):.1f} mm at best"
        ]
    return []


def _limit_reasons(arm: ArmDescription, theta: np.ndarray, joints: range, orientation: bool = False) -> list[str]:
    """One sentence per joint of ``joints`` whose angle (``theta`` holds exactly those joints) is beyond its limits."""
    theta = wrap_into_limits(arm, theta, slice(joints.start, joints.stop))
    reasons = []
    for value, j in zip(theta, joints):
        lo, hi = arm.joint_limits_deg[j]
        if not lo - 1e-9 <= value <= hi + 1e-9:
            what = "the needle direction" if orientation else "the gyro-centre"
            reasons.append(
                f"{what} needs {arm.joint_names[j]} = {value:.1f} deg, beyond its range [{lo:g}, {hi:g}]"
                + (" (orientation beyond the wrist's reach)" if orientation else "")
            )
    return reasons


def _closest_position(arm: ArmDescription, target: np.ndarray, theta123: np.ndarray) -> np.ndarray:
    """θ1…θ3 within limits whose gyro-centre is nearest ``target`` (bounded least squares, several starts)."""
    from scipy.optimize import least_squares  # imported here: only an unreachable request needs it

    lo, hi = arm.joint_limits_deg[:3, 0], arm.joint_limits_deg[:3, 1]

    def residual(t: np.ndarray) -> np.ndarray:
        return gyro_centre(forward_kinematics(arm, np.concatenate([t, [0.0, 0.0]]))) - target

    guess = np.clip(np.nan_to_num(theta123), lo, hi)
    reach = np.clip(elbow_cosine(arm, target), -1.0, 1.0)
    relaxed = position_ik(arm, _on_sphere(arm, target, float(reach)))
    starts = [guess, np.clip(np.nan_to_num(relaxed), lo, hi)]
    starts += [lo + f * (hi - lo) for f in (np.array([0.5, 0.25, 0.25]), np.array([0.5, 0.75, 0.75]), np.full(3, 0.5))]
    starts = [np.clip(s, lo + 1e-9, hi - 1e-9) for s in starts]
    fits = [
        fit
        for fit in (least_squares(residual, s, bounds=(lo, hi), xtol=1e-12, ftol=1e-12) for s in starts)
        if converged(fit)
    ]
    if not fits:
        raise ConvergenceError(
            f"the closest reachable gyro-centre to {np.round(target, 1).tolist()} mm: "
            "no start of the bounded fit converged"
        )
    return min(fits, key=lambda r: r.cost).x


def _on_sphere(arm: ArmDescription, target: np.ndarray, D: float) -> np.ndarray:
    """``target`` moved along the ray from the shoulder to the reach sphere of elbow cosine D."""
    shoulder = np.array([0.0, 0.0, arm.d_mm[0]])
    a2, d4 = arm.a_mm[1], arm.d_mm[3]
    radius = np.sqrt(a2**2 + d4**2 + 2.0 * a2 * d4 * D)
    ray = target - shoulder
    norm = np.linalg.norm(ray)
    return shoulder + (ray / norm * radius if norm > 1e-9 else np.array([radius, 0.0, 0.0]))


def _closest_direction(
    arm: ArmDescription, theta123: np.ndarray, direction: np.ndarray, theta45: np.ndarray
) -> np.ndarray:
    """θ4, θ5 within limits whose needle direction is nearest ``direction`` at fixed θ1…θ3."""
    from scipy.optimize import least_squares  # imported here: only an unreachable request needs it

    lo, hi = arm.joint_limits_deg[3:, 0], arm.joint_limits_deg[3:, 1]

    def residual(t: np.ndarray) -> np.ndarray:
        return needle_direction(forward_kinematics(arm, np.concatenate([theta123, t]))) - direction

    start = np.clip(theta45, lo + 1e-9, hi - 1e-9)
    return require_converged(
        least_squares(residual, start, bounds=(lo, hi), xtol=1e-12, ftol=1e-12),
        "the closest reachable needle direction (θ4, θ5)",
    ).x
