"""The arm as the surgeon can set it: joint angles chosen on the LCD's reading grid (beyond thesis 7.4.4).

The surgeon turns each joint until its LCD shows the planned reading. The readings lie on a grid
``zero + k * step`` per joint (``nearest_on_grid``), and the true angle then lies anywhere within
that count. Rounding each IK angle to its nearest reading on its own wastes accuracy: the five
roundings each move the needle line, and some neighbouring combination of readings can pass much
closer to the entry and the target.

So the planner searches (``readout_aware_setting``): IK for gyro-centres placed along the
entry -> target line at offsets within ``offset_range_mm`` of the requested one; for each, the
nearest readings and their one-count neighbours on every joint (3^5 combinations); the needle
line of each combination at its counts' centres by forward kinematics; and keeps the combination
whose line passes closest to the entry and the target (the worse of the two misses), among those
within the joint limits and with the gyro-centre within the offset range before the entry.
``rounded_setting`` is the plain rounding, for comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.arm.inverse_kinematics import inverse_kinematics, within_limits
from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_mapping import nearest_on_grid
from planner3d.errors import PlannerError

Array = npt.NDArray[np.float64]

#: Default half-width of the gyro-centre offsets searched around the requested one, mm
#: (the case field ``gyro_offset_range_mm`` overrides it).
GYRO_OFFSET_RANGE_MM = 10.0
#: Spacing of the gyro-centre offsets searched, mm: a 1 mm move of the gyro-centre turns θ1…θ3
#: by ~0.2° at the arm's reach, less than one 10-bit count, so the one-count neighbours of
#: adjacent offsets overlap and no reading combination in the range is skipped.
OFFSET_SPACING_MM = 1.0
#: Slack on the offset range, mm: one count moves the gyro-centre along the line by a fraction of
#: a millimetre, so a range of 0 still admits the readings nearest the requested gyro-centre.
OFFSET_SLACK_MM = 0.5

#: (243, 5): every combination of one count down, none, one count up on the five joints.
_NEIGHBOURS = np.stack(np.meshgrid(*[(-1.0, 0.0, 1.0)] * 5, indexing="ij"), axis=-1).reshape(-1, 5)


@dataclass(frozen=True, eq=False)
class ReadoutSetting:
    """One way of setting the arm by its LCD, and where its needle line goes.

    Attributes:
        theta_deg: shape (5,), the LCD readings to set θ1…θ5 to, degrees (on the reading grid).
        gyro_centre_mm: shape (3,), the gyro-centre at those readings (counts' centres), base mm.
        needle_direction: shape (3,), the unit direction the tip advances along, base frame.
        gyro_offset_mm: the entry's distance from the gyro-centre along the needle, mm.
        insertion_depth_mm: gyro-centre to the target's foot on the needle line, mm.
        entry_miss_mm, target_miss_mm: distance of the entry / target from the needle line, mm
            (the miss from the read-out's quantisation alone, the planned points taken as exact).
    """

    theta_deg: Array
    gyro_centre_mm: Array
    needle_direction: Array
    gyro_offset_mm: float
    insertion_depth_mm: float
    entry_miss_mm: float
    target_miss_mm: float

    def to_dict(self) -> dict:
        """JSON-ready figures (mm, degrees)."""
        return {
            "joint_angles_deg": self.theta_deg.tolist(),
            "gyro_offset_mm": self.gyro_offset_mm,
            "insertion_depth_mm": self.insertion_depth_mm,
            "predicted_miss_mm": {"entry": self.entry_miss_mm, "target": self.target_miss_mm},
        }


def needle_lines(arm: ArmDescription, theta_deg: npt.ArrayLike) -> tuple[Array, Array]:
    """The needle lines of joint-angle sets.

    Args:
        theta_deg: shape (K, 5), degrees.

    Returns:
        (gyro-centres (K, 3), unit tip directions (K, 3)): the wrist frame's origin and its -x axis
        (thesis 5.1), base frame.
    """
    T_base_wrist = forward_kinematics(arm, np.atleast_2d(theta_deg))
    return T_base_wrist[:, :3, 3], -T_base_wrist[:, :3, 0]


def line_misses(origin: Array, direction: Array, points: Array) -> tuple[Array, Array]:
    """Perpendicular distances of points from lines, and their positions along them.

    Args:
        origin: shape (K, 3), a point of each line.
        direction: shape (K, 3), unit directions.
        points: shape (P, 3).

    Returns:
        (distances (K, P), signed positions along each line from its origin (K, P)), in the units in.
    """
    v = points[None, :, :] - origin[:, None, :]
    along = np.einsum("kpi,ki->kp", v, direction)
    perpendicular = v - along[..., None] * direction[:, None, :]
    return np.sqrt(np.einsum("kpi,kpi->kp", perpendicular, perpendicular)), along


def rounded_setting(
    arm: ArmDescription,
    theta_deg: npt.ArrayLike,
    grid_point_deg: npt.ArrayLike,
    step_deg: npt.ArrayLike,
    entry_mm: npt.ArrayLike,
    target_mm: npt.ArrayLike,
) -> ReadoutSetting:
    """Each joint angle rounded to its nearest LCD reading on its own (the plain way).

    Args:
        theta_deg: shape (5,), joint angles (e.g. IK's), degrees.
        grid_point_deg: shape (5,), any reading of the LCD (e.g. the angles read at imaging): fixes
            the grid's shift per joint.
        step_deg: shape (5,), one count, degrees.
        entry_mm, target_mm: shape (3,), the planned points, base frame, mm.
    """
    readings = nearest_on_grid(theta_deg, grid_point_deg, step_deg)[None]
    return _setting(arm, readings, 0, np.asarray(entry_mm, dtype=np.float64), np.asarray(target_mm, dtype=np.float64))


def readout_aware_setting(
    arm: ArmDescription,
    entry_mm: npt.ArrayLike,
    target_mm: npt.ArrayLike,
    gyro_offset_mm: float,
    grid_point_deg: npt.ArrayLike,
    step_deg: npt.ArrayLike,
    offset_range_mm: float = GYRO_OFFSET_RANGE_MM,
) -> ReadoutSetting | None:
    """The LCD readings whose needle line passes closest to entry and target (module docstring).

    Args:
        entry_mm, target_mm: shape (3,), the planned points, base frame, mm.
        gyro_offset_mm: the requested gyro-centre distance before the entry, mm (>= 0).
        grid_point_deg: shape (5,), any reading of the LCD (the angles read at imaging).
        step_deg: shape (5,), one count per joint, degrees (> 0).
        offset_range_mm: gyro-centre offsets within +- this of the requested one are allowed (>= 0).

    Returns:
        The best setting, or None when no gyro-centre in the range is reachable within the joint
        limits (the caller keeps IK's closest alternative, rounded).

    Raises:
        PlannerError: entry and target coincide, or a step / range out of bounds.
    """
    entry, target = np.asarray(entry_mm, dtype=np.float64), np.asarray(target_mm, dtype=np.float64)
    step, grid = np.asarray(step_deg, dtype=np.float64), np.asarray(grid_point_deg, dtype=np.float64)
    axis = target - entry
    length = float(np.linalg.norm(axis))
    if length < 1e-6:  # mm: one point up to rounding (the planner refuses < MIN_ENTRY_TARGET_MM before)
        raise PlannerError("entry and target coincide: no needle direction to set")
    if not np.all(step > 0) or not np.isfinite(offset_range_mm) or offset_range_mm < 0:
        raise PlannerError(
            f"read-out search: steps must be > 0 and the offset range >= 0, got {step.tolist()}, {offset_range_mm}"
        )
    direction = axis / length
    low, high = max(gyro_offset_mm - offset_range_mm, 0.0), gyro_offset_mm + offset_range_mm
    count = int(np.floor((high - low) / OFFSET_SPACING_MM)) + 1
    offsets = np.unique(np.concatenate([[gyro_offset_mm], np.linspace(low, high, max(count, 1))]))
    solutions = [inverse_kinematics(arm, entry - offset * direction, direction) for offset in offsets]
    centres = [nearest_on_grid(ik.theta_deg, grid, step) for ik in solutions if ik.reachable]
    if not centres:
        return None
    candidates = np.unique(np.concatenate([c[None] + _NEIGHBOURS * step for c in centres]).round(9), axis=0)
    candidates = candidates[within_limits(arm, candidates)]
    if len(candidates) == 0:
        return None
    origin, tip = needle_lines(arm, candidates)
    miss, along = line_misses(origin, tip, np.array([entry, target]))
    achieved = along[:, 0]  # the entry's distance from the gyro-centre along the line
    allowed = (achieved >= low - OFFSET_SLACK_MM) & (achieved <= high + OFFSET_SLACK_MM) & (along[:, 1] > achieved)
    if not np.any(allowed):
        return None
    worst = np.where(allowed, miss.max(axis=1), np.inf)
    return _setting(arm, candidates, int(np.argmin(worst)), entry, target)


def _setting(arm: ArmDescription, candidates: Array, index: int, entry: Array, target: Array) -> ReadoutSetting:
    theta = candidates[index]
    origin, tip = needle_lines(arm, theta[None])
    miss, along = line_misses(origin, tip, np.array([entry, target]))
    return ReadoutSetting(
        theta_deg=theta,
        gyro_centre_mm=origin[0],
        needle_direction=tip[0],
        gyro_offset_mm=float(along[0, 0]),
        insertion_depth_mm=float(along[0, 1]),
        entry_miss_mm=float(miss[0, 0]),
        target_miss_mm=float(miss[0, 1]),
    )
