"""Do two calibrated views see anything in common? (The viewing frusta must meet in front of both.)

A stereo pair can only triangulate points that both cameras see: points in front of both
sources whose projections fall inside both images. Two calibration files that were swapped,
belong to different rigs, or carry a sign error typically fail this.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.geometry.camera import decompose_projection

Array = npt.NDArray[np.float64]

#: Pixels sampled across each image (per side) and depths sampled along each ray.
GRID = 9
DEPTHS = 64


def common_field_fraction(
    P1: npt.ArrayLike, size1: tuple[int, int], P2: npt.ArrayLike, size2: tuple[int, int]
) -> float:
    """The fraction of sampled rays of view 1 along which some point lies in front of view 2 inside its image.

    Rays through a GRID x GRID grid of view 1's image are sampled at depths from 1 % to 20 times
    the distance between the two sources (geometric steps, all in front of source 1).

    Args:
        P1, P2: shape (3, 4), world mm -> corrected pixels.
        size1, size2: (width, height) of the two images, px.

    Returns:
        a number in [0, 1]; 0 when the views look at nothing in common.
    """
    K1, R1, C1 = decompose_projection(P1)
    _, _, C2 = decompose_projection(P2)
    P2 = np.asarray(P2, dtype=np.float64)
    if np.linalg.det(P2[:, :3]) < 0:
        P2 = -P2
    u, v = np.meshgrid(np.linspace(0, size1[0] - 1, GRID), np.linspace(0, size1[1] - 1, GRID))
    pixels = np.column_stack([u.ravel(), v.ravel(), np.ones(u.size)])
    rays = (R1.T @ np.linalg.solve(K1, pixels.T)).T  # world directions, unit depth along the axis of view 1
    baseline = max(float(np.linalg.norm(C2 - C1)), 1e-9)
    depths = baseline * np.geomspace(0.01, 20.0, DEPTHS)
    X = C1 + rays[:, None, :] * depths[None, :, None]  # rays x depths x 3
    h = X @ P2[:, :3].T + P2[:, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        x, y = h[..., 0] / h[..., 2], h[..., 1] / h[..., 2]
    seen = (h[..., 2] > 0) & (x >= -0.5) & (x <= size2[0] - 0.5) & (y >= -0.5) & (y <= size2[1] - 0.5)
    return float(np.mean(seen.any(axis=1)))


def check_common_field(P1, size1, P2, size2, names: tuple[str, str] = ("view 1", "view 2")) -> None:
    """Raise PlannerError when the two views look at nothing in common (``common_field_fraction`` 0 both ways)."""
    if common_field_fraction(P1, size1, P2, size2) == 0.0 and common_field_fraction(P2, size2, P1, size1) == 0.0:
        raise PlannerError(
            f"the calibrations of {names[0]!r} and {names[1]!r} look at nothing in common: no point in front of both "
            "sources projects inside both images (swapped or foreign calibration files?)"
        )
