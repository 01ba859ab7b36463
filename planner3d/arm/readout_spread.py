"""What the LCD's resolution leaves of the needle's aim, whatever the vision (beyond thesis 7.4.4).

The plan is made with the angles read off the LCD at imaging, and the surgeon sets the readings
it gives. Each read angle stands for any true angle within its count, and each set reading is
reached anywhere within its count; neither is known more finely. So even with perfect images
the needle as set misses: the base pose is estimated through the read imaging angles
(``T_base_wrist = FK(reading)``, thesis 5.3), the arm is set through the true ones.

Here each of the ten angles (five read at imaging, five set) is taken uniformly within its count,
independently, and the set needle line is found by forward kinematics in the plan's base frame:

    line = FK(r_img) FK(r_img + u_img)^-1 FK(r_set + u_set),   u ~ U(-step/2, step/2)

and its distance from the planned entry and target gives the spread of the miss from the
read-out alone: what to expect at this read-out and this pose, and the floor that a second
targeting round (``workflow.verify``) cannot get under either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.readout_setting import line_misses
from planner3d.geometry.transforms import invert_rigid

Array = npt.NDArray[np.float64]

#: Samples of the ten count offsets (a p95 to about 3 %).
SAMPLES = 2000
#: The sampling is fixed (the same plan always reports the same spread).
SEED = 7


@dataclass(frozen=True)
class ReadoutSpread:
    """The miss from the read-out alone, mm: median and 95th percentile at the entry and the target."""

    entry_median_mm: float
    entry_p95_mm: float
    target_median_mm: float
    target_p95_mm: float

    def to_dict(self) -> dict:
        """JSON-ready (mm)."""
        return {
            "entry": {"median": self.entry_median_mm, "p95": self.entry_p95_mm},
            "target": {"median": self.target_median_mm, "p95": self.target_p95_mm},
        }


def readout_spread(
    arm: ArmDescription,
    theta_read_deg: npt.ArrayLike,
    theta_set_deg: npt.ArrayLike,
    step_deg: npt.ArrayLike,
    entry_base_mm: npt.ArrayLike,
    target_base_mm: npt.ArrayLike,
    samples: int = SAMPLES,
) -> ReadoutSpread:
    """The miss of the arm as set from the read-out's resolution alone (module docstring).

    Args:
        theta_read_deg: shape (5,), the angles read at imaging (the plan's base frame is FK of them).
        theta_set_deg: shape (5,), the readings to set.
        step_deg: shape (5,), one count per joint, degrees.
        entry_base_mm, target_base_mm: shape (3,), the planned points in the plan's base frame.
        samples: Monte Carlo samples.
    """
    read, wanted = np.asarray(theta_read_deg, dtype=np.float64), np.asarray(theta_set_deg, dtype=np.float64)
    step = np.asarray(step_deg, dtype=np.float64)
    rng = np.random.default_rng(SEED)
    u_read, u_set = (rng.uniform(-0.5, 0.5, (samples, 5)) * step for _ in range(2))
    T_read = forward_kinematics(arm, read)
    T_true_read = forward_kinematics(arm, read + u_read)  # (S, 4, 4)
    T_set = forward_kinematics(arm, wanted + u_set)
    T = T_read @ invert_rigid(T_true_read) @ T_set
    miss, _ = line_misses(T[:, :3, 3], -T[:, :3, 0], np.array([entry_base_mm, target_base_mm], dtype=np.float64))
    (em, ep), (tm, tp) = (np.percentile(miss[:, k], [50, 95]) for k in (0, 1))
    return ReadoutSpread(float(em), float(ep), float(tm), float(tp))
