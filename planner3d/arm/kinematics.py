"""Forward kinematics of the arm from its DH table (thesis Appendix B.3, eq. B.4-B.6).

Convention: ``T_a_b`` (4, 4) maps points in frame b to frame a (``P_a = T_a_b @ P_b``); lengths
in mm, joint angles at the edges in degrees. Frame 0 is the base, frame 5 the wrist (origin at
the gyro-centre, the needle advancing along -x_wrist).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS, ArmDescription
from planner3d.errors import PlannerError


def dh_transform(
    theta_rad: npt.ArrayLike, d: npt.ArrayLike, a: npt.ArrayLike, alpha_rad: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """One DH link transform T_{i-1}_i = Rot_z(θ) · Trans_z(d) · Trans_x(a) · Rot_x(α) (thesis eq. B.4-B.6).

    Args:
        theta_rad: shape (...), rotation about z_{i-1}, radians (joint variable plus offset).
        d: shape (...) or scalar, offset along z_{i-1} (length unit of the result, mm here).
        a: shape (...) or scalar, length along x_i.
        alpha_rad: shape (...) or scalar, twist about x_i, radians.

    Returns:
        shape (..., 4, 4), the pose of frame i in frame i-1 (all inputs broadcast together).
    """
    theta, d, a, alpha = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (theta_rad, d, a, alpha_rad)))
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    T = np.zeros(theta.shape + (4, 4))
    T[..., 0, 0], T[..., 0, 1], T[..., 0, 2], T[..., 0, 3] = ct, -st * ca, st * sa, a * ct
    T[..., 1, 0], T[..., 1, 1], T[..., 1, 2], T[..., 1, 3] = st, ct * ca, -ct * sa, a * st
    T[..., 2, 1], T[..., 2, 2], T[..., 2, 3] = sa, ca, d
    T[..., 3, 3] = 1.0
    return T


def link_transforms(arm: ArmDescription, theta_deg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The five link transforms T_{i-1}_i at the given joint angles.

    Args:
        arm: the arm description.
        theta_deg: shape (..., 5), the DH joint variables θ1…θ5, degrees.

    Returns:
        shape (..., 5, 4, 4); entry i is the pose of frame i+1 in frame i, mm.
    """
    theta = _check_angles(theta_deg)
    return dh_transform(np.radians(theta + arm.theta_offset_deg), arm.d_mm, arm.a_mm, np.radians(arm.alpha_deg))


def frame_poses(arm: ArmDescription, theta_deg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Poses of DH frames 0…5 in the base frame (T_0_i = T_0_1 · … · T_{i-1}_i).

    Args:
        arm: the arm description.
        theta_deg: shape (..., 5), joint variables, degrees.

    Returns:
        shape (..., 6, 4, 4); entry 0 is the identity (base), entry 5 is T_base_wrist; mm.
    """
    links = link_transforms(arm, theta_deg)
    poses = np.empty(links.shape[:-3] + (N_JOINTS + 1, 4, 4))
    poses[..., 0, :, :] = np.eye(4)
    for i in range(N_JOINTS):
        poses[..., i + 1, :, :] = poses[..., i, :, :] @ links[..., i, :, :]
    return poses


def forward_kinematics(arm: ArmDescription, theta_deg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """T_base_wrist: the wrist frame (frame 5, origin at the gyro-centre) in the base frame.

    Args:
        arm: the arm description.
        theta_deg: shape (..., 5), joint variables, degrees.

    Returns:
        shape (..., 4, 4), mm.
    """
    return frame_poses(arm, theta_deg)[..., N_JOINTS, :, :]


def gyro_centre(T_base_wrist: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The gyro-centre (origin of the wrist frame) in the base frame.

    Args:
        T_base_wrist: shape (..., 4, 4).

    Returns:
        shape (..., 3), mm.
    """
    return np.asarray(T_base_wrist, dtype=np.float64)[..., :3, 3]


def needle_direction(T_base_wrist: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The needle's unit direction, −x of the wrist frame (hardware README), in the base frame.

    Args:
        T_base_wrist: shape (..., 4, 4).

    Returns:
        shape (..., 3), unit vectors.
    """
    return -np.asarray(T_base_wrist, dtype=np.float64)[..., :3, 0]


def _check_angles(theta_deg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    theta = np.asarray(theta_deg, dtype=np.float64)
    if theta.ndim < 1 or theta.shape[-1] != N_JOINTS:
        raise PlannerError(f"joint angles must have shape (..., {N_JOINTS}) (θ1…θ5 in degrees), got {theta.shape}")
    if not np.all(np.isfinite(theta)):
        raise PlannerError("joint angles must be finite numbers (degrees)")
    return theta
