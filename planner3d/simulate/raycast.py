"""Exact line integrals: the chord length of each ray through convex solids and shells.

Directions may be float64 (metal, supersampled) or float32 (faint bodies; about 1e-4 mm).

A ray is x(t) = origin + t * d with a unit direction d, so t is in mm. Each convex piece
(``Slab``, ``Ellipsoid``, ``Cylinder``) gives the interval of t inside it; a ``Body`` is the
intersection of pieces (one interval) minus holes (each hole is cut as body ∩ hole, also one
interval), so its chord length is exact: no voxels, no sampling along the ray.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]

_EPS = 1e-12


def _dot(dirs: Array, v: Array) -> Array:
    """(N, 3) · (3,) -> (N,) elementwise, not through BLAS: the rounding then does not depend on the
    machine's thread count, so a seed renders the same image everywhere."""
    v = np.asarray(v).astype(dirs.dtype)
    return dirs[:, 0] * v[0] + dirs[:, 1] * v[1] + dirs[:, 2] * v[2]


@dataclass(frozen=True, eq=False)
class Slab:
    """lo <= n · x <= hi for a unit normal n (one side may be infinite)."""

    normal: Array
    lo: float
    hi: float

    def interval(self, origin: Array, dirs: Array) -> tuple[Array, Array]:
        """t-interval inside the slab; dirs (N, 3) -> two (N,) arrays (empty when t0 > t1)."""
        a = float(self.normal @ origin)
        b = _dot(dirs, self.normal)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_lo = (self.lo - a) / b
            t_hi = (self.hi - a) / b
        t0, t1 = np.minimum(t_lo, t_hi), np.maximum(t_lo, t_hi)
        parallel = np.abs(b) < _EPS
        if parallel.any():
            inside = self.lo <= a <= self.hi
            t0[parallel] = -np.inf if inside else np.inf
            t1[parallel] = np.inf if inside else -np.inf
        return t0, t1


def _quadratic_interval(qa: Array, qb: Array, qc: Array) -> tuple[Array, Array]:
    """Roots of qa t^2 + qb t + qc <= 0 for qa > 0 (numerically stable form)."""
    disc = qb * qb - 4.0 * qa * qc
    hit = disc > 0
    root = np.sqrt(np.where(hit, disc, 0.0))
    q = -0.5 * (qb + np.copysign(root, qb))
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = q / qa
        r2 = np.where(q != 0, qc / q, r1)
    t0 = np.where(hit, np.minimum(r1, r2), np.inf)
    t1 = np.where(hit, np.maximum(r1, r2), -np.inf)
    return t0, t1


@dataclass(frozen=True, eq=False)
class Ellipsoid:
    """(x - c)^T A (x - c) <= 1 with A symmetric positive definite (a sphere: A = I / R^2)."""

    centre: Array
    A: Array

    def interval(self, origin: Array, dirs: Array) -> tuple[Array, Array]:
        o = origin - self.centre
        Ad = np.stack([_dot(dirs, self.A[:, j]) for j in range(3)], axis=1)
        qb = 2.0 * _dot(Ad, o)
        return _quadratic_interval(np.einsum("ij,ij->i", Ad, dirs), qb, float(o @ self.A @ o) - 1.0)


@dataclass(frozen=True, eq=False)
class Cylinder:
    """Infinite circular cylinder: distance from the axis (point p, unit direction u) <= radius."""

    point: Array
    axis: Array
    radius: float

    def interval(self, origin: Array, dirs: Array) -> tuple[Array, Array]:
        o = origin - self.point
        o_perp = o - (o @ self.axis) * self.axis
        axis = self.axis.astype(dirs.dtype)
        d_perp = dirs - _dot(dirs, axis)[:, None] * axis[None, :]
        qa = np.einsum("ij,ij->i", d_perp, d_perp)
        qb = 2.0 * _dot(d_perp, o_perp)
        qc = float(o_perp @ o_perp) - self.radius**2
        degenerate = qa < _EPS
        t0, t1 = _quadratic_interval(np.where(degenerate, 1.0, qa), qb, qc)
        inside = qc <= 0
        t0 = np.where(degenerate, -np.inf if inside else np.inf, t0)
        t1 = np.where(degenerate, np.inf if inside else -np.inf, t1)
        return t0, t1


Piece = Slab | Ellipsoid | Cylinder


def convex_interval(pieces: tuple[Piece, ...], origin: Array, dirs: Array) -> tuple[Array, Array]:
    """(t0, t1), each (N,): the part of each ray inside all pieces (empty where t0 >= t1)."""
    t0 = np.full(dirs.shape[0], -np.inf, dtype=dirs.dtype)
    t1 = np.full(dirs.shape[0], np.inf, dtype=dirs.dtype)
    for piece in pieces:
        a, b = piece.interval(origin, dirs)
        np.maximum(t0, a, out=t0)
        np.minimum(t1, b, out=t1)
    np.maximum(t0, 0.0, out=t0)  # nothing behind the source
    return t0, t1


@dataclass(frozen=True, eq=False)
class Body:
    """One material region: the intersection of ``pieces`` minus (disjoint) ``holes``.

    Attributes:
        name: for messages and the scene record.
        mu_per_mm: linear attenuation coefficient, 1/mm.
        pieces: convex pieces whose intersection is the solid.
        holes: each a tuple of convex pieces cut out of the solid (holes must not overlap).
        bounds_mm: (2, 3) [min, max] corners of a box containing the body, world mm.
        fine: small, high-contrast body: supersample its edges (metal spheres, washers).
    """

    name: str
    mu_per_mm: float
    pieces: tuple[Piece, ...]
    bounds_mm: Array
    holes: tuple[tuple[Piece, ...], ...] = field(default_factory=tuple)
    fine: bool = False

    def chord(self, origin: Array, dirs: Array) -> Array:
        """Chord length through the body, (N,) mm."""
        t0, t1 = convex_interval(self.pieces, origin, dirs)
        length = np.maximum(t1 - t0, 0.0)
        for hole in self.holes:  # body ∩ hole: the body's interval cut by the hole's pieces
            h0, h1 = convex_interval(hole, origin, dirs)
            length -= np.maximum(np.minimum(t1, h1) - np.maximum(t0, h0), 0.0)
        return np.maximum(length, 0.0)

    def corners(self) -> Array:
        """(8, 3) corners of ``bounds_mm``."""
        lo, hi = self.bounds_mm
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def sphere(name: str, centre_mm: npt.ArrayLike, diameter_mm: float, mu_per_mm: float, fine: bool = True) -> Body:
    """A solid ball."""
    c = np.asarray(centre_mm, dtype=np.float64)
    r = diameter_mm / 2.0
    return Body(name, mu_per_mm, (Ellipsoid(c, np.eye(3) / r**2),), np.array([c - r, c + r]), fine=fine)


def ellipsoid(
    name: str, centre_mm: npt.ArrayLike, axes: npt.ArrayLike, semi_axes_mm: npt.ArrayLike, mu_per_mm: float
) -> Body:
    """A solid ellipsoid; ``axes`` (3, 3) has the unit principal directions as columns."""
    c = np.asarray(centre_mm, dtype=np.float64)
    U = np.asarray(axes, dtype=np.float64)
    s = np.asarray(semi_axes_mm, dtype=np.float64)
    A = U @ np.diag(1.0 / s**2) @ U.T
    half = np.sqrt(np.diag(U @ np.diag(s**2) @ U.T))  # exact half-extents of an ellipsoid
    return Body(name, mu_per_mm, (Ellipsoid(c, A),), np.array([c - half, c + half]))


def _box_pieces(T: Array, size: Array) -> tuple[Slab, ...]:
    p = T[:3, 3]
    return tuple(Slab(T[:3, i], float(T[:3, i] @ p - size[i] / 2), float(T[:3, i] @ p + size[i] / 2)) for i in range(3))


def _box_bounds(T: Array, size: Array) -> Array:
    half = np.abs(T[:3, :3]) @ (np.asarray(size) / 2.0)
    return np.array([T[:3, 3] - half, T[:3, 3] + half])


def box(name: str, T_world_box: npt.ArrayLike, size_mm: npt.ArrayLike, mu_per_mm: float) -> Body:
    """A solid box of ``size_mm`` (3,) centred on the frame ``T_world_box`` (4, 4), edges along its axes."""
    T = np.asarray(T_world_box, dtype=np.float64)
    size = np.asarray(size_mm, dtype=np.float64)
    return Body(name, mu_per_mm, _box_pieces(T, size), _box_bounds(T, size))


def tube(
    name: str, T_world_tube: npt.ArrayLike, width_mm: float, length_mm: float, wall_mm: float, mu_per_mm: float
) -> Body:
    """A square tube along the frame's z axis (open ends), centred on the frame."""
    T = np.asarray(T_world_tube, dtype=np.float64)
    outer = np.array([width_mm, width_mm, length_mm])
    inner = np.array([width_mm - 2 * wall_mm, width_mm - 2 * wall_mm, length_mm + 2.0])
    return Body(name, mu_per_mm, _box_pieces(T, outer), _box_bounds(T, outer), holes=(_box_pieces(T, inner),))


def ring(
    name: str,
    centre_mm: npt.ArrayLike,
    normal: npt.ArrayLike,
    inner_diameter_mm: float,
    outer_diameter_mm: float,
    thickness_mm: float,
    mu_per_mm: float,
    fine: bool = False,
) -> Body:
    """A flat annulus (a washer, a yoke ring): thickness along ``normal``, hole of ``inner_diameter_mm``."""
    c = np.asarray(centre_mm, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    h = thickness_mm / 2.0
    slab = Slab(n, float(n @ c - h), float(n @ c + h))
    pieces = (slab, Cylinder(c, n, outer_diameter_mm / 2.0))
    holes = ((Cylinder(c, n, inner_diameter_mm / 2.0),),) if inner_diameter_mm > 0 else ()
    r = outer_diameter_mm / 2.0
    half = r * np.sqrt(np.clip(1.0 - n**2, 0.0, 1.0)) + h * np.abs(n)
    return Body(name, mu_per_mm, pieces, np.array([c - half, c + half]), holes=holes, fine=fine)


def rod(
    name: str,
    start_mm: npt.ArrayLike,
    end_mm: npt.ArrayLike,
    diameter_mm: float,
    mu_per_mm: float,
    bore_mm: float = 0.0,
) -> Body:
    """A cylinder (optionally a tube with a bore) from ``start_mm`` to ``end_mm``."""
    a, b = np.asarray(start_mm, dtype=np.float64), np.asarray(end_mm, dtype=np.float64)
    length = float(np.linalg.norm(b - a))
    u = (b - a) / length
    pieces = (Slab(u, float(u @ a), float(u @ b)), Cylinder(a, u, diameter_mm / 2.0))
    holes = ((Cylinder(a, u, bore_mm / 2.0),),) if bore_mm > 0 else ()
    half = diameter_mm / 2.0 * np.sqrt(np.clip(1.0 - u**2, 0.0, 1.0))
    return Body(name, mu_per_mm, pieces, np.array([np.minimum(a, b) - half, np.maximum(a, b) + half]), holes=holes)


def half_cylinder_shell(
    name: str,
    T_world_shell: npt.ArrayLike,
    outer_radius_mm: float,
    thickness_mm: float,
    length_mm: float,
    mu_per_mm: float,
) -> Body:
    """The upper half (local z >= 0) of a cylindrical shell along the local y axis of ``T_world_shell`` (4, 4).

    A bent foam sheet on the bed as an abdomen: the frame's origin is on the cylinder's axis.
    """
    T = np.asarray(T_world_shell, dtype=np.float64)
    p, y, z = T[:3, 3], T[:3, 1], T[:3, 2]
    pieces = (
        Slab(y, float(y @ p - length_mm / 2), float(y @ p + length_mm / 2)),
        Slab(z, float(z @ p), np.inf),
        Cylinder(p, y, outer_radius_mm),
    )
    hole = (Cylinder(p, y, outer_radius_mm - thickness_mm),)
    r = outer_radius_mm
    box_centre = T @ np.array([0.0, 0.0, r / 2, 1.0])
    half = np.abs(T[:3, :3]) @ np.array([r, length_mm / 2, r / 2])
    return Body(name, mu_per_mm, pieces, np.array([box_centre[:3] - half, box_centre[:3] + half]), holes=(hole,))
