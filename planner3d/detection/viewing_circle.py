"""The image intensifier's circular field of view (thesis Section 6.1: the GUI cropped to it).

Outside the field the C-arm screen is black (apart from burned-in text); inside, even behind
metal, the image is brighter than the black border. The field is the largest bright connected
region; its boundary points are fitted by a circle, robustly (text touching the rim is dropped).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ViewingCircle:
    """The circular field: centre (x, y) and radius, raw pixels."""

    centre_px: tuple[float, float]
    radius_px: float

    def contains(self, points_px: npt.ArrayLike, margin_px: float = 0.0) -> npt.NDArray[np.bool_]:
        """Per point (N,): inside the field shrunk by ``margin_px``."""
        d = np.asarray(points_px, dtype=np.float64) - self.centre_px
        return np.hypot(d[:, 0], d[:, 1]) <= self.radius_px - margin_px

    def mask(self, shape: tuple[int, int], margin_px: float = 0.0) -> npt.NDArray[np.bool_]:
        """Boolean image of ``shape`` (H, W), True inside the field shrunk by ``margin_px``."""
        ys, xs = np.ogrid[0 : shape[0], 0 : shape[1]]
        return (xs - self.centre_px[0]) ** 2 + (ys - self.centre_px[1]) ** 2 <= (self.radius_px - margin_px) ** 2


def fit_circle(points: Array) -> tuple[Array, float]:
    """Algebraic least-squares circle (Kasa) through points (N, 2): centre (2,), radius."""
    A = np.column_stack([2 * points, np.ones(len(points))])
    b = np.sum(points**2, axis=1)
    (cx, cy, c), *_ = np.linalg.lstsq(A, b, rcond=None)
    return np.array([cx, cy]), float(np.sqrt(c + cx**2 + cy**2))


def bright_level(image: np.ndarray, percent: float) -> float:
    """``np.percentile(image, percent)`` (linear interpolation), from a histogram for 8/16-bit images.

    Sorting a megapixel image for one order statistic costs more than the whole circle fit; the
    cumulative histogram of integer grey levels gives the same two neighbouring order statistics.
    """
    if image.dtype not in (np.uint8, np.uint16):
        return float(np.percentile(image.astype(np.float32), percent))
    cumulative = np.cumsum(np.bincount(image.ravel()))
    position = percent / 100.0 * (image.size - 1)
    below = int(np.floor(position))
    lo, hi = np.searchsorted(cumulative, [below + 1, min(below + 2, image.size)])
    return float(lo + (position - below) * (hi - lo))


def find_viewing_circle(image: np.ndarray, source: str = "image", min_radius_fraction: float = 0.25) -> ViewingCircle:
    """Find the circular field of a C-arm image.

    Args:
        image: shape (H, W), grey, uint8 or uint16.
        source: a name for messages (the image file).
        min_radius_fraction: the field's radius must be at least this fraction of min(H, W).

    Raises:
        PlannerError: no bright region, or one that is not a circle (an image without a circular
            field, or a crop of one).
    """
    grey = image.astype(np.float32)
    level = bright_level(image, 99.5)
    if level <= 0:
        raise PlannerError(f"{source}: the image is black: no circular field")
    # black border against a brighter field: Otsu's level on a smoothed image (noise-proof)
    smooth = cv2.GaussianBlur(grey, (0, 0), 3.0)
    smooth *= np.float32(255.0 / level)  # in place: the image-sized temporaries cost more than the blur
    scaled = np.clip(smooth, 0, 255, out=smooth).astype(np.uint8)
    otsu, _ = cv2.threshold(scaled, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    bright = (scaled > min(otsu, 0.35 * 255)).astype(np.uint8)
    bright = cv2.morphologyEx(bright, cv2.MORPH_CLOSE, np.ones((15, 15), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(bright, connectivity=8)
    if count < 2:
        raise PlannerError(f"{source}: no bright region: no circular field")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    region = (labels == largest).astype(np.uint8)
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    boundary = max(contours, key=len)[:, 0, :].astype(np.float64)
    h, w = image.shape[:2]
    on_border = (boundary[:, 0] <= 0) | (boundary[:, 1] <= 0) | (boundary[:, 0] >= w - 1) | (boundary[:, 1] >= h - 1)
    if on_border.mean() > 0.5:
        raise PlannerError(
            f"{source}: the bright region fills the image: no circular field (an image cropped inside its field?)"
        )
    points = boundary[~on_border]
    centre, radius = fit_circle(points)
    for _ in range(5):  # drop boundary points of text or notches touching the rim
        residual = np.abs(np.hypot(*(points - centre).T) - radius)
        keep = residual < max(3.0, 3.0 * np.median(residual))
        centre, radius = fit_circle(points[keep])
    inliers = np.abs(np.hypot(*(points - centre).T) - radius) < 3.0
    if inliers.mean() < 0.7 or radius < min_radius_fraction * min(h, w):
        raise PlannerError(
            f"{source}: the bright region is not a circular field "
            f"(fit radius {radius:.0f} px, {inliers.mean():.0%} of its rim on the circle)"
        )
    # the region's edge lies half a pixel inside the last bright pixel centres
    return ViewingCircle((float(centre[0]), float(centre[1])), radius + 0.5)
