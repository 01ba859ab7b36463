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
    return Hinv.T @ np.diag([1.0, 1.0, -(radius_mm**2)]) @ Hinv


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


def ellipse_outline(centre: npt.ArrayLike, semi_axes: npt.ArrayLike, angle_rad: float, n: int = 720) -> Array:
    """(n, 2) points around an ellipse (centre, (major, minor), major-axis angle), counter-clockwise in (x, y)."""
    t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    u = np.array([np.cos(angle_rad), np.sin(angle_rad)])
    v = np.array([-u[1], u[0]])
    return np.asarray(centre) + np.outer(semi_axes[0] * np.cos(t), u) + np.outer(semi_axes[1] * np.sin(t), v)


def polygon_centroid(points: npt.ArrayLike) -> Array:
    """(2,) area centroid of a simple polygon given by its vertices (n, 2) (shoelace formula)."""
    p = np.asarray(points, dtype=np.float64)
    x, y = p[:, 0], p[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cross = x * yn - xn * y
    area = cross.sum() / 2.0
    return np.array([((x + xn) * cross).sum(), ((y + yn) * cross).sum()]) / (6.0 * area)


def raw_blob_centroid(P: npt.ArrayLike, distort, centre_mm: npt.ArrayLike, radius_mm: float) -> Array:
    """(2,) area centroid of a sphere's silhouette in the *raw* image.

    The ideal silhouette is the sphere's conic; its outline is mapped through ``distort`` (ideal ->
    raw pixels, (n, 2) -> (n, 2)) and the centroid of the resulting polygon taken. A distortion that
    magnifies one side of a blob more than the other moves this centroid away from the image of the
    ellipse's centre (by up to ~0.05 px at the field edge).
    """
    c, axes, angle = ellipse_of_conic(sphere_conic(P, centre_mm, radius_mm))
    return polygon_centroid(distort(ellipse_outline(c, axes, angle)))
