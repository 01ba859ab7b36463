"""Epipolar geometry of two calibrated views (thesis Sections 3.3.1-3.3.2).

F maps a corrected pixel x of view 1 to its epipolar line l' = F x in view 2; x'^T F x = 0.
Lines are homogeneous 3-vectors (a, b, c), a x + b y + c = 0, scaled so a^2 + b^2 = 1.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.geometry.camera import camera_centre, to_homogeneous
from planner3d.geometry.checks import check_matrix, check_points
from planner3d.geometry.distortion import DistortionModel

Array = npt.NDArray[np.float64]


def cross_matrix(v: Array) -> Array:
    """[v]_x, shape (3, 3), with [v]_x w = v x w."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental_from_projections(P1: npt.ArrayLike, P2: npt.ArrayLike) -> Array:
    """F = [e']_x P' P^+ (thesis Section 3.3.2), e' = P' C the epipole in view 2.

    Args:
        P1, P2: shape (3, 4), the two views' projection matrices.

    Returns:
        shape (3, 3), rank 2, unit Frobenius norm; maps view-1 points to view-2 lines.
    """
    P1 = check_matrix(P1, (3, 4), "P1")
    P2 = check_matrix(P2, (3, 4), "P2")
    e2 = P2 @ to_homogeneous(camera_centre(P1)[np.newaxis])[0]
    F = cross_matrix(e2) @ P2 @ np.linalg.pinv(P1)
    return F / np.linalg.norm(F)


def epipoles(F: npt.ArrayLike) -> tuple[Array, Array]:
    """The epipoles (e in view 1, e' in view 2) as homogeneous 3-vectors: F e = 0, F^T e' = 0.

    Returned with unit norm (the C-arm's epipoles lie far outside the image: the views are only
    20 degrees apart), so they stay finite even when an epipole is at infinity.
    """
    F = check_matrix(F, (3, 3), "F")
    _, _, Vt = np.linalg.svd(F)
    _, _, Vt2 = np.linalg.svd(F.T)
    return Vt[-1], Vt2[-1]


def epipolar_lines(F: npt.ArrayLike, x1: npt.ArrayLike) -> Array:
    """Epipolar lines in view 2 of corrected points of view 1.

    Args:
        F: shape (3, 3).
        x1: shape (N, 2), corrected pixels in view 1.

    Returns:
        shape (N, 3), lines (a, b, c) with a^2 + b^2 = 1 (so a x + b y + c is a distance in px).
        For lines in view 1 of view-2 points, pass F.T.
    """
    F = check_matrix(F, (3, 3), "F")
    lines = to_homogeneous(check_points(x1, 2, "x1")) @ F.T
    return lines / np.linalg.norm(lines[:, :2], axis=1, keepdims=True)


def point_line_distance(lines: npt.ArrayLike, x: npt.ArrayLike) -> Array:
    """Signed distance (N,) of points x (N, 2) from lines (N, 3) normalised as above, px."""
    lines = np.asarray(lines, dtype=np.float64)
    return np.sum(lines * to_homogeneous(check_points(x, 2, "x")), axis=1)


def clip_line_to_box(line: Array, box: tuple[float, float, float, float]) -> Array | None:
    """The segment of a line (3,) inside a box (xmin, ymin, xmax, ymax): shape (2, 2) or None."""
    a, b, c = line
    xmin, ymin, xmax, ymax = box
    candidates = []
    if abs(b) > 1e-12:
        candidates += [(x, -(a * x + c) / b) for x in (xmin, xmax)]
    if abs(a) > 1e-12:
        candidates += [(-(b * y + c) / a, y) for y in (ymin, ymax)]
    eps = 1e-9
    inside = [p for p in candidates if xmin - eps <= p[0] <= xmax + eps and ymin - eps <= p[1] <= ymax + eps]
    if len(inside) < 2:
        return None
    pts = np.array(inside)
    direction = np.array([b, -a])
    t = pts @ direction
    return pts[[np.argmin(t), np.argmax(t)]]


def epipolar_curve(
    line: npt.ArrayLike,
    distortion: DistortionModel,
    image_size: tuple[int, int],
    samples: int = 200,
    margin_px: float = 60.0,
) -> Array:
    """The epipolar line of a corrected-space line drawn in the raw, distorted image.

    The corrected line is clipped to the image rectangle grown by ``margin_px`` (distortion moves
    points by tens of pixels), sampled evenly, mapped through the view's distortion to raw
    pixels, and the samples that land inside the image are kept, in order along the line.

    Args:
        line: shape (3,), a line in corrected coordinates of the view (from ``epipolar_lines``).
        distortion: the view's raw <-> corrected map.
        image_size: (width, height) of the raw image, px.
        samples: number of samples along the clipped line.
        margin_px: how far beyond the image the corrected line is sampled.

    Returns:
        shape (M, 2), M <= samples, a polyline in raw pixels (empty if the line misses the image).
    """
    width, height = image_size
    box = (-margin_px, -margin_px, width - 1 + margin_px, height - 1 + margin_px)
    segment = clip_line_to_box(np.asarray(line, dtype=np.float64), box)
    if segment is None:
        return np.zeros((0, 2))
    t = np.linspace(0.0, 1.0, samples)[:, np.newaxis]
    raw = distortion.to_raw(segment[0] + t * (segment[1] - segment[0]))
    keep = (raw[:, 0] >= -0.5) & (raw[:, 0] <= width - 0.5) & (raw[:, 1] >= -0.5) & (raw[:, 1] <= height - 0.5)
    return raw[keep]


def symmetric_epipolar_distance(F: npt.ArrayLike, x1: npt.ArrayLike, x2: npt.ArrayLike) -> Array:
    """Per pair (N,): mean of |x2 to line F x1| and |x1 to line F^T x2|, px."""
    d2 = point_line_distance(epipolar_lines(F, x1), x2)
    d1 = point_line_distance(epipolar_lines(np.asarray(F).T, x2), x1)
    return 0.5 * (np.abs(d1) + np.abs(d2))
