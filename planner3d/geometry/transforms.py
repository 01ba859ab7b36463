"""Rigid transforms and rotations: the one home for them in the planner (pytransform3d's style).

Convention: ``T_a_b`` is a homogeneous matrix of shape (4, 4) that maps a point's coordinates in
frame b to frame a, ``P_a = T_a_b · P_b``; ``R_a_b`` (3, 3) is its rotation. Points are rows,
shape (N, 3); translations are in mm. Rotations are active and right-handed; underneath they are
``scipy.spatial.transform.Rotation``.

- compose, invert, apply: ``transform_from``, ``compose``, ``invert_rigid``, ``transform_points``.
- rigid fit: ``rigid_fit`` (Kabsch / Umeyama without scale, never a reflection).
- rotations: ``rotation_x/y/z`` (degrees), ``matrix_from_rotvec`` / ``rotvec_from_matrix``
  (axis-angle as a rotation vector, radians), ``matrix_from_axis_angle``, ``matrix_from_euler`` /
  ``euler_from_matrix`` (scipy's sequences: lower case extrinsic, e.g. URDF rpy = ``"xyz"``).
- the quaternion order viser wants, (w, x, y, z): ``wxyz_from_matrix`` / ``matrix_from_wxyz``.
  scipy's own order is (x, y, z, w); nothing else in the planner converts quaternions.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from planner3d.errors import DegenerateConfigurationError
from planner3d.geometry.checks import check_matrix, check_points, check_same_count

Array = npt.NDArray[np.float64]


def transform_from(R: npt.ArrayLike, t: npt.ArrayLike) -> Array:
    """The homogeneous transform T_a_b from its rotation and translation.

    Args:
        R: shape (3, 3), R_a_b.
        t: shape (3,), the origin of frame b in frame a, mm.

    Returns:
        shape (4, 4), ``[[R, t], [0, 0, 0, 1]]``.
    """
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def compose(*transforms: npt.ArrayLike) -> Array:
    """The chain of transforms, left to right: ``compose(T_a_b, T_b_c) = T_a_c``.

    Args:
        transforms: one or more arrays of shape (4, 4).

    Returns:
        shape (4, 4), their matrix product.
    """
    result = np.eye(4)
    for T in transforms:
        result = result @ np.asarray(T, dtype=np.float64)
    return result


def invert_rigid(T_a_b: npt.ArrayLike) -> Array:
    """The inverse of a rigid transform, T_b_a = [Rᵀ, −Rᵀ t] (exact, no general matrix inverse).

    Args:
        T_a_b: shape (..., 4, 4), rotations and translations.

    Returns:
        shape (..., 4, 4), T_b_a.
    """
    T = np.asarray(T_a_b, dtype=np.float64)
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    out[..., :3, :3] = np.swapaxes(R, -1, -2)
    out[..., :3, 3] = -np.einsum("...ji,...j->...i", R, t)
    out[..., 3, 3] = 1.0
    return out


def transform_points(T_a_b: npt.ArrayLike, P_b: npt.ArrayLike) -> Array:
    """Points in frame b expressed in frame a: ``P_a = R · P_b + t``.

    Args:
        T_a_b: shape (4, 4).
        P_b: shape (N, 3) or (3,), mm.

    Returns:
        P_a, the same shape as ``P_b``, mm.
    """
    T = np.asarray(T_a_b, dtype=np.float64)
    return np.asarray(P_b, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def rigid_fit(source_points: npt.ArrayLike, target_points: npt.ArrayLike) -> tuple[Array, float]:
    """Least-squares rigid transform with target ≈ R · source + t (Kabsch; Umeyama 1991 without scale).

    The SVD of the cross-covariance gives R = U D Vᵀ with D = diag(1, 1, sign det(U Vᵀ)), so the
    result is a proper rotation even where a reflection would fit better (Umeyama 1991, eq. 39).

    Args:
        source_points: shape (N, 3), N >= 3, e.g. the marker file's centres (wrist frame), mm.
        target_points: shape (N, 3), the same points measured in the target frame (world), mm.

    Returns:
        (T_target_source (4, 4) with det R = +1, RMS residual |T·source − target| in mm).

    Raises:
        PlannerError: shapes differ or N < 3.
        DegenerateConfigurationError: the source points are (nearly) collinear.
    """
    src = check_points(source_points, 3, "source_points", min_count=3)
    dst = check_points(target_points, 3, "target_points", min_count=3)
    check_same_count(src, dst, "source_points", "target_points")
    src_mean, dst_mean = src.mean(axis=0), dst.mean(axis=0)
    A, B = src - src_mean, dst - dst_mean
    scale = max(np.abs(A).max(), 1e-300)
    singular = np.linalg.svd(A / scale, compute_uv=False)
    if singular[1] < 1e-9 * singular[0]:
        raise DegenerateConfigurationError(
            "rigid_fit: the source points are collinear; the rotation about their line is undetermined"
        )
    U, _, Vt = np.linalg.svd(B.T @ A)  # cross-covariance H = Σ b aᵀ = U S Vᵀ, R = U D Vᵀ
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])  # a proper rotation (det = +1)
    R = U @ D @ Vt
    T = transform_from(R, dst_mean - R @ src_mean)
    residual = float(np.sqrt(np.mean(np.sum((transform_points(T, src) - dst) ** 2, axis=1))))
    return T, residual


def rotation_x(angle_deg: float) -> Array:
    """shape (3, 3): the right-hand rotation about +x by ``angle_deg`` degrees."""
    return matrix_from_axis_angle([1.0, 0.0, 0.0], np.radians(angle_deg))


def rotation_y(angle_deg: float) -> Array:
    """shape (3, 3): the right-hand rotation about +y by ``angle_deg`` degrees."""
    return matrix_from_axis_angle([0.0, 1.0, 0.0], np.radians(angle_deg))


def rotation_z(angle_deg: float) -> Array:
    """shape (3, 3): the right-hand rotation about +z by ``angle_deg`` degrees."""
    return matrix_from_axis_angle([0.0, 0.0, 1.0], np.radians(angle_deg))


def matrix_from_rotvec(rotvec: npt.ArrayLike) -> Array:
    """Rodrigues' formula: a rotation vector (unit axis × angle) as a matrix.

    Args:
        rotvec: shape (3,), radians (the layout of ``cv2.Rodrigues``).

    Returns:
        shape (3, 3); the identity for the zero vector.

    R = I + (sin t / t) K + ((1 - cos t) / t^2) K^2, K the cross-product matrix of the vector, t its
    length; below t = 1e-4 both coefficients from their Taylor series (exact to rounding there).
    (Written out: scipy's ``Rotation.from_rotvec`` carries a per-call overhead, and the
    calibration's refinement calls it thousands of times.)
    """
    r = np.asarray(rotvec, dtype=np.float64).reshape(3)
    t2 = float(r @ r)
    if t2 < 1e-8:
        a, b = 1.0 - t2 / 6.0 + t2 * t2 / 120.0, 0.5 - t2 / 24.0 + t2 * t2 / 720.0
    else:
        t = np.sqrt(t2)
        a, b = np.sin(t) / t, (1.0 - np.cos(t)) / t2
    K = np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])
    return np.eye(3) + a * K + b * (K @ K)


def rotvec_from_matrix(R: npt.ArrayLike) -> Array:
    """The rotation vector of a rotation matrix, angle in [0, π].

    Args:
        R: shape (3, 3), a rotation.

    Returns:
        shape (3,), radians (unit axis × angle).
    """
    return Rotation.from_matrix(check_matrix(R, (3, 3), "R")).as_rotvec()


def matrix_from_axis_angle(axis: npt.ArrayLike, angle_rad: float) -> Array:
    """The right-hand rotation by ``angle_rad`` about ``axis``.

    Args:
        axis: shape (3,), any non-zero length (it is normalised).
        angle_rad: radians.

    Returns:
        shape (3, 3).

    Raises:
        DegenerateConfigurationError: the axis has zero length.
    """
    a = np.asarray(axis, dtype=np.float64)
    norm = np.linalg.norm(a)
    if not norm > 0:
        raise DegenerateConfigurationError("matrix_from_axis_angle: the rotation axis has zero length")
    return matrix_from_rotvec(a / norm * angle_rad)


def matrix_from_euler(seq: str, angles: npt.ArrayLike, degrees: bool = False) -> Array:
    """A rotation from Euler angles in scipy's convention.

    Args:
        seq: axis sequence; lower case = extrinsic (fixed axes), upper case = intrinsic. URDF rpy
            is ``"xyz"`` (R = Rz(yaw) Ry(pitch) Rx(roll)).
        angles: shape (len(seq),).
        degrees: angles in degrees (else radians).

    Returns:
        shape (3, 3).
    """
    return Rotation.from_euler(seq, np.asarray(angles, dtype=np.float64), degrees=degrees).as_matrix()


def euler_from_matrix(R: npt.ArrayLike, seq: str, degrees: bool = False) -> Array:
    """Euler angles of a rotation in scipy's convention (the inverse of ``matrix_from_euler``).

    Args:
        R: shape (3, 3), a rotation.
        seq: axis sequence, as in ``matrix_from_euler``.
        degrees: return degrees (else radians).

    Returns:
        shape (len(seq),).
    """
    return Rotation.from_matrix(check_matrix(R, (3, 3), "R")).as_euler(seq, degrees=degrees)


def wxyz_from_matrix(R: npt.ArrayLike) -> Array:
    """A rotation matrix as the unit quaternion viser wants, (w, x, y, z) with w >= 0.

    Args:
        R: shape (3, 3), a rotation.

    Returns:
        shape (4,), (w, x, y, z).
    """
    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=np.float64)).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def matrix_from_wxyz(wxyz: npt.ArrayLike) -> Array:
    """A unit quaternion in viser's order (w, x, y, z) as a rotation matrix.

    Args:
        wxyz: shape (4,), (w, x, y, z); it is normalised.

    Returns:
        shape (3, 3).
    """
    w, x, y, z = np.asarray(wxyz, dtype=np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()
