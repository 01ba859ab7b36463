"""Analytic images of spheres and circles under a pinhole P: the conics a cone beam draws.

A sphere's image is the section of its tangent cone from the source: an ellipse whose centre is
*not* the image of the sphere's centre (Hartley & Zisserman 8.3). A circle's image is the
conic H^-T C H^-1 of the plane-to-image homography H. These are the test oracles and the
ground truth of blob centres; nothing here renders.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def sphere_conic(P: npt.ArrayLike, centre_mm: npt.ArrayLike, radius_mm: float) -> Array:
    """The outline conic of a sphere in ideal pixels: x^T Q x = 0, inside where x^T Q x > 0.

    Args:
        P: (3, 4) world -> ideal pixels, P = K R [I | -C].
        centre_mm: (3,) sphere centre, world mm.
        radius_mm: sphere radius, mm.

    Returns:
        (3, 3) symmetric conic matrix.
    """
    P = np.asarray(P, dtype=np.float64)
    M = P[:, :3]
    C = -np.linalg.solve(M, P[:, 3])
    s = np.asarray(centre_mm, dtype=np.float64) - C
    # ray direction d = M^-1 x touches the sphere when (d.s)^2 - (|s|^2 - R^2)|d|^2 = 0
    cone = np.outer(s, s) - (s @ s - radius_mm**2) * np.eye(3)
    Minv = np.linalg.inv(M)
    return Minv.T @ cone @ Minv


def circle_conic(P: npt.ArrayLike, centre_mm: npt.ArrayLike, normal: npt.ArrayLike, radius_mm: float) -> Array:
    """The image conic of a circle (centre, plane normal, radius) in ideal pixels (x^T Q x = 0).

    Returns:
        (3, 3) symmetric conic matrix (sign: negative inside).
    """
    P = np.asarray(P, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(n, u)
    H = P @ np.column_stack([np.append(u, 0.0), np.append(v, 0.0), np.append(centre_mm, 1.0)])
    Hinv = np.linalg.inv(H)
    return Hinv.T @ np.diag([1.0, 1.0, -radius_mm**2]) @ Hinv


def ellipse_of_conic(Q: npt.ArrayLike) -> tuple[Array, Array, float]:
    """Centre, semi-axes and orientation of an ellipse given as a conic.

    Args:
        Q: (3, 3) symmetric conic (either sign).

    Returns:
        (centre (2,) px, semi_axes (2,) px as (major, minor), angle of the major axis from image x, rad).
    """
    Q = np.asarray(Q, dtype=np.float64)
    A = Q[:2, :2]
    b = Q[:2, 2]
    centre = -np.linalg.solve(A, b)
    k = centre @ A @ centre + 2 * b @ centre + Q[2, 2]  # value at the centre
    w, V = np.linalg.eigh(-A / k)  # x^T (-A/k) x = 1 around the centre
    if np.any(w <= 0):
        raise ValueError("the conic is not an ellipse")
    axes = 1.0 / np.sqrt(w)  # ascending eigenvalues -> major first
    major = V[:, 0]
    return centre, axes, float(np.arctan2(major[1], major[0]))


def sphere_image_centre(P: npt.ArrayLike, centre_mm: npt.ArrayLike, radius_mm: float) -> Array:
    """(2,) ideal-pixel centre of a sphere's elliptical image."""
    return ellipse_of_conic(sphere_conic(P, centre_mm, radius_mm))[0]
