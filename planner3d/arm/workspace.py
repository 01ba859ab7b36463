"""The reachable gyro-centre volume against the 300 mm half-sphere of specification 8.iii (thesis B.1.2).

Where the half-sphere sits is not fixed by the thesis ("a large patient's abdomen", of which the arm
covers one half, the other half being reached from the other side of the bed). Here it is a dome
of radius 300 mm on the bed surface, which is taken at the base frame's z = 0 (the base plate lies
on the bed rail), centred 300 mm in front of joint 1 (x_base = 300 mm, y_base = 0): the patient's
midline, so the dome's near edge reaches the base. Both are arguments.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.arm.inverse_kinematics import (
    analytic_ik,
    check_decoupled_structure,
    position_ik,
    within_limits,
    wrap_into_limits,
)

DOME_RADIUS_MM = 300.0
DOME_CENTRE_MM = (300.0, 0.0, 0.0)


@dataclass(frozen=True)
class Coverage:
    """How much of the half-sphere the gyro-centre can reach.

    Attributes:
        fraction: reachable share of the dome's volume (any needle direction).
        near_half_fraction: the same for the half nearer the base (x ≤ dome centre), the half
            the thesis expects one arm to cover.
        vertical_needle_fraction: share of the dome reachable with the needle pointing straight
            down (θ4, θ5 within limits too).
        spacing_mm: grid spacing of the estimate, mm.
        samples: grid points inside the dome.
    """

    fraction: float
    near_half_fraction: float
    vertical_needle_fraction: float
    spacing_mm: float
    samples: int


def reachable(arm: ArmDescription, gyro_centre_mm: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Whether each point can be the gyro-centre with θ1…θ3 within their limits (elbow-up, either θ1 branch).

    Args:
        arm: the arm description.
        gyro_centre_mm: shape (..., 3), base frame, mm.

    Returns:
        shape (...), bool.
    """
    check_decoupled_structure(arm)
    ok = np.zeros(np.shape(gyro_centre_mm)[:-1], dtype=bool)
    for reach_over in (False, True):
        theta = wrap_into_limits(arm, position_ik(arm, gyro_centre_mm, reach_over), slice(0, 3))
        ok |= within_limits(arm, theta, joints=slice(0, 3))
    return ok


def dome_grid(
    spacing_mm: float, centre_mm: npt.ArrayLike = DOME_CENTRE_MM, radius_mm: float = DOME_RADIUS_MM
) -> np.ndarray:
    """Cell centres of a cubic grid inside the half-sphere z ≥ centre_z, shape (N, 3), mm."""
    n = int(np.ceil(radius_mm / spacing_mm))
    axis = (np.arange(-n, n) + 0.5) * spacing_mm
    x, y, z = np.meshgrid(axis, axis, axis[axis > 0], indexing="ij")
    offsets = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    return offsets[np.linalg.norm(offsets, axis=1) <= radius_mm] + np.asarray(centre_mm, dtype=np.float64)


def dome_coverage(
    arm: ArmDescription,
    spacing_mm: float = 5.0,
    centre_mm: npt.ArrayLike = DOME_CENTRE_MM,
    radius_mm: float = DOME_RADIUS_MM,
) -> Coverage:
    """The reachable share of the half-sphere, on a grid of ``spacing_mm``.

    Args:
        arm: the arm description.
        spacing_mm: grid spacing, mm (5 mm: about 450 000 points).
        centre_mm: shape (3,), the dome's centre on the bed surface, base frame, mm.
        radius_mm: the dome's radius, mm.
    """
    points = dome_grid(spacing_mm, centre_mm, radius_mm)
    ok = reachable(arm, points)
    near = points[:, 0] <= np.asarray(centre_mm, dtype=np.float64)[0]
    down = np.broadcast_to([0.0, 0.0, -1.0], points.shape)
    vertical = within_limits(arm, analytic_ik(arm, points, down))
    return Coverage(
        fraction=float(ok.mean()),
        near_half_fraction=float(ok[near].mean()),
        vertical_needle_fraction=float(vertical.mean()),
        spacing_mm=float(spacing_mm),
        samples=int(points.shape[0]),
    )


def workspace_picture(
    arm: ArmDescription,
    mm_per_px: float = 2.0,
    centre_mm: npt.ArrayLike = DOME_CENTRE_MM,
    radius_mm: float = DOME_RADIUS_MM,
    coverage: Coverage | None = None,
) -> npt.NDArray[np.uint8]:
    """Two sections of the workspace, side (y = 0) and top (z = dome centre + radius/3), as a BGR image.

    Green: reachable and inside the dome; red: inside the dome but unreachable; grey: reachable
    outside the dome. The dome's outline is blue; thin lines mark the base axis (x = 0, black) and
    the bed surface (z = 0) or y = 0 (grey).

    Returns:
        shape (H, W, 3), uint8.
    """
    centre = np.asarray(centre_mm, dtype=np.float64)
    reach = arm.a_mm[1] + arm.d_mm[3]
    x_hi = max(reach, centre[0] + radius_mm) + 20.0
    lo = np.array([min(-reach, centre[0] - radius_mm) - 20.0, min(arm.d_mm[0] - reach, centre[2]) - 20.0])
    hi = np.array([x_hi, max(arm.d_mm[0] + reach, centre[2] + radius_mm) + 20.0])
    y_extent = max(reach, abs(centre[1]) + radius_mm) + 20.0
    side = _section(
        arm,
        mm_per_px,
        lo,
        hi,
        lambda u, v: np.stack([u, np.zeros_like(u), v], -1),
        lambda u, v: (v >= centre[2]) & (np.hypot(u - centre[0], v - centre[2]) <= radius_mm),
    )
    z_cut = centre[2] + radius_mm / 3.0
    r_cut = np.sqrt(radius_mm**2 - (z_cut - centre[2]) ** 2)
    top = _section(
        arm,
        mm_per_px,
        np.array([lo[0], -y_extent]),
        np.array([x_hi, y_extent]),
        lambda u, v: np.stack([u, v, np.full_like(u, z_cut)], -1),
        lambda u, v: np.hypot(u - centre[0], v - centre[1]) <= r_cut,
    )
    height = max(side.shape[0], top.shape[0]) + 80
    picture = np.full((height, side.shape[1] + top.shape[1] + 30, 3), 255, np.uint8)
    picture[40 : 40 + side.shape[0], : side.shape[1]] = side
    picture[40 : 40 + top.shape[0], side.shape[1] + 30 :] = top
    cv2.putText(
        picture,
        "side section y = 0 (x right, z up)",
        (10, 25),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.55,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    cv2.putText(
        picture,
        f"top section z = {z_cut:.0f} mm (x right, y up)",
        (side.shape[1] + 40, 25),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.55,
        (0, 0, 0),
        1,
        cv2.LINE_AA,
    )
    if coverage is not None:
        text = (
            f"{radius_mm:.0f} mm half-sphere at ({centre[0]:.0f}, {centre[1]:.0f}, {centre[2]:.0f}) mm: "
            f"{100 * coverage.fraction:.1f}% reachable, near half {100 * coverage.near_half_fraction:.1f}%, "
            f"with vertical needle {100 * coverage.vertical_needle_fraction:.1f}%"
        )
        cv2.putText(picture, text, (10, height - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return picture


def _section(arm: ArmDescription, mm_per_px: float, lo: np.ndarray, hi: np.ndarray, to_3d, in_dome) -> np.ndarray:
    """One section image: rows run from hi[1] down to lo[1] (mm), columns from lo[0] to hi[0].

    ``to_3d(u, v)`` gives base-frame points (..., 3) of the section's coordinates; ``in_dome(u, v)``
    says which lie inside the half-sphere.
    """
    u = np.arange(lo[0], hi[0], mm_per_px) + mm_per_px / 2
    v = np.arange(hi[1], lo[1], -mm_per_px) - mm_per_px / 2
    U, V = np.meshgrid(u, v)
    ok = reachable(arm, to_3d(U, V))
    dome = in_dome(U, V)
    image = np.full(U.shape + (3,), 255, np.uint8)
    image[ok & ~dome] = (200, 200, 200)
    image[ok & dome] = (80, 190, 80)
    image[~ok & dome] = (80, 80, 230)

    def px(x: float, y: float) -> tuple[int, int]:
        return int(round((x - lo[0]) / mm_per_px)), int(round((hi[1] - y) / mm_per_px))

    outline = np.uint8(dome) * 255
    contours, _ = cv2.findContours(outline, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(image, contours, -1, (200, 60, 0), 2)
    cv2.line(image, px(lo[0], 0), px(hi[0], 0), (120, 120, 120), 1)
    cv2.line(image, px(0, lo[1]), px(0, hi[1]), (0, 0, 0), 1)
    return image
