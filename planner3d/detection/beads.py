"""Small round metal markers (implanted tantalum beads, small spheres) in an X-ray image.

The same detector family as the calibration spheres (``spheres``): the attenuation image
(log background - log image), candidates at the local maxima of a centre-surround response at
the expected scale, each measured against a background plane fitted in an annulus around it
(``spheres.measure_blob``: weighted centroid re-centred until it stops, radius from the second
moment, refusal of rings, crescents and elongated blobs). Tuned for markers a few pixels across
on real images, where most local maxima are *not* markers, a candidate is kept only when

- it stands out of the noise: its peak attenuation above the local background is at least
  ``MIN_CONTRAST_SIGMAS`` times the image noise (noise, film grain, soft-tissue texture);
- it is the size asked for: the second-moment radius within ``RADIUS_RANGE`` of the expected
  one (faint large discs, lead letters' strokes and bone edges are larger or not round);
- it is round: principal-moment ratio below ``MAX_ELONGATION`` (bone edges, wires, letters);
- it is on its own: against the wide background its half-maximum region closes inside the
  measuring window (a lead letter's stroke, a wider dark structure it is the darkest part of,
  run out of it), and little of its background annulus is as dark as the blob
  (``MAX_DARK_SURROUND``);
A marker whose background is clipped (the image saturated in the annulus around it, where the
background and so the centroid cannot be measured properly, ``MAX_CLIPPED_FRACTION``) is kept
but flagged ``clipped``: callers may leave it out.

The image's field (the bright, non-black region) is found from the image itself: real
intensifier fields are not perfect circles once distortion-corrected.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.detection.spheres import (
    annulus_plane,
    attenuation_image,
    noise_level,
    smooth_wide,
    weighted_centroid,
    window,
)

Array = npt.NDArray[np.float64]

#: Accepted measured radius, as a fraction of the expected radius.
RADIUS_RANGE = (0.5, 1.8)
#: Peak excess attenuation over the local background, in noise sigmas.
MIN_CONTRAST_SIGMAS = 20.0
#: Candidate threshold on the centre-surround response, in its noise sigmas.
THRESHOLD_SIGMAS = 15.0
#: Principal second-moment ratio of a round blob.
MAX_ELONGATION = 1.6
#: Against the wide background a marker's region at this fraction of its peak closes around it;
#: a lead letter's flat stroke stays connected (a marker on a washer's ring or a bone does not).
WIDE_LEVEL = 0.8
#: Levels (fractions of the peak) at which a blob's region must be round and of the size asked for;
#: the first is the half maximum, the higher ones separate two touching beads.
REGION_LEVELS = (0.5, 0.65, 0.8)
#: Fraction of the background annulus allowed to be as dark as half the blob's peak.
MAX_DARK_SURROUND = 0.15
#: Fraction of saturated (or black) pixels allowed in the background annulus.
MAX_CLIPPED_FRACTION = 0.05
#: The field is where the smoothed image is brighter than this fraction of its 99th percentile.
FIELD_LEVEL = 0.12


@dataclass(frozen=True, eq=False)
class BeadDetections:
    """Markers found in one image.

    Attributes:
        centres_px: shape (N, 2), sub-pixel centres, raw pixels (x right, y down).
        radii_px: shape (N,), imaged radius estimates, px.
        contrast_sigmas: shape (N,), peak excess attenuation in noise sigmas.
        clipped: shape (N,), True where the image is clipped (saturated) around the marker: its
            background cannot be measured there, so its centre is less certain.
    """

    centres_px: Array
    radii_px: Array
    contrast_sigmas: Array
    clipped: npt.NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.centres_px)


def field_mask(image: np.ndarray, margin_px: float) -> npt.NDArray[np.bool_]:
    """The image's exposed field (largest bright region, holes filled), shrunk by ``margin_px``; shape (H, W)."""
    grey = cv2.GaussianBlur(image.astype(np.float32), (0, 0), 4.0)
    level = FIELD_LEVEL * float(np.percentile(grey, 99))
    bright = (grey > level).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(bright, connectivity=8)
    if count < 2:
        return np.zeros(image.shape, dtype=bool)
    region = (labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))).astype(np.uint8)
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(region)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    size = int(2 * np.ceil(margin_px) + 1)
    return cv2.erode(filled, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))).astype(bool)


def detect_beads(image: np.ndarray, diameter_px: float, mask: npt.NDArray[np.bool_] | None = None) -> BeadDetections:
    """Find small round markers of about ``diameter_px`` and their sub-pixel centres.

    Args:
        image: shape (H, W), grey (uint8 or uint16), metal dark on light.
        diameter_px: the markers' expected imaged diameter, px.
        mask: shape (H, W), where to look (default: the image's field, ``field_mask``).

    Returns:
        BeadDetections, strongest first.
    """
    r = 0.5 * float(diameter_px)
    a = attenuation_image(image, 2.0 * r)
    inside = field_mask(image, 3 * r + 12) if mask is None else mask
    if not inside.any():
        return BeadDetections(np.zeros((0, 2)), np.zeros(0), np.zeros(0), np.zeros(0, dtype=bool))
    a32 = a.astype(np.float32)
    response = cv2.GaussianBlur(a32, (0, 0), max(0.5 * r, 0.7)) - smooth_wide(a32, 1.5 * r + 1.0)
    size = 2 * max(1, int(np.floor(r))) + 1
    clipped = (
        (image >= np.iinfo(image.dtype).max) | (image <= 0) if image.dtype.kind == "u" else np.zeros(image.shape, bool)
    )
    # the noise is measured where the image is not clipped (a saturated background has none)
    unclipped = inside & ~cv2.dilate(clipped.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    if unclipped.sum() < 0.05 * max(inside.sum(), 1):
        unclipped = inside
    peaks = (response >= cv2.dilate(response, np.ones((size, size), np.uint8))) & inside
    ys, xs = np.nonzero(peaks & (response > THRESHOLD_SIGMAS * noise_level(response, unclipped)))
    order = np.argsort(-response[ys, xs])
    sigma = pixel_noise(a, unclipped)
    found: list[tuple[Array, float, float, bool]] = []
    for x, y in zip(xs[order], ys[order]):
        if any(np.hypot(x - f[0][0], y - f[0][1]) < f[1] + 1.0 for f in found):
            continue  # a second maximum on a blob already measured
        measured = measure_bead(a, np.array([x, y], dtype=np.float64), r, [f[0] for f in found])
        if measured is None:
            continue
        centre, radius, excess = measured
        contrast = excess / sigma
        if contrast < MIN_CONTRAST_SIGMAS:
            continue
        found.append((centre, radius, contrast, clipped_fraction(clipped, centre, r) > MAX_CLIPPED_FRACTION))
    return BeadDetections(
        np.array([f[0] for f in found], dtype=np.float64).reshape(-1, 2),
        np.array([f[1] for f in found], dtype=np.float64),
        np.array([f[2] for f in found], dtype=np.float64),
        np.array([f[3] for f in found], dtype=bool),
    )


def measure_bead(
    attenuation: Array, start: Array, radius: float, others: list[Array]
) -> tuple[Array, float, float] | None:
    """Centre (2,), half-maximum radius and peak excess of the bead near ``start``, or None if it is none.

    In a window around ``start`` (already-found beads ``others`` masked out): a background plane
    fitted in the annulus [r + 2, r + 5] (``spheres.annulus_plane``, robust to a neighbour
    crossing it); the excess attenuation's weighted centroid in a fixed disc of r + 1.5,
    re-centred until it stops moving; then the half-maximum region connected to the centre:
    its equivalent radius must lie in ``RADIUS_RANGE`` times r, it must be round
    (``MAX_ELONGATION``) and stay clear of the window's edge (a stroke, an edge, a large disc run
    out of it), and its background annulus must not be as dark as the blob (``MAX_DARK_SURROUND``).
    """
    half = int(np.ceil(2.5 * radius + 7))
    h, w = attenuation.shape
    x0, y0 = int(start[0]) - half, int(start[1]) - half
    if x0 < 0 or y0 < 0 or x0 + 2 * half + 1 > w or y0 + 2 * half + 1 > h:
        return None
    local = attenuation[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1].copy()
    offset = np.array([x0, y0], dtype=np.float64)
    gy, gx = np.mgrid[0 : local.shape[0], 0 : local.shape[1]]
    for c in others:
        c = c - offset
        if np.all(np.abs(c) < 3 * half):
            local[(gx - c[0]) ** 2 + (gy - c[1]) ** 2 <= (radius + 1.5) ** 2] = np.nan
    centre = start - offset
    for _ in range(3):
        b0, bx, by = annulus_plane(local, centre, radius + 2.0, radius + 5.0)
        excess = np.nan_to_num(local - (b0 + bx * (gx - centre[0]) + by * (gy - centre[1])), nan=0.0)
        centre = weighted_centroid(np.maximum(excess, 0.0), centre, radius + 1.5, window=radius + 2.0)
    core = (gx - centre[0]) ** 2 + (gy - centre[1]) ** 2 <= max(0.5 * radius, 1.0) ** 2
    peak = float(excess[core].mean()) if core.any() else 0.0
    if peak <= 0:
        return None
    row, col = int(round(centre[1])), int(round(centre[0]))
    level = np.nan_to_num(local, nan=0.0)
    if half_maximum_region(level > WIDE_LEVEL * level[row, col], row, col) is None:
        return None  # against the wide background, a larger dark structure (a lead letter's stroke)
    for fraction in REGION_LEVELS:  # two touching beads separate at a higher level than one's half maximum
        region = half_maximum_region(excess > fraction * peak, row, col)
        if region is None:
            return None  # runs out of the window: a stroke, an edge, a large disc
        equivalent = float(np.sqrt(region.sum() / np.pi)) * np.sqrt(np.log(2.0) / np.log(1.0 / fraction))
        if equivalent < RADIUS_RANGE[0] * radius:
            return None
        points = np.column_stack([gx[region], gy[region]]).astype(np.float64)
        eigenvalues = (
            np.linalg.eigvalsh(np.cov(points.T) + 1e-9 * np.eye(2)) if len(points) > 2 else np.array([0.0, 1.0])
        )
        if equivalent <= RADIUS_RANGE[1] * radius and eigenvalues[1] <= MAX_ELONGATION * max(eigenvalues[0], 1e-9):
            break
    else:
        return None
    d2 = (gx - centre[0]) ** 2 + (gy - centre[1]) ** 2
    ring = (d2 >= (radius + 2.0) ** 2) & (d2 < (radius + 5.0) ** 2) & np.isfinite(local)
    if np.mean(excess[ring] > 0.5 * peak) > MAX_DARK_SURROUND:
        return None  # the blob's surroundings are as dark as it is: part of a letter or a wider structure
    return centre + offset, equivalent, peak


def half_maximum_region(above: npt.NDArray[np.bool_], row: int, col: int) -> npt.NDArray[np.bool_] | None:
    """The 4-connected region of ``above`` holding pixel (row, col); None if empty or touching the window's edge."""
    _, labels = cv2.connectedComponents(above.astype(np.uint8), connectivity=4)
    label = labels[row, col]
    if label == 0:
        return None
    region = labels == label
    if region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any():
        return None
    return region


def pixel_noise(attenuation: Array, inside: npt.NDArray[np.bool_]) -> float:
    """Robust sigma of the attenuation's pixel noise in the field: MAD of its high-pass residual."""
    a32 = attenuation.astype(np.float32)
    return noise_level((a32 - cv2.GaussianBlur(a32, (0, 0), 2.0)).astype(np.float64), inside) * np.sqrt(2.0)


def clipped_fraction(clipped: npt.NDArray[np.bool_], centre: Array, radius: float) -> float:
    """Fraction of clipped (saturated or black) pixels in the annulus [r + 2, r + 5] px around a blob."""
    ys, xs, patch = window(clipped.astype(np.float64), centre, radius + 5.0)
    d2 = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2
    ring = (d2 >= (radius + 2.0) ** 2) & (d2 < (radius + 5.0) ** 2)
    return float(patch[ring].mean()) if ring.any() else 0.0
