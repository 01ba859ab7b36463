"""The 2D picking layout's windows onto the X-rays: which part of an image a tab shows, at what zoom (pure).

In the picking layout each image is a flat rectangle ("plane", fixed size, in the scene's units)
facing the tab's camera; what the rectangle shows is a *texture* cut from the full-resolution
image by the server (``texture``): zoom and pan change the cut, not the camera, so each image
zooms and pans on its own. A ``Viewport`` maps between the image's raw pixels (x right, y down,
top-left pixel centre at (0, 0)), the texture and the plane's local coordinates (x right, y down,
origin at the plane's centre).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.geometry.checks import check_points

Array = npt.NDArray[np.float64]

#: Zoom limits (1 = the whole image fits the plane).
MIN_ZOOM, MAX_ZOOM = 1.0, 16.0


@dataclass(frozen=True)
class Viewport:
    """A window onto an image of ``image_size`` (W, H) px shown on a ``plane_size`` (w, h) plane.

    Attributes:
        image_size: (W, H), px.  plane_size: (w, h), scene units (the plane's aspect is the image's).
        texture_width: the texture's width, texels (its height follows the plane's aspect).
        centre_px: (x, y), the image pixel at the plane's centre.
        zoom: 1 shows the whole image, 2 half of it across, ...
    """

    image_size: tuple[int, int]
    plane_size: tuple[float, float]
    texture_width: int
    centre_px: tuple[float, float]
    zoom: float = 1.0

    @property
    def texture_size(self) -> tuple[int, int]:
        """(width, height) of the texture, texels."""
        w, h = self.plane_size
        return self.texture_width, max(1, int(round(self.texture_width * h / w)))

    @property
    def px_per_texel(self) -> float:
        W, H = self.image_size
        tw, th = self.texture_size
        return max(W / tw, H / th) / self.zoom

    @property
    def units_per_px(self) -> float:
        """Plane units per image pixel at this zoom."""
        return self.plane_size[0] / self.texture_size[0] / self.px_per_texel

    def local_from_pixel(self, pixels: npt.ArrayLike) -> Array:
        """Raw pixels (N, 2) -> plane-local points (N, 2)."""
        px = check_points(pixels, 2, "pixels")
        return (px - np.asarray(self.centre_px)) * self.units_per_px

    def pixel_from_local(self, local: npt.ArrayLike) -> Array:
        """Plane-local points (N, 2) -> raw pixels (N, 2); inverse of ``local_from_pixel``."""
        xy = check_points(local, 2, "local")
        return xy / self.units_per_px + np.asarray(self.centre_px)

    def inside(self, pixels: npt.ArrayLike, margin: float = 0.0) -> npt.NDArray[np.bool_]:
        """Which pixels (N, 2) fall on the plane (within ``margin`` of its size, a fraction)."""
        half = np.asarray(self.plane_size) * (0.5 + margin)
        return np.all(np.abs(self.local_from_pixel(pixels)) <= half, axis=1)

    def texture(self, image: np.ndarray) -> npt.NDArray[np.uint8]:
        """The texture (th, tw, 3) uint8 this viewport shows of a grey uint8 image (H, W): one affine resampling."""
        tw, th = self.texture_size
        s = self.px_per_texel
        cx, cy = self.centre_px
        # texel (u, v) centre -> image pixel: centre + (u + 0.5 - tw / 2) * s
        M = np.array([[s, 0.0, cx + s * (0.5 - tw / 2.0)], [0.0, s, cy + s * (0.5 - th / 2.0)]])
        interpolation = cv2.INTER_LINEAR
        if s > 1.5:  # a zoomed-out view: area-average the image first, then cut
            small = cv2.resize(image, None, fx=1.0 / s, fy=1.0 / s, interpolation=cv2.INTER_AREA)
            M = np.array(
                [
                    [1.0, 0.0, (cx + s * (0.5 - tw / 2.0) + 0.5) / s - 0.5],
                    [0.0, 1.0, (cy + s * (0.5 - th / 2.0) + 0.5) / s - 0.5],
                ]
            )
            image, interpolation = small, cv2.INTER_LINEAR
        grey = cv2.warpAffine(
            image,
            M,
            (tw, th),
            flags=interpolation | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        return np.repeat(grey[:, :, np.newaxis], 3, axis=2)

    def zoomed(self, factor: float, about_px: npt.ArrayLike | None = None) -> Viewport:
        """Zoom by ``factor`` keeping the pixel ``about_px`` (default the centre) where it is on the plane."""
        zoom = float(np.clip(self.zoom * factor, MIN_ZOOM, MAX_ZOOM))
        centre = np.asarray(self.centre_px, dtype=np.float64)
        about = centre if about_px is None else np.asarray(about_px, dtype=np.float64)
        centre = about + (centre - about) * self.zoom / zoom
        return replace(self, zoom=zoom, centre_px=tuple(float(v) for v in centre)).clamped()

    def panned(self, shift_local: npt.ArrayLike, start: Viewport | None = None) -> Viewport:
        """Drag the image by ``shift_local`` (plane units) from ``start`` (default this viewport)."""
        base = start or self
        centre = np.asarray(base.centre_px) - np.asarray(shift_local, dtype=np.float64) / base.units_per_px
        return replace(base, centre_px=tuple(float(v) for v in centre)).clamped()

    def fit(self) -> Viewport:
        """The whole image, centred."""
        W, H = self.image_size
        return replace(self, zoom=1.0, centre_px=((W - 1) / 2.0, (H - 1) / 2.0))

    def clamped(self) -> Viewport:
        """The centre kept on the image (a pan never loses it)."""
        W, H = self.image_size
        x, y = np.clip(self.centre_px, [0.0, 0.0], [W - 1.0, H - 1.0])
        return replace(self, centre_px=(float(x), float(y)))


def fitted_viewport(image_size: tuple[int, int], plane_width: float, texture_width: int) -> Viewport:
    """The whole image on a plane ``plane_width`` wide (its height from the image's aspect)."""
    W, H = image_size
    return Viewport(
        (int(W), int(H)), (float(plane_width), float(plane_width) * H / W), int(texture_width), (0.0, 0.0)
    ).fit()
