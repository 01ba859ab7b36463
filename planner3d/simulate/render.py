"""One X-ray image: rays through each raw pixel, exact line integrals, then the video chain.

A raw pixel's ray is found by undoing the true distortion (raw -> ideal pixel) and back-projecting
the ideal pixel through the true P. Each body is evaluated only over the raw-pixel box its
bounds project to; small metal bodies are supersampled (``supersample``² rays per pixel, the
pixel's transmission is the mean of the rays' transmissions), large faint ones use one ray per
pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.geometry.camera import project
from planner3d.simulate.intensifier import IntensifierField, VideoChain, video_chain
from planner3d.simulate.raycast import Body

Array = npt.NDArray[np.float64]

#: Grid step of the exact inverse distortion before interpolation for one-ray-per-pixel bodies, px.
COARSE_STEP_PX = 8


@dataclass(frozen=True, eq=False)
class Exposure:
    """What one image sees: the true camera, the true distortion, the image size and field stop.

    Attributes:
        P: (3, 4) world -> ideal pixels.
        field: the true distortion (ideal -> raw).
        width_px, height_px: image size.
        field_centre_px: (2,) centre of the circular field, raw px.
        field_radius_px: its radius, px.
    """

    P: Array
    field: IntensifierField
    width_px: int
    height_px: int
    field_centre_px: tuple[float, float]
    field_radius_px: float

    @cached_property
    def _inverse_M(self) -> Array:
        return np.linalg.inv(self.P[:, :3])

    def source(self) -> Array:
        """(3,) the X-ray source (camera centre), world mm."""
        return -self._inverse_M @ self.P[:, 3]

    def directions(self, ideal_px: Array) -> Array:
        """Unit world directions of the rays through ideal pixels (N, 2) -> (N, 3)."""
        Minv = self._inverse_M
        x, y = ideal_px[:, 0], ideal_px[:, 1]
        d = np.stack(
            [Minv[k, 0] * x + Minv[k, 1] * y + Minv[k, 2] for k in range(3)], axis=1
        )  # no BLAS (see raycast._dot)
        return d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]

    @cached_property
    def ideal_map(self) -> Array:
        """(H, W, 2) ideal pixel of each raw pixel centre in the field's box (NaN outside it)."""
        return dense_ideal_map(self)

    @cached_property
    def direction_map(self) -> Array:
        """(H, W, 3) float32 unit world direction of each raw pixel centre's ray (NaN outside the field)."""
        c = np.asarray(self.field.centre_px)
        x = (self.ideal_map[..., 0] - c[0]).astype(np.float32)  # NaN outside the field stays NaN
        y = (self.ideal_map[..., 1] - c[1]).astype(np.float32)
        Minv = self._inverse_M
        offset = Minv[:, :2] @ c + Minv[:, 2]
        out = np.empty((self.height_px, self.width_px, 3), dtype=np.float32)
        for k in range(3):  # float32 is ample (direction error ~1e-8 rad): these rays serve only the faint bodies
            out[..., k] = np.float32(Minv[k, 0]) * x + np.float32(Minv[k, 1]) * y + np.float32(offset[k])
        out /= np.sqrt(np.sum(out * out, axis=-1, keepdims=True))
        return out

    def raw_of_world(self, X_world: npt.ArrayLike) -> Array:
        """Raw pixels of world points (N, 3) -> (N, 2): P, then the distortion."""
        return self.field.distort(project(self.P, X_world))

    def pixel_box(self, body: Body, margin_px: int = 3) -> tuple[int, int, int, int] | None:
        """(x0, y0, x1, y1) raw-pixel box (exclusive end) where the body can show, clipped to the field."""
        lo, hi = body.bounds_mm
        t = np.linspace(0.0, 1.0, 5)
        grid = np.stack(np.meshgrid(t, t, t, indexing="ij"), axis=-1).reshape(-1, 3)
        shell = grid[np.any((grid == 0) | (grid == 1), axis=1)]
        raw = self.raw_of_world(lo + shell * (hi - lo))
        cx, cy = self.field_centre_px
        r = self.field_radius_px + 2
        x0 = max(int(np.floor(raw[:, 0].min())) - margin_px, 0, int(cx - r))
        y0 = max(int(np.floor(raw[:, 1].min())) - margin_px, 0, int(cy - r))
        x1 = min(int(np.ceil(raw[:, 0].max())) + margin_px + 1, self.width_px, int(cx + r) + 1)
        y1 = min(int(np.ceil(raw[:, 1].max())) + margin_px + 1, self.height_px, int(cy + r) + 1)
        return None if x0 >= x1 or y0 >= y1 else (x0, y0, x1, y1)


def dense_ideal_map(exposure: Exposure) -> Array:
    """Ideal pixel of every raw pixel centre inside the circular field, (H, W, 2) (NaN elsewhere).

    The exact inverse is computed on a ``COARSE_STEP_PX`` grid and its (small, smooth) offset
    ideal - raw interpolated bilinearly at the pixel centres: error below 0.01 px, used for the
    faint one-ray-per-pixel bodies and as the starting point of the exact sub-pixel rays.
    """
    h, w = exposure.height_px, exposure.width_px
    step = COARSE_STEP_PX
    cx, cy = exposure.field_centre_px
    r = exposure.field_radius_px + 2
    gx0, gy0 = step * np.floor((cx - r) / step), step * np.floor((cy - r) / step)
    gx = np.arange(gx0, cx + r + 2 * step, step)
    gy = np.arange(gy0, cy + r + 2 * step, step)
    grid = np.stack(np.meshgrid(gx, gy), axis=-1)
    offset = exposure.field.undistort(grid, tolerance_px=1e-6) - grid
    map_x, map_y = np.meshgrid(
        (np.arange(w) - gx0).astype(np.float32) / step, (np.arange(h) - gy0).astype(np.float32) / step
    )
    out = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), axis=-1)
    for k in range(2):
        out[..., k] += cv2.remap(offset[..., k].astype(np.float32), map_x, map_y, cv2.INTER_LINEAR)
    cx, cy = exposure.field_centre_px
    yy, xx = np.ogrid[:h, :w]
    out[(xx - cx) ** 2 + (yy - cy) ** 2 > (exposure.field_radius_px + 2) ** 2] = np.nan
    return out


def line_integrals(bodies: list[Body], exposure: Exposure, supersample: int = 4) -> Array:
    """Sum of -mu * chord over the bodies, as the log of each raw pixel's transmission, (H, W).

    Args:
        bodies: what is in the beam.
        exposure: camera, distortion and image.
        supersample: rays per pixel side for ``fine`` bodies.

    Returns:
        (H, W) log transmission (0 where nothing is crossed).
    """
    h, w = exposure.height_px, exposure.width_px
    log_t = np.zeros((h, w))
    origin = exposure.source()
    for body in bodies:
        box = exposure.pixel_box(body)
        if box is None:
            continue
        x0, y0, x1, y1 = box
        if body.fine:
            log_t[y0:y1, x0:x1] += _fine_log_transmission(body, exposure, origin, box, supersample)
            continue
        dirs = exposure.direction_map[y0:y1, x0:x1].reshape(-1, 3)
        valid = np.isfinite(dirs[:, 0])
        if valid.all():
            chord = body.chord(origin, dirs)
        else:
            chord = np.zeros(dirs.shape[0], dtype=np.float32)
            chord[valid] = body.chord(origin, dirs[valid])
        log_t[y0:y1, x0:x1] -= body.mu_per_mm * chord.reshape(y1 - y0, x1 - x0)
    return log_t


def _box_ideal(exposure: Exposure, box: tuple[int, int, int, int]) -> tuple[Array, Array, Array]:
    """Ideal pixels of the raw pixel centres of ``box`` and the map's derivatives along raw x and y, each (h, w, 2)."""
    x0, y0, x1, y1 = box
    centre = exposure.ideal_map[y0:y1, x0:x1]
    if np.isnan(centre).any():  # a box reaching past the field: start those rays from the raw pixel
        raw_centre = np.stack(np.meshgrid(np.arange(x0, x1, dtype=np.float64), np.arange(y0, y1, dtype=np.float64)), -1)
        centre = np.where(np.isnan(centre), raw_centre, centre)
    d_dx = np.gradient(centre, axis=1) if x1 - x0 > 1 else np.broadcast_to([1.0, 0.0], centre.shape)
    d_dy = np.gradient(centre, axis=0) if y1 - y0 > 1 else np.broadcast_to([0.0, 1.0], centre.shape)
    return centre, d_dx, d_dy


def subpixel_rays(
    exposure: Exposure, box: tuple[int, int, int, int], supersample: int, pixels: tuple[Array, Array] | None = None
) -> Array:
    """Unit world directions of ``supersample``² rays per raw pixel, (n, s, s, 3).

    The ideal pixel of each sub-ray starts from the dense map plus its local Jacobian and is
    refined on the exact distortion to 1e-5 px.

    Args:
        exposure: the image.
        box: (x0, y0, x1, y1) raw-pixel box.
        supersample: rays per pixel side.
        pixels: (rows, cols) inside the box to cover (default: all of it, row-major).
    """
    x0, y0, x1, y1 = box
    centre, d_dx, d_dy = _box_ideal(exposure, box)
    if pixels is None:
        rows, cols = np.divmod(np.arange((y1 - y0) * (x1 - x0)), x1 - x0)
    else:
        rows, cols = pixels
    offsets = (np.arange(supersample) + 0.5) / supersample - 0.5
    oy, ox = offsets[None, :, None, None], offsets[None, None, :, None]
    guess = (
        centre[rows, cols][:, None, None] + ox * d_dx[rows, cols][:, None, None] + oy * d_dy[rows, cols][:, None, None]
    )
    raw = np.stack(
        np.broadcast_arrays((cols + x0)[:, None, None] + ox[..., 0], (rows + y0)[:, None, None] + oy[..., 0]), -1
    )
    ideal = exposure.field.undistort(raw.reshape(-1, 2), guess.reshape(-1, 2), tolerance_px=1e-5)
    return exposure.directions(ideal).reshape(raw.shape[:-1] + (3,))


def _fine_log_transmission(body: Body, exposure: Exposure, origin: Array, box, supersample: int) -> Array:
    """Log of each pixel's mean transmission: one ray inside and outside, ``supersample``² rays on the outline.

    A pixel is on the outline when the rays through its four corners do not all agree on hitting
    the body (its neighbours are included, so a grazing outline is not missed).
    """
    x0, y0, x1, y1 = box
    h, w = y1 - y0, x1 - x0
    centre, d_dx, d_dy = _box_ideal(exposure, box)
    mu = body.mu_per_mm
    chord = body.chord(origin, exposure.directions(centre.reshape(-1, 2))).reshape(h, w)
    # pixel corners on a shared (h + 1, w + 1) grid, each from its nearest pixel centre and the Jacobian
    r = np.minimum(np.arange(h + 1), h - 1)
    c = np.minimum(np.arange(w + 1), w - 1)
    sy = np.where(np.arange(h + 1) < h, -0.5, 0.5)[:, None, None]
    sx = np.where(np.arange(w + 1) < w, -0.5, 0.5)[None, :, None]
    corner = centre[r][:, c] + sx * d_dx[r][:, c] + sy * d_dy[r][:, c]
    grid = body.chord(origin, exposure.directions(corner.reshape(-1, 2))).reshape(h + 1, w + 1) > 0
    hits = np.stack([grid[:-1, :-1], grid[:-1, 1:], grid[1:, :-1], grid[1:, 1:]])
    outline = (hits.any(axis=0) != hits.all(axis=0)) | (hits.any(axis=0) != (chord > 0))
    grown = outline.copy()
    grown[1:] |= outline[:-1]
    grown[:-1] |= outline[1:]
    grown[:, 1:] |= outline[:, :-1]
    grown[:, :-1] |= outline[:, 1:]
    out = -mu * chord
    rows, cols = np.nonzero(grown)
    if rows.size:
        dirs = subpixel_rays(exposure, box, supersample, (rows, cols))
        sub = body.chord(origin, dirs.reshape(-1, 3)).reshape(dirs.shape[:-1])
        out[rows, cols] = np.log(np.exp(-mu * sub).mean(axis=(1, 2)))
    return out


def coverage(body: Body, exposure: Exposure, supersample: int = 8) -> tuple[Array, tuple[int, int, int, int]]:
    """Fraction of each raw pixel covered by the body's image (a test oracle helper).

    Returns:
        (coverage (h, w) in [0, 1] over the body's pixel box, the box (x0, y0, x1, y1)).
    """
    box = exposure.pixel_box(body)
    if box is None:
        raise ValueError(f"{body.name} is not in the image")
    dirs = subpixel_rays(exposure, box, supersample)
    hit = body.chord(exposure.source(), dirs.reshape(-1, 3)).reshape(dirs.shape[:-1]) > 0
    return hit.mean(axis=(1, 2)).reshape(box[3] - box[1], box[2] - box[0]), box


def render_image(
    bodies: list[Body],
    exposure: Exposure,
    chain: VideoChain,
    rng: np.random.Generator,
    text: tuple[str, ...] = (),
    supersample: int = 4,
) -> npt.NDArray[np.uint8]:
    """The 8-bit C-arm screen image of ``bodies``, shape (H, W) uint8."""
    return video_chain(line_integrals(bodies, exposure, supersample), chain, rng, text)
