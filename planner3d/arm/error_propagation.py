"""How the joint read-out step moves the gyro-centre and the needle (thesis Appendix B.1.1, Section 7.4.4).

A joint read to the nearest step of its converter is off by δθ_i, uniform in [−step_i/2, step_i/2]
(σ_i = step_i/√12). To first order the gyro-centre moves by J_pos δθ and the needle direction
turns by |J_dir δθ| (radians), from the arm's geometric Jacobian.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS, ArmDescription
from planner3d.arm.kinematics import frame_poses


@dataclass(frozen=True, eq=False)
class ReadoutError:
    """Effect of the read-out quantisation at one pose, for a point ``depth_mm`` along the needle.

    Attributes:
        step_deg: shape (5,), the read-out step of each joint, degrees.
        depth_mm: distance of the point from the gyro-centre along the needle, mm (0: the gyro-centre).
        worst_position_mm: largest displacement of the point over all joint errors within ±step/2, mm.
        rms_position_mm: RMS displacement for independent uniform errors (σ = step/√12), mm.
        worst_direction_deg: largest turn of the needle direction, degrees.
        rms_direction_deg: RMS turn of the needle direction, degrees.
        per_joint_position_mm: shape (5,), displacement of the point from a half step of each joint alone, mm.
    """

    step_deg: npt.NDArray[np.float64]
    depth_mm: float
    worst_position_mm: float
    rms_position_mm: float
    worst_direction_deg: float
    rms_direction_deg: float
    per_joint_position_mm: npt.NDArray[np.float64]


def jacobians(arm: ArmDescription, theta_deg: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Geometric Jacobians of the gyro-centre and of the needle direction.

    Joint i turns about z_{i-1} through o_{i-1}, so ∂p/∂θ_i = z_{i-1} × (p − o_{i-1}) and
    ∂n/∂θ_i = z_{i-1} × n for the gyro-centre p and the needle direction n (Spong et al.).

    Args:
        arm: the arm description.
        theta_deg: shape (..., 5), joint angles, degrees.

    Returns:
        (J_pos, J_dir): shapes (..., 3, 5) in mm per radian and (unit vector) per radian.
    """
    poses = frame_poses(arm, theta_deg)
    axes, origins = poses[..., :N_JOINTS, :3, 2], poses[..., :N_JOINTS, :3, 3]
    p = poses[..., N_JOINTS, :3, 3]
    n = -poses[..., N_JOINTS, :3, 0]
    J_pos = np.cross(axes, p[..., None, :] - origins)
    J_dir = np.cross(axes, np.broadcast_to(n[..., None, :], axes.shape))
    return np.swapaxes(J_pos, -1, -2), np.swapaxes(J_dir, -1, -2)


def readout_error(
    arm: ArmDescription, theta_deg: npt.ArrayLike, step_deg: npt.ArrayLike, depth_mm: float = 0.0
) -> ReadoutError:
    """Worst-case and RMS effect of the read-out step at one pose (first order).

    Args:
        arm: the arm description.
        theta_deg: shape (5,), the pose, degrees.
        step_deg: shape (5,), read-out step per joint, degrees (``ReadoutMapping.step_deg``).
        depth_mm: the point of interest, this far from the gyro-centre along the needle
            (e.g. the needle tip at the target), mm.

    Returns:
        The figures; the worst case is exact for the linear model (the maximum of |J δ| over
        the box |δ_i| ≤ step_i/2 is at one of its 32 corners).
    """
    J_pos, J_dir = jacobians(arm, theta_deg)
    J_point = J_pos + depth_mm * J_dir
    half = np.radians(np.asarray(step_deg, dtype=np.float64)) / 2.0
    sigma = 2.0 * half / np.sqrt(12.0)
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=N_JOINTS))) * half  # (32, 5)
    return ReadoutError(
        step_deg=np.asarray(step_deg, dtype=np.float64),
        depth_mm=float(depth_mm),
        worst_position_mm=float(np.linalg.norm(corners @ J_point.T, axis=1).max()),
        rms_position_mm=float(np.sqrt(np.sum((J_point * sigma) ** 2))),
        worst_direction_deg=float(np.degrees(np.linalg.norm(corners @ J_dir.T, axis=1).max())),
        rms_direction_deg=float(np.degrees(np.sqrt(np.sum((J_dir * sigma) ** 2)))),
        per_joint_position_mm=np.linalg.norm(J_point, axis=0) * half,
    )
