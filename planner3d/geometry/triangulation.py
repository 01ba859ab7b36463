"""Triangulation of corresponding points in two calibrated views (thesis Section 3.3.3).

Two methods, vectorised over N point pairs, both in corrected pixel coordinates:

- ``triangulate_dlt``: the linear (homogeneous) DLT method the thesis used (Hartley & Zisserman
  12.2): X is the smallest-eigenvalue eigenvector of A^T A, A = [x p3 - p1; y p3 - p2; ...].
- ``triangulate_optimal``: the maximum-likelihood point for Gaussian pixel noise: Gauss-Newton
  on the reprojection error in both views, started from the DLT (H&Z 12.3 minimises the same cost).

``triangulation_covariance`` gives each point's 3x3 covariance for a pixel sigma, from the Jacobian.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.errors import ConvergenceError, PlannerError
from planner3d.geometry.camera import decompose_projection, to_homogeneous
from planner3d.geometry.checks import check_matrix, check_points, check_same_count

Array = npt.NDArray[np.float64]

GAUSS_NEWTON_ITERATIONS = 10
GAUSS_NEWTON_TOLERANCE_MM = 1e-10
#: After the last iteration the update must be below this, or the points did not converge, mm.
GAUSS_NEWTON_ACCEPT_MM = 1e-6
TRIANGULATION_METHODS = ("optimal", "dlt")


def _check_pairs(P1, P2, x1, x2) -> tuple[Array, Array, Array, Array]:
    P1 = check_matrix(P1, (3, 4), "P1")
    P2 = check_matrix(P2, (3, 4), "P2")
    x1 = check_points(x1, 2, "x1")
    x2 = check_points(x2, 2, "x2")
    check_same_count(x1, x2, "x1", "x2")
    return P1, P2, x1, x2


def inverse_3x3(M: Array) -> Array:
    """Inverses of a stack of 3x3 matrices by the adjugate, shape (N, 3, 3) -> (N, 3, 3).

    Rows of the inverse-transpose are cross products of M's rows; inf or nan where M is singular.
    """
    r0, r1, r2 = M[:, 0], M[:, 1], M[:, 2]
    adjugate_t = np.stack([np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)], axis=1)
    det = np.sum(r0 * adjugate_t[:, 0], axis=1)
    return adjugate_t.transpose(0, 2, 1) / det[:, np.newaxis, np.newaxis]


def apply(M: Array, v: Array) -> Array:
    """Stack of matrix-vector products, (N, 3, 3) x (N, 3) -> (N, 3)."""
    return (M @ v[:, :, np.newaxis])[:, :, 0]


def conditioning(P1: Array, P2: Array) -> tuple[Array, Array, Array, Array, Array, float]:
    """Fixed normalising transforms for a view pair, from the cameras alone (not the points).

    Image: x_n = K^-1 x (principal point to the origin, unit focal length). World: the midpoint
    of the common perpendicular of the two optical axes moved to the origin and scaled by its
    mean distance to the sources, so the object lies within O(1) of the origin. Like Hartley's
    normalisation this makes the homogeneous DLT well conditioned, but it depends only on the
    cameras, so a point's result does not depend on the other points triangulated with it.

    Returns:
        Pn1, Pn2: shape (3, 4), normalised cameras (map normalised world to normalised image).
        Kinv1, Kinv2: shape (3, 3), the image transforms.
        centre: shape (3,), mm.  scale: mm per normalised unit.
    """
    K1, R1, C1 = decompose_projection(P1)
    K2, R2, C2 = decompose_projection(P2)
    centre = closest_point_of_rays(C1, R1[2], C2, R2[2])
    scale = 0.5 * (np.linalg.norm(C1 - centre) + np.linalg.norm(C2 - centre))
    T_world_inv = np.vstack([np.hstack([scale * np.eye(3), centre[:, np.newaxis]]), [0.0, 0.0, 0.0, 1.0]])
    Kinv1, Kinv2 = np.linalg.inv(K1), np.linalg.inv(K2)
    return Kinv1 @ P1 @ T_world_inv, Kinv2 @ P2 @ T_world_inv, Kinv1, Kinv2, centre, scale


def closest_point_of_rays(C1: Array, d1: Array, C2: Array, d2: Array) -> Array:
    """Midpoint of the shortest segment between the lines C1 + s d1 and C2 + t d2, shape (3,).

    Parallel lines give the midpoint of C1 and C2.
    """
    w = C1 - C2
    a, b, c, d, e = d1 @ d1, d1 @ d2, d2 @ d2, d1 @ w, d2 @ w
    denominator = a * c - b * b
    if denominator < 1e-12 * a * c:
        return 0.5 * (C1 + C2)
    s = (b * e - c * d) / denominator
    t = (a * e - b * d) / denominator
    return 0.5 * (C1 + s * d1 + C2 + t * d2)


def triangulate_dlt(P1: npt.ArrayLike, P2: npt.ArrayLike, x1: npt.ArrayLike, x2: npt.ArrayLike) -> Array:
    """Linear (DLT) triangulation, the thesis's method (H&Z 12.2, homogeneous form).

    In the coordinates of ``conditioning``, X_h minimises |A X_h| with |X_h| = 1,
    A = [x p3 - p1; y p3 - p2; x' p3' - p1'; y' p3' - p2'], i.e. it is the smallest-eigenvalue
    eigenvector of M = A^T A (what an SVD of A gives, as in cv2.triangulatePoints). It is found
    for all points at once by inverse iteration on M started from the inhomogeneous solution
    X_h = (X, 1); the 4x4 solves use the Schur complement of M = [[B, b], [b^T, m]] with a
    closed-form symmetric 3x3 inverse. Conditioned, the smallest eigenvalue is at noise level and
    far below the next, so two iterations reach machine precision. Arrays are held component by
    component (shape (..., N)) so every step is a contiguous vector operation.

    Args:
        P1, P2: shape (3, 4), projection matrices of views 1 and 2.
        x1, x2: shape (N, 2), corresponding corrected pixels.

    Returns:
        shape (N, 3), world points, mm.
    """
    P1, P2, x1, x2 = _check_pairs(P1, P2, x1, x2)
    Pn1, Pn2, Kinv1, Kinv2, centre, scale = conditioning(P1, P2)
    u1, v1 = Kinv1[:2, :2] @ x1.T + Kinv1[:2, 2:3]
    u2, v2 = Kinv2[:2, :2] @ x2.T + Kinv2[:2, 2:3]
    rows = (
        u1 * Pn1[2, :, None] - Pn1[0, :, None],
        v1 * Pn1[2, :, None] - Pn1[1, :, None],
        u2 * Pn2[2, :, None] - Pn2[0, :, None],
        v2 * Pn2[2, :, None] - Pn2[1, :, None],
    )  # 4 rows of A, each 4 x N
    M = np.empty((4, 4, len(x1)))
    for i in range(4):
        for j in range(i, 4):
            M[i, j] = M[j, i] = sum(row[i] * row[j] for row in rows)
    B_inv = symmetric_inverse_3x3(M[:3, :3])
    b, m = M[:3, 3], M[3, 3]
    B_inv_b = np.einsum("ijn,jn->in", B_inv, b)
    schur = m - np.sum(b * B_inv_b, axis=0)  # 0 for exact data
    X_h = np.concatenate([-B_inv_b, np.ones((1, len(x1)))])
    iterate = schur > 1e-15 * np.max(np.abs(M), axis=(0, 1))
    for _ in range(2):
        X_h /= np.sqrt(np.sum(X_h**2, axis=0))
        t = np.divide(
            X_h[3] - np.sum(b * np.einsum("ijn,jn->in", B_inv, X_h[:3]), axis=0),
            schur,
            out=np.zeros_like(schur),
            where=iterate,
        )
        y = np.einsum("ijn,jn->in", B_inv, X_h[:3] - b * t)
        X_h = np.where(iterate, np.concatenate([y, t[np.newaxis]]), X_h)
    return centre + scale * (X_h[:3] / X_h[3]).T


def symmetric_inverse_3x3(B: Array) -> Array:
    """Inverse of symmetric 3x3 matrices held component-wise, shape (3, 3, N) -> (3, 3, N)."""
    c00 = B[1, 1] * B[2, 2] - B[1, 2] ** 2
    c01 = B[0, 2] * B[1, 2] - B[0, 1] * B[2, 2]
    c02 = B[0, 1] * B[1, 2] - B[0, 2] * B[1, 1]
    c11 = B[0, 0] * B[2, 2] - B[0, 2] ** 2
    c12 = B[0, 1] * B[0, 2] - B[0, 0] * B[1, 2]
    c22 = B[0, 0] * B[1, 1] - B[0, 1] ** 2
    det = B[0, 0] * c00 + B[0, 1] * c01 + B[0, 2] * c02
    return np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]) / det


def reprojection_jacobian(P: Array, X: Array) -> tuple[Array, Array]:
    """Projections and their Jacobians w.r.t. X.

    Args:
        P: shape (3, 4).  X: shape (N, 3), mm.

    Returns:
        x: shape (N, 2), corrected pixels.  J: shape (N, 2, 3), d x / d X, px/mm.
    """
    h = to_homogeneous(X) @ P.T
    x = h[:, :2] / h[:, 2:3]
    J = (P[np.newaxis, :2, :3] - x[:, :, np.newaxis] * P[np.newaxis, 2:3, :3]) / h[:, 2, np.newaxis, np.newaxis]
    return x, J


def triangulate_optimal(
    P1: npt.ArrayLike, P2: npt.ArrayLike, x1: npt.ArrayLike, x2: npt.ArrayLike, X0: npt.ArrayLike | None = None
) -> Array:
    """Triangulation minimising the sum of squared reprojection errors in both views.

    Gauss-Newton from the DLT solution (or ``X0``), all points at once; stops when every update
    is below 1e-10 mm or after ``GAUSS_NEWTON_ITERATIONS``.

    Args:
        P1, P2: shape (3, 4).  x1, x2: shape (N, 2), corrected pixels.
        X0: shape (N, 3), optional start, mm.

    Returns:
        shape (N, 3), world points, mm.
    """
    P1, P2, x1, x2 = _check_pairs(P1, P2, x1, x2)
    X = triangulate_dlt(P1, P2, x1, x2) if X0 is None else check_points(X0, 3, "X0").copy()
    for _ in range(GAUSS_NEWTON_ITERATIONS):
        p1, J1 = reprojection_jacobian(P1, X)
        p2, J2 = reprojection_jacobian(P2, X)
        J = np.concatenate([J1, J2], axis=1)  # N x 4 x 3
        r = np.concatenate([p1 - x1, p2 - x2], axis=1)  # N x 4
        JtJ = J.transpose(0, 2, 1) @ J
        Jtr = np.einsum("nki,nk->ni", J, r)
        step = apply(inverse_3x3(JtJ), Jtr)
        X -= step
        if np.max(np.abs(step), initial=0.0) < GAUSS_NEWTON_TOLERANCE_MM:
            break
    else:
        if not np.max(np.abs(step), initial=0.0) < GAUSS_NEWTON_ACCEPT_MM:  # also catches NaN
            raise ConvergenceError(
                f"optimal triangulation did not converge in {GAUSS_NEWTON_ITERATIONS} Gauss-Newton steps "
                f"(last update {np.max(np.abs(step)):.3g} mm): the rays are (nearly) parallel"
            )
    return X


def triangulator(method: str):
    """The two-view triangulation named ``method``: ``"optimal"`` (``triangulate_optimal``) or
    ``"dlt"`` (``triangulate_dlt``, the thesis's TriangulateDLT); PlannerError for any other name."""
    if method not in TRIANGULATION_METHODS:
        raise PlannerError(
            f"unknown triangulation method {method!r} (expected one of {', '.join(TRIANGULATION_METHODS)})"
        )
    return triangulate_optimal if method == "optimal" else triangulate_dlt


def reprojection_errors(
    P1: npt.ArrayLike, P2: npt.ArrayLike, x1: npt.ArrayLike, x2: npt.ArrayLike, X: npt.ArrayLike
) -> tuple[Array, Array]:
    """Per point (N,) reprojection distance of X in view 1 and in view 2, px."""
    P1, P2, x1, x2 = _check_pairs(P1, P2, x1, x2)
    X = check_points(X, 3, "X")
    e1 = np.linalg.norm(reprojection_jacobian(P1, X)[0] - x1, axis=1)
    e2 = np.linalg.norm(reprojection_jacobian(P2, X)[0] - x2, axis=1)
    return e1, e2


def triangulation_covariance(P1: npt.ArrayLike, P2: npt.ArrayLike, X: npt.ArrayLike, sigma_px: float = 1.0) -> Array:
    """First-order covariance of triangulated points for isotropic pixel noise.

    Cov(X) = sigma^2 (J^T J)^-1 with J the (4 x 3) Jacobian of both projections at X.

    Args:
        P1, P2: shape (3, 4).  X: shape (N, 3), mm.  sigma_px: pixel noise (1 sigma), px.

    Returns:
        shape (N, 3, 3), mm^2.
    """
    P1 = check_matrix(P1, (3, 4), "P1")
    P2 = check_matrix(P2, (3, 4), "P2")
    X = check_points(X, 3, "X")
    J = np.concatenate([reprojection_jacobian(P1, X)[1], reprojection_jacobian(P2, X)[1]], axis=1)
    return sigma_px**2 * inverse_3x3(J.transpose(0, 2, 1) @ J)
