"""Image-intensifier distortion: maps between raw (measured) and corrected pixel coordinates.

Two models (thesis Section 3.2.4, recommendations 8.2):

- ``ThesisRadial``: the thesis's radial model, raw -> corrected,
  x_c = c + L(r) (x_raw - c), L(r) = 1 + k1 r + k2 r^2, r = |x_raw - c| in px, c fixed (image or
  viewing-circle centre).
- ``IntensifierDistortion``: a richer model for an image intensifier, corrected -> raw, with a free
  centre, even radial terms to 6th order (Broers et al.), an S-curve term (a rotation growing with
  radius, Chintalapani et al.) and decentring (tangential) terms:
  x_raw = c + L(rho) Rot(phi(rho)) d + t(d),  d = x_c - c,  rho = |d| / r0,
  L = 1 + k1 rho^2 + k2 rho^4 + k3 rho^6,  phi = s1 rho + s2 rho^2 (rad),
  t = Brown decentring with p1, p2 (px at rho = 1).

Each model maps both ways; the direction it is *defined* in is analytic, the other is solved by a
vectorised Newton iteration to 1e-10 px. Parameters are stored in the units named in ``to_dict``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar, Protocol

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.errors import ConvergenceError
from planner3d.geometry.checks import check_points

Array = npt.NDArray[np.float64]

NEWTON_TOLERANCE_PX = 1e-10
NEWTON_MAX_ITERATIONS = 50


class DistortionModel(Protocol):
    """What every distortion model offers (frozen dataclasses)."""

    name: ClassVar[str]
    direction: ClassVar[str]

    def to_corrected(self, raw_px: npt.ArrayLike) -> Array: ...

    def to_raw(self, corrected_px: npt.ArrayLike) -> Array: ...

    def to_raw_with(self, params: Array, corrected: Array) -> Array:
        """``to_raw`` (N, 2) with other parameters and no input checks (for optimisers): ``params``
        (P,) as ``parameters()``, or (P, N), each point with its own (a finite-difference Jacobian
        steps every parameter in one call)."""
        ...

    def parameters(self) -> Array: ...

    def with_parameters(self, values: Array) -> DistortionModel: ...

    def to_dict(self) -> dict: ...


@dataclass(frozen=True)
class ThesisRadial:
    """The thesis's radial model (Section 3.2.4), defined raw -> corrected.

    Attributes:
        centre_px: (x, y) centre of distortion, px; fixed during calibration.
        k1_per_px: coefficient of r, 1/px.
        k2_per_px2: coefficient of r^2, 1/px^2.
    """

    centre_px: tuple[float, float]
    k1_per_px: float = 0.0
    k2_per_px2: float = 0.0

    name: ClassVar[str] = "thesis_radial"
    direction: ClassVar[str] = "raw_to_corrected"

    def to_corrected(self, raw_px: npt.ArrayLike) -> Array:
        """Raw pixels (N, 2) -> corrected pixels (N, 2)."""
        raw = check_points(raw_px, 2, "raw_px")
        c = np.asarray(self.centre_px)
        d = raw - c
        r = np.linalg.norm(d, axis=1, keepdims=True)
        return c + (1.0 + self.k1_per_px * r + self.k2_per_px2 * r**2) * d

    def to_raw(self, corrected_px: npt.ArrayLike) -> Array:
        """Corrected pixels (N, 2) -> raw pixels (N, 2), by Newton on the radius."""
        return self.to_raw_with(self.parameters(), check_points(corrected_px, 2, "corrected_px"))

    def to_raw_with(self, params: Array, corrected: Array) -> Array:
        """``to_raw`` with other parameters (k1, k2) and no input checks (for optimisers).

        The model is radial, so only r_raw has to be found from r_c = r (1 + k1 r + k2 r^2).
        """
        k1, k2 = params
        c = np.asarray(self.centre_px)
        d = corrected - c
        rc = np.sqrt(np.sum(d**2, axis=1))
        r = rc.copy()
        for _ in range(NEWTON_MAX_ITERATIONS):
            step = (r * (1.0 + k1 * r + k2 * r**2) - rc) / (1.0 + 2.0 * k1 * r + 3.0 * k2 * r**2)
            r -= step
            if np.all(np.abs(step) < NEWTON_TOLERANCE_PX):
                break
        else:
            raise ConvergenceError(
                "radial distortion inversion did not converge "
                f"(k1 = {np.max(k1):.3g}/px, k2 = {np.max(k2):.3g}/px²): the model folds the image over"
            )
        scale = np.divide(r, rc, out=np.ones_like(rc), where=rc > 0)
        return c + scale[:, np.newaxis] * d

    def parameters(self) -> Array:
        """The calibrated parameters (k1, k2), in 1/px and 1/px^2."""
        return np.array([self.k1_per_px, self.k2_per_px2])

    def with_parameters(self, values: Array) -> ThesisRadial:
        return replace(self, k1_per_px=float(values[0]), k2_per_px2=float(values[1]))

    def to_dict(self) -> dict:
        return {
            "model": self.name,
            "direction": self.direction,
            "centre_px": [float(v) for v in self.centre_px],
            "k1_per_px": self.k1_per_px,
            "k2_per_px2": self.k2_per_px2,
            "equation": "corrected = c + (1 + k1*r + k2*r^2) * (raw - c), r = |raw - c| in px",
        }


@dataclass(frozen=True)
class IntensifierDistortion:
    """Radial (6th order) + S-curve + decentring model, defined corrected -> raw.

    Attributes:
        centre_px: (x, y) centre c, px (free in calibration).
        radius_px: r0, the normalising radius, px (fixed: about the viewing-circle radius).
        radial: (k1, k2, k3) of rho^2, rho^4, rho^6, dimensionless.
        s_curve_rad: (s1, s2), rotation phi = s1 rho + s2 rho^2, radians.
        tangential_px: (p1, p2), decentring at rho = 1, px.
    """

    centre_px: tuple[float, float]
    radius_px: float = 500.0
    radial: tuple[float, float, float] = (0.0, 0.0, 0.0)
    s_curve_rad: tuple[float, float] = (0.0, 0.0)
    tangential_px: tuple[float, float] = (0.0, 0.0)

    name: ClassVar[str] = "intensifier"
    direction: ClassVar[str] = "corrected_to_raw"

    def to_raw(self, corrected_px: npt.ArrayLike) -> Array:
        """Corrected pixels (N, 2) -> raw pixels (N, 2), analytic."""
        return self.to_raw_with(self.parameters(), check_points(corrected_px, 2, "corrected_px"))

    def to_raw_with(self, params: Array, corrected: Array) -> Array:
        """``to_raw`` with other parameters (as ``parameters()``) and no input checks (for optimisers)."""
        cx, cy, k1, k2, k3, s1, s2, p1, p2 = params
        r0 = self.radius_px
        x, y = (corrected[:, 0] - cx) / r0, (corrected[:, 1] - cy) / r0
        rho2 = x * x + y * y
        gain = 1.0 + rho2 * (k1 + rho2 * (k2 + rho2 * k3))
        phi = s1 * np.sqrt(rho2) + s2 * rho2
        cos, sin = gain * np.cos(phi), gain * np.sin(phi)
        p1, p2 = p1 / r0, p2 / r0
        raw_x = cos * x - sin * y + 2 * p1 * x * y + p2 * (rho2 + 2 * x * x)
        raw_y = sin * x + cos * y + p1 * (rho2 + 2 * y * y) + 2 * p2 * x * y
        return np.column_stack([cx + r0 * raw_x, cy + r0 * raw_y])

    def to_corrected(self, raw_px: npt.ArrayLike) -> Array:
        """Raw pixels (N, 2) -> corrected pixels (N, 2), by Newton on the 2D map."""
        raw = check_points(raw_px, 2, "raw_px")
        return invert_map(self.to_raw, raw)

    def parameters(self) -> Array:
        """(cx, cy, k1, k2, k3, s1, s2, p1, p2): px, dimensionless, rad, px."""
        return np.array([*self.centre_px, *self.radial, *self.s_curve_rad, *self.tangential_px])

    def with_parameters(self, values: Array) -> IntensifierDistortion:
        v = [float(x) for x in values]
        return replace(
            self,
            centre_px=(v[0], v[1]),
            radial=(v[2], v[3], v[4]),
            s_curve_rad=(v[5], v[6]),
            tangential_px=(v[7], v[8]),
        )

    def to_dict(self) -> dict:
        return {
            "model": self.name,
            "direction": self.direction,
            "centre_px": [float(v) for v in self.centre_px],
            "radius_px": self.radius_px,
            "radial_k1_k2_k3": list(self.radial),
            "s_curve_rad_s1_s2": list(self.s_curve_rad),
            "tangential_px_p1_p2": list(self.tangential_px),
            "equation": (
                "raw = c + r0*(L(rho)*Rot(phi(rho))*u + t(u)), u = (corrected - c)/r0, rho = |u|, "
                "L = 1 + k1 rho^2 + k2 rho^4 + k3 rho^6, phi = s1 rho + s2 rho^2, "
                "t = (2 p1 x y + p2 (rho^2 + 2 x^2), p1 (rho^2 + 2 y^2) + 2 p2 x y)/r0"
            ),
        }


def invert_map(forward, target: Array) -> Array:
    """Solve forward(x) = target for x, row by row, by Newton with a numerical 2x2 Jacobian.

    Args:
        forward: a function (N, 2) -> (N, 2), smooth and close to the identity.
        target: shape (N, 2).

    Returns:
        shape (N, 2), x with |forward(x) - target| < 1e-10 px.

    Raises:
        PlannerError: the iteration did not converge (the map folds over: parameters far outside
            any real image intensifier).
    """
    x = target.copy()
    h = 1e-4
    for _ in range(NEWTON_MAX_ITERATIONS):
        f = forward(x)
        error = f - target
        if np.max(np.abs(error), initial=0.0) < NEWTON_TOLERANCE_PX:
            return x
        jx = (forward(x + [h, 0.0]) - forward(x - [h, 0.0])) / (2 * h)
        jy = (forward(x + [0.0, h]) - forward(x - [0.0, h])) / (2 * h)
        det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
        dx = (jy[:, 1] * error[:, 0] - jy[:, 0] * error[:, 1]) / det
        dy = (-jx[:, 1] * error[:, 0] + jx[:, 0] * error[:, 1]) / det
        x = x - np.stack([dx, dy], axis=1)
    if np.max(np.abs(forward(x) - target), initial=0.0) < 1e-6:
        return x
    raise ConvergenceError("distortion inversion did not converge: the distortion parameters fold the image over")


def undistortion_maps(model: DistortionModel, shape: tuple[int, int]) -> tuple[Array, Array]:
    """cv2.remap maps that turn a raw image into a corrected one of the same size.

    Args:
        model: the view's distortion model.
        shape: (height, width) of the image, px.

    Returns:
        map_x, map_y: float32 arrays of ``shape``: the raw pixel each corrected pixel samples.
    """
    height, width = shape
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    raw = model.to_raw(np.column_stack([xs.ravel(), ys.ravel()]))
    return raw[:, 0].reshape(shape).astype(np.float32), raw[:, 1].reshape(shape).astype(np.float32)


def undistort_image(image: np.ndarray, model: DistortionModel) -> np.ndarray:
    """The distortion-corrected image (same size and dtype; outside the raw image is black)."""
    map_x, map_y = undistortion_maps(model, image.shape[:2])
    return cv2.remap(image, map_x, map_y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
