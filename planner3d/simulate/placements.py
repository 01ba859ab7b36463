"""A second placement of the calibration object on the bed (issue 21.3): the truth of the move.

The C-arm stays at each calibration pose; the object is turned on the bed about the bed's normal
through its middle and slid along the bed. The move is the truth a two-placement calibration
(``geometry.placements``) must recover.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

Array = npt.NDArray[np.float64]

#: The simulator's second placement: a turn about the bed's normal, degrees, and a slide in the
#: bed's plane (along its x and y), mm; small enough to keep the object inside the viewing circle.
TURN_DEG = 30.0
SLIDE_MM = (15.0, 10.0)


def second_placement(
    centres_mm: npt.ArrayLike,
    T_world_bed: npt.ArrayLike,
    turn_deg: float = TURN_DEG,
    slide_mm: tuple[float, float] = SLIDE_MM,
) -> Array:
    """(4, 4) pose of the moved object in the world (= first placement) frame, mm.

    Args:
        centres_mm: shape (N, 3), the object's sphere centres at the first placement (world), mm.
        T_world_bed: shape (4, 4), the bed frame (z: its normal) in the world frame.
        turn_deg: the turn about the bed's normal through the spheres' middle, degrees.
        slide_mm: the slide along the bed's x and y, mm.
    """
    bed = np.asarray(T_world_bed, dtype=np.float64)
    middle = np.asarray(centres_mm, dtype=np.float64).mean(axis=0)
    R = Rotation.from_rotvec(np.radians(turn_deg) * bed[:3, 2]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = middle - R @ middle + slide_mm[0] * bed[:3, 0] + slide_mm[1] * bed[:3, 1]
    return T
