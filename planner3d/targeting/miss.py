"""The needle line as set, and how far it misses a point (thesis 7.2: does the needle pass the washers?).

The needle is a line through the gyro-centre (the wrist frame's origin) advancing along -x of
the wrist frame (thesis 5.2.2, hardware README). Given the wrist frame in the world, from a
registration of the wrist markers or from the base pose and the forward kinematics of the set
angles, these functions give that line and its miss distance at points and at washer planes.
Convention: ``T_a_b`` (4, 4) maps points in frame b to frame a; mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.arm.kinematics import forward_kinematics
from planner3d.errors import DegenerateConfigurationError, PlannerError

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class NeedleLine:
    """A needle line: ``origin_mm`` (3,) the gyro-centre, ``direction`` (3,) unit, the way the tip advances."""

    origin_mm: Array
    direction: Array


def needle_line_from_wrist(T_world_wrist: npt.ArrayLike) -> NeedleLine:
    """The needle line of a wrist frame: origin the gyro-centre, direction -x_wrist.

    Args:
        T_world_wrist: shape (4, 4), the wrist frame in the world, mm.

    Returns:
        the line in the world frame.
    """
    T = np.asarray(T_world_wrist, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise PlannerError(f"T_world_wrist must be a finite (4, 4) transform, got shape {T.shape}")
    x = T[:3, 0]
    norm = float(np.linalg.norm(x))
    if norm < 1e-9:
        raise DegenerateConfigurationError("T_world_wrist has a zero x axis: the needle direction is undefined")
    return NeedleLine(T[:3, 3].copy(), -x / norm)


def set_needle_line(arm: ArmDescription, T_world_base: npt.ArrayLike, theta_deg: npt.ArrayLike) -> NeedleLine:
    """The needle line in the world of an arm whose base is at ``T_world_base``, set to ``theta_deg``.

    Args:
        arm: the arm description.
        T_world_base: shape (4, 4), the base frame in the world, mm.
        theta_deg: shape (5,), the joint angles θ1…θ5 the arm really has, degrees.

    Returns:
        the line (``forward_kinematics`` then ``needle_line_from_wrist``).
    """
    return needle_line_from_wrist(np.asarray(T_world_base, dtype=np.float64) @ forward_kinematics(arm, theta_deg))


def miss_distance(line: NeedleLine, points_mm: npt.ArrayLike) -> Array:
    """Perpendicular distance of each point from the (infinite) needle line.

    Args:
        line: the needle line.
        points_mm: shape (N, 3) or (3,), mm.

    Returns:
        shape (N,) (or a 0-d array for one point), mm.
    """
    X = np.asarray(points_mm, dtype=np.float64)
    if X.shape[-1:] != (3,):
        raise PlannerError(f"points must have shape (N, 3) or (3,), got {X.shape}")
    v = X - line.origin_mm
    along = v @ line.direction
    return np.linalg.norm(v - along[..., None] * line.direction, axis=-1)


def plane_crossing_offset(line: NeedleLine, centre_mm: npt.ArrayLike, normal: npt.ArrayLike) -> float:
    """Distance, within a plane, from ``centre_mm`` to where the needle line crosses that plane.

    For a washer (centre and axis), the needle passes its hole when this is below the inner
    radius (thesis 7.2.1's success test, for an infinitely thin needle).

    Args:
        line: the needle line.
        centre_mm: shape (3,), a point of the plane (the washer's centre), mm.
        normal: shape (3,), the plane's normal (the washer's axis), any length.

    Returns:
        the in-plane offset, mm; ``inf`` if the line runs parallel to the plane.
    """
    c = np.asarray(centre_mm, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    cos = float(line.direction @ n)
    if abs(cos) < 1e-12:
        return float("inf")
    crossing = line.origin_mm + ((c - line.origin_mm) @ n / cos) * line.direction
    return float(np.linalg.norm(crossing - c))
