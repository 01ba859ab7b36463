"""The true image intensifier: its distortion field and its video chain.

Distortion (``IntensifierField``, defined ideal -> raw, i.e. raw = D(ideal)) is built from three
physical causes, deliberately not from the polynomial models a planner fits
(``planner3d.geometry.distortion``):

1. Pincushion of the curved input screen: X-rays land on a spherical input phosphor (radius
   ``screen_radius_px``, apex on the detector plane, convex towards the source) and the electron
   optics image its *arc length* onto the flat output. A ray at angle a = atan(r / f) from the
   axis meets the sphere at polar angle b, and r_raw = rho * b: exact geometry, all orders in r.
2. S-distortion: the axial part of the Earth's magnetic field turns the electrons about the
   axis by an angle that grows with their path length, phi(r) = s_edge * (sqrt(1 + (r/l)^2) - 1)
   / (sqrt(1 + (r_e/l)^2) - 1) (rad; s_edge at the field edge r_e).
3. Transverse deflection: the field's component across the tube pushes electrons sideways by
   ``deflection_px`` * (r / r_e)^2 (a vector, perpendicular to that component); gravity sags the
   tube, moving the distortion centre.

4. A smooth local residual of a few tenths of a pixel (``field_distortion``: screen shape,
   non-uniform electron optics, the field's non-uniformity), added to the ideal pixel before the
   global terms; part of it follows the magnetic field.

Items 2-4 depend on the C's orientation (``field_for_pose``): the field differs between
poses and, slightly, after re-positioning. The video chain (``video_chain``) adds quantum noise
(Poisson statistics in their Gaussian limit), blur, output-brightness vignetting, automatic
brightness control, an 8-bit display curve (metal dark, background light), black outside the
circular field and burned-in text.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cached_property

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.simulate.field_distortion import LocalField, LocalFieldBuild

Array = npt.NDArray[np.float64]

MODEL_NAME = "simulator_spherical_screen"
INVERSE_ITERATIONS = 30
INVERSE_TOLERANCE_PX = 1e-9
TABLE_STEP_PX = 0.05


@dataclass(frozen=True)
class IntensifierField:
    """One image's true distortion, raw = D(ideal) (module docstring).

    Attributes:
        centre_px: (x, y) the tube's axis on the image, px.
        focal_px: source-to-image distance, px.
        screen_radius_px: radius of the spherical input screen, px.
        s_edge_rad: S-distortion rotation at ``edge_radius_px``, rad.
        s_length_px: path-length scale l of the S-distortion, px.
        deflection_px: (dx, dy) transverse deflection at ``edge_radius_px``, px.
        edge_radius_px: radius of the field edge, px.
        local: the smooth local residual (item 4), or None.
    """

    centre_px: tuple[float, float]
    focal_px: float
    screen_radius_px: float
    s_edge_rad: float
    s_length_px: float
    deflection_px: tuple[float, float]
    edge_radius_px: float = 500.0
    local: LocalField | None = None

    def screen_radius_raw(self, r: Array) -> Array:
        """Raw radius r_raw = rho * b of an ideal radius r (pincushion only), px; shape as r."""
        f, rho = self.focal_px, self.screen_radius_px
        a = np.arctan(r / f)
        t = (f + rho) * np.cos(a) - np.sqrt(np.maximum(rho**2 - ((f + rho) * np.sin(a)) ** 2, 0.0))
        return rho * np.arctan2(t * np.sin(a), f + rho - t * np.cos(a))

    def s_angle(self, r: Array) -> Array:
        """S-distortion rotation phi(r), rad; shape as r."""
        ell = self.s_length_px
        norm = np.sqrt(1.0 + (self.edge_radius_px / ell) ** 2) - 1.0
        return self.s_edge_rad * (np.sqrt(1.0 + (r / ell) ** 2) - 1.0) / norm

    @cached_property
    def _radial_table(self) -> tuple[Array, Array, Array, Array, Array]:
        """(r, a, b, scale, slope) on a 0.05 px grid to 1200 px.

        raw - c = [[a, -b], [b, a]] (ideal - c) + push, with a = s cos phi, b = s sin phi, s = rho b(r) / r
        (``scale``); ``slope`` = d(r s)/dr. Linear interpolation of these smooth functions is exact
        to about 1e-7 px.
        """
        r = np.arange(0.0, 1200.0 + TABLE_STEP_PX, TABLE_STEP_PX)
        scale = np.ones_like(r)
        scale[1:] = self.screen_radius_raw(r[1:]) / r[1:]
        phi = self.s_angle(r)
        slope = np.gradient(r * scale, r)
        return r, scale * np.cos(phi), scale * np.sin(phi), scale, slope

    def distort(self, ideal_px: npt.ArrayLike) -> Array:
        """Ideal pixels -> raw pixels.

        Args:
            ideal_px: shape (..., 2), px.

        Returns:
            shape (..., 2), px.
        """
        ideal = np.asarray(ideal_px, dtype=np.float64)
        if self.local is not None:
            ideal = ideal + self.local.displacement(ideal)
        c = np.asarray(self.centre_px)
        dx, dy = ideal[..., 0] - c[0], ideal[..., 1] - c[1]
        r = np.hypot(dx, dy)
        table_r, table_a, table_b = self._radial_table[:3]
        a, b = np.interp(r, table_r, table_a), np.interp(r, table_r, table_b)
        push = (r / self.edge_radius_px) ** 2
        raw = np.empty_like(ideal)
        raw[..., 0] = c[0] + a * dx - b * dy + push * self.deflection_px[0]
        raw[..., 1] = c[1] + b * dx + a * dy + push * self.deflection_px[1]
        return raw

    def undistort(
        self, raw_px: npt.ArrayLike, guess_px: npt.ArrayLike | None = None, tolerance_px: float = INVERSE_TOLERANCE_PX
    ) -> Array:
        """Raw pixels -> ideal pixels (fixed-point iteration on D).

        Args:
            raw_px: shape (..., 2), px.
            guess_px: optional starting ideal pixels, same shape (speeds up dense maps).
            tolerance_px: stop when no point moves more than this, px.

        Returns:
            shape (..., 2), px, with D(result) = raw_px.
        """
        raw = np.asarray(raw_px, dtype=np.float64)
        ideal = raw.copy() if guess_px is None else np.array(guess_px, dtype=np.float64)
        table_r, _, _, table_scale, table_slope = self._radial_table
        c = np.asarray(self.centre_px)
        for _ in range(INVERSE_ITERATIONS):
            error = raw - self.distort(ideal)
            if np.max(np.abs(error), initial=0.0) < tolerance_px:
                break
            # Newton-like step: the radial part of the error over the radial slope, the rest over the scale.
            d = ideal - c
            r = np.maximum(np.hypot(d[..., 0], d[..., 1]), 1e-9)[..., None]
            u = d / r
            e_radial = np.sum(error * u, axis=-1, keepdims=True)
            slope = np.interp(r, table_r, table_slope)
            scale = np.interp(r, table_r, table_scale)
            ideal += e_radial / slope * u + (error - e_radial * u) / scale
        return ideal

    def to_json(self) -> dict:
        """The field as a JSON object (stored in a case's ground truth)."""
        out = {"model": MODEL_NAME, "direction": "ideal_to_raw"}
        for key, value in asdict(self).items():
            if key != "local":
                out[key] = list(value) if isinstance(value, tuple) else value
        out["local"] = None if self.local is None else self.local.to_json()
        out["equation"] = (
            "raw = c + (rho*b(r)/r) Rot(phi(r)) (x - c) + (r/r_e)^2 deflection, x = ideal + d(ideal) (local), "
            "r = |x - c|; b: polar angle where the ray at atan(r/f) meets a sphere of radius rho tangent to the "
            "detector plane; phi(r) = s_edge*(sqrt(1+(r/l)^2)-1)/(sqrt(1+(r_e/l)^2)-1)"
        )
        return out

    @classmethod
    def from_json(cls, data: dict) -> IntensifierField:
        """Rebuild a field from ``to_json`` output."""
        return cls(
            centre_px=tuple(data["centre_px"]),
            focal_px=float(data["focal_px"]),
            screen_radius_px=float(data["screen_radius_px"]),
            s_edge_rad=float(data["s_edge_rad"]),
            s_length_px=float(data["s_length_px"]),
            deflection_px=tuple(data["deflection_px"]),
            edge_radius_px=float(data["edge_radius_px"]),
            local=LocalField.from_json(data["local"]) if data.get("local") else None,
        )


@dataclass(frozen=True)
class IntensifierBuild:
    """The tube and its surroundings, fixed for a session; ``field_for_pose`` derives each image's field.

    Attributes:
        screen_radius_mm: input-screen radius, mm (500 mm gives about 21 px of pincushion at the edge).
        earth_field_ut: (3,) magnetic field in the bed frame, microtesla.
        s_per_ut_rad: S-rotation at the edge per microtesla of axial field, rad.
        s_intrinsic_rad: S-rotation at the edge with no field (residual of the tube's shielding), rad.
        s_length_px: path-length scale of the S-distortion, px.
        deflection_per_ut_px: transverse deflection at the edge per microtesla across the tube, px.
        centre_offset_px: (2,) the tube's axis minus the image centre at no sag, px.
        sag_px: shift of the axis per unit of gravity across the tube, px.
        local: the tube's local distortion (``field_distortion``), or None.
    """

    screen_radius_mm: float = 500.0
    earth_field_ut: tuple[float, float, float] = (10.0, 20.0, -40.0)
    s_per_ut_rad: float = 2.0e-4
    s_intrinsic_rad: float = 0.004
    s_length_px: float = 300.0
    deflection_per_ut_px: float = 0.12
    centre_offset_px: tuple[float, float] = (3.0, -2.0)
    sag_px: float = 4.0
    local: LocalFieldBuild | None = None


def field_for_pose(
    build: IntensifierBuild,
    image_centre_px: npt.ArrayLike,
    focal_px: float,
    pixel_mm: float,
    R_cam_bed: npt.ArrayLike,
    edge_radius_px: float = 500.0,
    drift_px: npt.ArrayLike | None = None,
) -> IntensifierField:
    """The distortion of one image, from the tube's orientation in the magnetic field and gravity.

    Args:
        build: the session's tube.
        image_centre_px: (2,) image centre, px.
        focal_px: source-to-image distance, px.
        pixel_mm: pixel pitch, mm.
        R_cam_bed: (3, 3) rotation bed -> camera (rows: image x, image y, beam, in the bed frame).
        edge_radius_px: radius of the field edge, px.
        drift_px: (K, 2) this image's drift of the local distortion (``LocalFieldBuild.for_field``), or None.
    """
    R = np.asarray(R_cam_bed, dtype=np.float64)
    b = np.asarray(build.earth_field_ut, dtype=np.float64)
    b_img = R @ b  # (across x, across y, along the beam)
    gravity_img = R @ np.array([0.0, 0.0, -1.0])
    centre = np.asarray(image_centre_px, dtype=np.float64) + build.centre_offset_px + build.sag_px * gravity_img[:2]
    return IntensifierField(
        centre_px=(float(centre[0]), float(centre[1])),
        focal_px=float(focal_px),
        screen_radius_px=build.screen_radius_mm / pixel_mm,
        s_edge_rad=build.s_intrinsic_rad + build.s_per_ut_rad * float(b_img[2]),
        s_length_px=build.s_length_px,
        deflection_px=(
            float(-build.deflection_per_ut_px * b_img[1]),
            float(build.deflection_per_ut_px * b_img[0]),
        ),
        edge_radius_px=edge_radius_px,
        local=None if build.local is None else build.local.for_field(image_centre_px, b_img, drift_px),
    )


@dataclass(frozen=True)
class VideoChain:
    """Image-intensifier and camera settings of the video chain.

    Attributes:
        photons_per_px: mean X-ray quanta per pixel of unattenuated beam (after the C-arm's frame
            averaging); sets the quantum noise.
        blur_sigma_px: Gaussian blur of the tube and camera, px.
        vignetting: relative brightness loss at the field edge (output side).
        field_centre_px: (2,) centre of the circular field stop, px.
        field_radius_px: its radius, px.
        black_level, white_level: display grey of no light and of the brightest field (ABC), 0..255.
        gamma: display exponent (the TV chain's compression).
        abc_percentile: automatic brightness control brings this percentile of the field to white.
        scatter_fraction: share of the detected light that is scatter (a broad blur of the primary).
        scatter_sigma_px: the scatter's spread, px.
        output_bits: the stored image's depth (8: uint8, 12: uint16 in 0..4095).
        text_in_field: also burn an annotation line into the field itself (near its top edge).
    """

    photons_per_px: float = 6000.0
    blur_sigma_px: float = 0.9
    vignetting: float = 0.22
    field_centre_px: tuple[float, float] = (639.5, 511.5)
    field_radius_px: float = 500.0
    black_level: float = 18.0
    white_level: float = 225.0
    gamma: float = 0.6
    abc_percentile: float = 97.0
    scatter_fraction: float = 0.0
    scatter_sigma_px: float = 80.0
    output_bits: int = 8
    text_in_field: bool = False


def video_chain(
    log_transmission: npt.ArrayLike, chain: VideoChain, rng: np.random.Generator, text: tuple[str, ...] = ()
) -> npt.NDArray[np.uint8]:
    """From the line integrals to the 8-bit screen image.

    Args:
        log_transmission: (H, W) sum over materials of -mu * chord per pixel (<= 0).
        chain: the chain's settings.
        rng: the noise generator (quantum noise).
        text: lines burned in at the top left and bottom left (outside the field).

    Returns:
        (H, W) uint8 (uint16 for ``output_bits`` > 8): metal dark on a light background, black outside the field.
    """
    log_t = np.asarray(log_transmission, dtype=np.float64)
    h, w = log_t.shape
    y, x = np.ogrid[:h, :w]
    r2 = (
        ((x - chain.field_centre_px[0]) ** 2 + (y - chain.field_centre_px[1]) ** 2) / chain.field_radius_px**2
    ).astype(np.float32)
    mask = np.clip((chain.field_radius_px * (1.0 - np.sqrt(r2))) / np.float32(1.5) + np.float32(0.5), 0.0, 1.0)
    lit = mask > 0
    quanta = np.zeros((h, w), dtype=np.float32)
    # Poisson quanta in their Gaussian limit (mean = variance = expected count, >= several hundred here):
    # one normal draw per pixel keeps the random stream, and so the image, stable under tiny input changes
    expected = chain.photons_per_px * np.exp(log_t[lit])
    quanta[lit] = np.maximum(expected + np.sqrt(expected) * rng.standard_normal(expected.size), 0.0)
    light = cv2.GaussianBlur(quanta * np.float32(1.0 / chain.photons_per_px), (0, 0), chain.blur_sigma_px)
    if chain.scatter_fraction > 0:
        light = np.float32(1.0 - chain.scatter_fraction) * light + np.float32(chain.scatter_fraction) * scatter(
            light, chain.scatter_sigma_px
        )
    light *= np.float32(1.0) - np.float32(chain.vignetting) * r2
    inside = light[mask >= 1.0]
    reference = np.percentile(inside[:: max(1, inside.size // 20000)], chain.abc_percentile) if inside.size else 1.0
    level = np.clip(light * np.float32(1.0 / max(float(reference), 1e-6)), 0.0, 1.05) ** np.float32(chain.gamma)
    grey = (np.float32(chain.black_level) + np.float32(chain.white_level - chain.black_level) * level) * mask
    full = (1 << chain.output_bits) - 1
    grey *= np.float32(full / 255.0)
    image = np.clip(np.rint(grey), 0, full).astype(np.uint8 if chain.output_bits <= 8 else np.uint16)
    burn_in_text(image, text, value=235 * full // 255)
    if chain.text_in_field and text:
        x = int(chain.field_centre_px[0] - 0.3 * chain.field_radius_px)
        y = int(chain.field_centre_px[1] - 0.88 * chain.field_radius_px)
        _put_text(image, text[0], (x, y), 235 * full // 255)
    return image


def scatter(light: npt.NDArray[np.float32], sigma_px: float) -> npt.NDArray[np.float32]:
    """The scattered part of the light: a broad Gaussian blur of it (on an 8x coarser grid), same shape."""
    h, w = light.shape
    small = cv2.resize(light, (max(1, w // 8), max(1, h // 8)), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma_px / 8.0)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)


def _put_text(image: np.ndarray, line: str, origin: tuple[int, int], value: int) -> None:
    """One anti-aliased line of grey ``value`` at ``origin``, in place, on a uint8 or uint16 image."""
    if image.dtype == np.uint8:
        cv2.putText(image, line, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.65, value, 1, cv2.LINE_AA)
        return
    ink = np.zeros(image.shape, dtype=np.uint8)  # OpenCV draws text on 8-bit images only
    cv2.putText(ink, line, origin, cv2.FONT_HERSHEY_SIMPLEX, 0.65, 255, 1, cv2.LINE_AA)
    alpha = ink.astype(np.float32) / 255.0
    image[:] = np.rint(alpha * value + (1.0 - alpha) * image).astype(image.dtype)


def burn_in_text(image: np.ndarray, lines: tuple[str, ...], value: int = 235) -> None:
    """Write annotation lines (grey ``value``) into the top-left (first half) and bottom-left corners, in place."""
    top, bottom = lines[: (len(lines) + 1) // 2], lines[(len(lines) + 1) // 2 :]
    for i, line in enumerate(top):
        _put_text(image, line, (12, 28 + 26 * i), value)
    for i, line in enumerate(bottom):
        y = image.shape[0] - 16 - 26 * (len(bottom) - 1 - i)
        _put_text(image, line, (12, y), value)
