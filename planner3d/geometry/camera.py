"""The pinhole camera model of the C-arm (thesis Sections 3.1.2, 3.2.1-3.2.3, Appendix A).

P is the 3x4 camera projection matrix, x ~ P X, mapping world points (mm) to *distortion-corrected*
pixel coordinates (x right, y down, top-left pixel centre at (0, 0)). P = K R [I | -C] with K upper
triangular (positive focal lengths), R a rotation (det +1, world to camera) and C the source point
(camera centre) in world coordinates.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import scipy.linalg

from planner3d.errors import DegenerateConfigurationError
from planner3d.geometry.checks import check_matrix, check_points, check_same_count

Array = npt.NDArray[np.float64]

#: Relative singular-value floor below which a point set counts as degenerate (coplanar, collinear).
DEGENERACY_TOLERANCE = 1e-6


def to_homogeneous(points: Array) -> Array:
    """Append a 1 to each row: shape (N, d) -> (N, d + 1)."""
    return np.concatenate([points, np.ones(points.shape[:-1] + (1,))], axis=-1)


def from_homogeneous(points: Array) -> Array:
    """Divide by the last coordinate: shape (N, d + 1) -> (N, d)."""
    return points[..., :-1] / points[..., -1:]


def project(P: npt.ArrayLike, X_world: npt.ArrayLike) -> Array:
    """Project world points through P (thesis eq. 3.5).

    Args:
        P: shape (3, 4), camera projection matrix.
        X_world: shape (N, 3), world points, mm.

    Returns:
        shape (N, 2), corrected pixel coordinates. Points on the camera's principal plane give inf.
    """
    P = check_matrix(P, (3, 4), "P")
    X_world = check_points(X_world, 3, "X_world")
    return from_homogeneous(to_homogeneous(X_world) @ P.T)


def projection_from_krc(K: npt.ArrayLike, R: npt.ArrayLike, C: npt.ArrayLike) -> Array:
    """P = K R [I | -C] (thesis eq. 3.17).

    Args:
        K: shape (3, 3), intrinsics (pixels).
        R: shape (3, 3), rotation world -> camera.
        C: shape (3,), camera centre (the X-ray source) in world coordinates, mm.
    """
    K = check_matrix(K, (3, 3), "K")
    R = check_matrix(R, (3, 3), "R")
    C = check_points(C, 3, "C")[0]
    return K @ R @ np.hstack([np.eye(3), -C[:, np.newaxis]])


def camera_looking_at(
    source_mm: npt.ArrayLike,
    target_mm: npt.ArrayLike,
    down_mm: npt.ArrayLike,
    focal_px: float,
    principal_point_px: npt.ArrayLike,
) -> Array:
    """A pinhole P whose optical axis runs from ``source_mm`` through ``target_mm``.

    Args:
        source_mm: shape (3,), camera centre (X-ray source), world mm.
        target_mm: shape (3,), a point on the optical axis, world mm.
        down_mm: shape (3,), a world direction that should appear as image +y (down); it is
            made orthogonal to the optical axis.
        focal_px: focal length in pixels (source-to-image distance / pixel size for a C-arm).
        principal_point_px: shape (2,), where the optical axis meets the image, px.

    Returns:
        shape (3, 4), P = K R [I | -C].
    """
    source = check_points(source_mm, 3, "source_mm")[0]
    axis = check_points(target_mm, 3, "target_mm")[0] - source
    z = axis / np.linalg.norm(axis)
    down = check_points(down_mm, 3, "down_mm")[0]
    y = down - (down @ z) * z
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    R = np.vstack([x, y, z])
    cx, cy = np.asarray(principal_point_px, dtype=np.float64)
    K = np.array([[focal_px, 0.0, cx], [0.0, focal_px, cy], [0.0, 0.0, 1.0]])
    return projection_from_krc(K, R, source)


def normalising_transform(points: Array) -> Array:
    """Hartley normalisation (thesis 3.1.2): centroid to origin, mean distance sqrt(d).

    Args:
        points: shape (N, d), d = 2 (image) or 3 (space).

    Returns:
        shape (d + 1, d + 1), the similarity T with T @ [x, 1] normalised.

    Raises:
        DegenerateConfigurationError: all points coincide.
    """
    d = points.shape[1]
    centroid = points.mean(axis=0)
    mean_distance = np.linalg.norm(points - centroid, axis=1).mean()
    if mean_distance <= 0:
        raise DegenerateConfigurationError("all points coincide: no normalisation is possible")
    scale = np.sqrt(d) / mean_distance
    T = np.eye(d + 1)
    T[:d, :d] *= scale
    T[:d, d] = -scale * centroid
    return T


def check_spatial_spread(X_world: Array, name: str = "X_world") -> None:
    """Raise DegenerateConfigurationError if the world points are collinear or coplanar.

    A DLT camera needs points that span 3D space; coplanar points leave P undetermined.
    """
    centred = X_world - X_world.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    if s[1] <= DEGENERACY_TOLERANCE * s[0]:  # also all points coinciding (s = 0)
        raise DegenerateConfigurationError(
            f"{name}: the points are collinear (or coincide); a camera needs points spanning 3D"
        )
    if s[2] / s[0] < DEGENERACY_TOLERANCE:
        raise DegenerateConfigurationError(f"{name}: the points are coplanar; a camera needs points spanning 3D")


def dlt_camera(X_world: npt.ArrayLike, x_img: npt.ArrayLike) -> Array:
    """Normalised DLT estimate of P from world-image correspondences (thesis eq. 3.7, Appendix A).

    Both point sets are Hartley-normalised (image: mean distance sqrt(2); space: sqrt(3)), the
    2N x 12 system A p = 0 is solved by SVD (the right singular vector of the smallest singular
    value), and P is denormalised: P = T_img^-1 P_n T_world.

    Args:
        X_world: shape (N, 3), N >= 6, world points, mm; not coplanar.
        x_img: shape (N, 2), their (corrected) pixel coordinates.

    Returns:
        shape (3, 4), P scaled to unit Frobenius norm with det(P[:, :3]) > 0.

    Raises:
        PlannerError: shapes or counts wrong (fewer than 6 points).
        DegenerateConfigurationError: collinear or coplanar world points, or a system whose
            null space is not one-dimensional.
    """
    X_world = check_points(X_world, 3, "X_world", min_count=6)
    x_img = check_points(x_img, 2, "x_img", min_count=6)
    check_same_count(X_world, x_img, "X_world", "x_img")
    check_spatial_spread(X_world)
    T_world = normalising_transform(X_world)
    T_img = normalising_transform(x_img)
    Xn = to_homogeneous(X_world) @ T_world.T
    xn = to_homogeneous(x_img) @ T_img.T
    A = dlt_system(Xn, xn)
    _, s, Vt = np.linalg.svd(A)
    if s[-2] < DEGENERACY_TOLERANCE * s[0]:
        raise DegenerateConfigurationError("the DLT system has more than one solution: the configuration is degenerate")
    P = np.linalg.inv(T_img) @ Vt[-1].reshape(3, 4) @ T_world
    return normalise_projection(P)


def dlt_system(X_h: Array, x_h: Array) -> Array:
    """The DLT rows of thesis eq. 3.7 for each correspondence.

    Args:
        X_h: shape (N, 4), homogeneous world points.
        x_h: shape (N, 3), homogeneous image points (x', y', w').

    Returns:
        shape (2N, 12), rows [0, -w' X, y' X] and [w' X, 0, -x' X].
    """
    n = X_h.shape[0]
    x, y, w = x_h[:, 0:1], x_h[:, 1:2], x_h[:, 2:3]
    zeros = np.zeros((n, 4))
    rows1 = np.hstack([zeros, -w * X_h, y * X_h])
    rows2 = np.hstack([w * X_h, zeros, -x * X_h])
    return np.stack([rows1, rows2], axis=1).reshape(2 * n, 12)


def normalise_projection(P: Array) -> Array:
    """P scaled to unit Frobenius norm with the sign that makes det(P[:, :3]) > 0.

    With that sign, points in front of the camera have positive projective depth (P X)_3 > 0.
    """
    P = P / np.linalg.norm(P)
    return -P if np.linalg.det(P[:, :3]) < 0 else P


def decompose_projection(P: npt.ArrayLike) -> tuple[Array, Array, Array]:
    """Split P into K, R, C by RQ decomposition (thesis eq. 3.17), with fixed sign conventions.

    Args:
        P: shape (3, 4), finite, with P[:, :3] non-singular (a finite camera).

    Returns:
        K: shape (3, 3), upper triangular, positive diagonal, K[2, 2] = 1.
        R: shape (3, 3), rotation world -> camera, det +1.
        C: shape (3,), camera centre in world coordinates.

    Raises:
        DegenerateConfigurationError: P[:, :3] is singular (a camera at infinity).
    """
    P = check_matrix(P, (3, 4), "P")
    M = P[:, :3]
    if not abs(np.linalg.det(M)) > DEGENERACY_TOLERANCE * np.linalg.norm(M) ** 3:  # a zero M too
        raise DegenerateConfigurationError("P[:, :3] is singular: the camera centre is at infinity")
    if np.linalg.det(M) < 0:
        P = -P
        M = -M
    K, R = scipy.linalg.rq(M)
    signs = np.diag(np.sign(np.diag(K)))
    K, R = K @ signs, signs @ R
    C = -np.linalg.solve(M, P[:, 3])
    return K / K[2, 2], R, C


def camera_centre(P: npt.ArrayLike) -> Array:
    """The camera centre C (the X-ray source), shape (3,): the right null vector of P."""
    return decompose_projection(P)[2]
