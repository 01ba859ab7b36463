"""Sphere blobs in an X-ray image and their sub-pixel centres (thesis Sections 4.3.4, 6.1.1).

Default pipeline (``detect_spheres``):

1. Attenuation image: the smooth background (vignetting, perspex, soft tissue) is estimated by a
   grey-level closing larger than any sphere, and a = log(background) - log(image): metal is dark
   on a light background, so a is the sphere's line integral up to the video chain.
2. Candidates: local maxima of a centre-surround response at the spheres' scale inside the
   viewing circle (a sphere on a wider dark structure is still found on its own).
3. Centre: the background-subtracted attenuation's weighted centroid in a disc, re-centred until
   it stops moving (a sphere's chord-length profile is symmetric about its centre's image), and
   the radius from its second moment. Two touching spheres (the cone beam merges some pairs)
   are fitted jointly as a sum of sphere profiles.

``detect_spheres_thesis`` is the thesis's baseline (threshold, Canny, contours,
minEnclosingCircle, radius and viewing-circle filters), kept for comparison.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import scipy.optimize

from planner3d.detection.viewing_circle import ViewingCircle
from planner3d.errors import ConvergenceError
from planner3d.geometry.optimise import require_converged

Array = npt.NDArray[np.float64]

CENTROID_ITERATIONS = 8
BACKGROUND_REDUCTION = 4
WINDOW_MARGIN_PX = 3.0
#: A blob must clear the field's rim by this much beyond its radius to count, px.
RIM_CLEARANCE_PX = 2.0
#: ``measure_blob``'s verdict on a blob too elongated to be one sphere.
ELONGATED = "elongated"
#: A single sphere's blob is round; above this ratio of principal moments it is not one sphere.
MAX_ELONGATION = 1.35
#: ... unless it does not split into two spheres either, up to this ratio.
LAST_RESORT_ELONGATION = 2.0
#: Candidates weaker than this fraction of the strongest blob response are ignored.
PEAK_FRACTION = 0.1


@dataclass(frozen=True, eq=False)
class SphereDetections:
    """Blobs found in one image.

    Attributes:
        centres_px: shape (N, 2), sub-pixel centres, raw pixels.
        radii_px: shape (N,), imaged radius estimates, px.
        merged: shape (N,), True where the blob was split from a region of touching spheres.
    """

    centres_px: Array
    radii_px: Array
    merged: npt.NDArray[np.bool_]

    def __len__(self) -> int:
        return len(self.centres_px)


def attenuation_image(image: np.ndarray, max_radius_px: float) -> Array:
    """a = log(background) - log(image), shape (H, W).

    The background is a grey-level closing wider than any sphere, computed on a 4x reduced image
    (the background is smooth; this keeps the closing fast) and enlarged back.
    """
    grey = image.astype(np.float32) + 1.0
    h, w = grey.shape
    factor = BACKGROUND_REDUCTION if min(h, w) >= 64 * BACKGROUND_REDUCTION else 1
    small = cv2.resize(grey, (w // factor, h // factor), interpolation=cv2.INTER_AREA) if factor > 1 else grey
    size = int(2 * np.ceil((max_radius_px + 4.0) / factor) + 1)
    background = elliptical_closing(small, size)
    background = cv2.GaussianBlur(background, (0, 0), max(2.0 / factor, 0.8))
    if factor > 1:
        background = cv2.resize(background, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.maximum(np.log(np.maximum(background, grey)) - np.log(grey), 0.0).astype(np.float64)


def elliptical_closing(image: npt.NDArray[np.float32], size: int) -> npt.NDArray[np.float32]:
    """The grey-level closing of ``image`` (H, W) by OpenCV's elliptical element of ``size`` x ``size``
    (odd), the same values as ``cv2.morphologyEx(image, cv2.MORPH_CLOSE, element)``.

    The ellipse is the union of its rows, each a centred horizontal segment: the dilation is the
    largest, over the rows, of the image dilated by the row's segment and shifted by the row's
    offset, and each segment's dilation grows from the previous one by one pixel either side (the
    erosion alike with the smallest). Pixels beyond the border take no part, as in OpenCV. Only
    maxima and minima are taken, so the values are OpenCV's exactly; a snap's window (a washer's
    element is about 100 px wide on a window about 170 px wide) is closed several times faster.
    """
    element = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    half = size // 2
    widths = [int(np.flatnonzero(row).max()) - half if row.any() else -1 for row in element]  # per row
    return _segment_morphology(_segment_morphology(image, widths, np.maximum, -np.inf), widths, np.minimum, np.inf)


def _segment_morphology(image: np.ndarray, widths: list[int], best, fill: float) -> np.ndarray:
    """``best`` (np.maximum: dilation, np.minimum: erosion) over the element's rows: row j, of half
    width ``widths[j]`` (-1: empty), offset j - len(widths) // 2; pixels beyond the border are
    ``fill`` (they never win)."""
    h, w = image.shape
    half, reach = len(widths) // 2, max(widths)
    padded = np.full((h, w + 2 * max(reach, 0)), fill, dtype=image.dtype)
    padded[:, reach : reach + w] = image
    out = np.full((h, w), fill, dtype=image.dtype)
    segment = image.copy()  # the dilation (erosion) by the segment of half width k, k = 0, 1, ...
    for k in range(reach + 1):
        if k > 0:
            best(segment, padded[:, reach - k : reach - k + w], out=segment)
            best(segment, padded[:, reach + k : reach + k + w], out=segment)
        for j in (j for j, width in enumerate(widths) if width == k and abs(j - half) < h):
            dy = j - half  # the element's row j reads the image's row y + dy
            if dy >= 0:
                best(out[: h - dy], segment[dy:], out=out[: h - dy])
            else:
                best(out[-dy:], segment[: h + dy], out=out[-dy:])
    return out


def smooth_wide(image: npt.NDArray[np.float32], sigma: float) -> npt.NDArray[np.float32]:
    """A wide Gaussian blur computed on a 4x reduced image and enlarged back (it is smooth anyway)."""
    h, w = image.shape
    factor = BACKGROUND_REDUCTION if sigma >= 2 * BACKGROUND_REDUCTION and min(h, w) >= 64 * BACKGROUND_REDUCTION else 1
    if factor == 1:
        return cv2.GaussianBlur(image, (0, 0), sigma)
    small = cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
    return cv2.resize(cv2.GaussianBlur(small, (0, 0), sigma / factor), (w, h), interpolation=cv2.INTER_LINEAR)


def noise_level(attenuation: Array, inside: npt.NDArray[np.bool_]) -> float:
    """Robust sigma of the attenuation's noise in the field (median absolute deviation)."""
    values = attenuation[inside]
    return float(1.4826 * np.median(np.abs(values - np.median(values)))) + 1e-6


def weighted_centroid(attenuation: Array, start: Array, radius: float, window: float | None = None) -> Array:
    """Attenuation-weighted centroid in a disc, re-centred until it moves < 1e-4 px (2,).

    ``window`` bounds how far from ``start`` the disc may wander (default: its radius).
    """
    h, w = attenuation.shape
    origin = start.astype(np.float64)
    limit = radius if window is None else window
    centre = start.astype(np.float64)
    for _ in range(CENTROID_ITERATIONS):
        x0, x1 = int(max(0, np.floor(centre[0] - radius))), int(min(w, np.ceil(centre[0] + radius) + 1))
        y0, y1 = int(max(0, np.floor(centre[1] - radius))), int(min(h, np.ceil(centre[1] + radius) + 1))
        ys, xs = np.ogrid[y0:y1, x0:x1]  # a column and a row, broadcast: no full coordinate grids
        weights = attenuation[y0:y1, x0:x1] * ((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= radius**2)
        total = weights.sum()
        if total <= 0:
            return centre
        new = np.array([(weights * xs).sum(), (weights * ys).sum()]) / total
        if np.linalg.norm(new - origin) > limit:
            return new
        moved = np.linalg.norm(new - centre)
        centre = new
        if moved < 1e-4:
            break
    return centre


def profile_radius(attenuation: Array, centre: Array, window: float) -> float:
    """Radius of a sphere blob from its second moment: <d^2> = 2 R^2 / 5 for a chord profile."""
    return float(np.sqrt(2.5 * np.trace(second_moments(attenuation, centre, window))))


def second_moments(attenuation: Array, centre: Array, window: float) -> Array:
    """Attenuation-weighted 2x2 covariance of pixel positions about ``centre`` within a disc."""
    h, w = attenuation.shape
    x0, x1 = int(max(0, centre[0] - window)), int(min(w, centre[0] + window + 1))
    y0, y1 = int(max(0, centre[1] - window)), int(min(h, centre[1] + window + 1))
    ys, xs = np.ogrid[y0:y1, x0:x1]
    dx, dy = xs - centre[0], ys - centre[1]
    weights = attenuation[y0:y1, x0:x1] * (dx**2 + dy**2 <= window**2)
    total = max(weights.sum(), 1e-12)
    sxx, syy, sxy = (
        (weights * dx * dx).sum() / total,
        (weights * dy * dy).sum() / total,
        (weights * dx * dy).sum() / total,
    )
    return np.array([[sxx, sxy], [sxy, syy]])


def elongation(attenuation: Array, centre: Array, window: float) -> float:
    """Ratio of the principal second moments (1 for a round blob, ~2+ for two touching spheres)."""
    eigenvalues = np.linalg.eigvalsh(second_moments(attenuation, centre, window))
    return float(eigenvalues[1] / max(eigenvalues[0], 1e-12))


def sphere_profiles(params: Array, xs: Array, ys: Array) -> Array:
    """Sum of K sphere chord profiles A sqrt(R^2 - d^2); params (K, 4) rows (cx, cy, R, A)."""
    model = np.zeros_like(xs, dtype=np.float64)
    for cx, cy, R, A in params.reshape(-1, 4):
        model += A * np.sqrt(np.maximum(R**2 - (xs - cx) ** 2 - (ys - cy) ** 2, 0.0))
    return model


def split_merged(
    attenuation: Array, centres: list[Array], radii: list[float], background: float, with_radii: bool = False
):
    """Centres of touching spheres by a joint least-squares fit of their chord profiles.

    Args:
        attenuation: the attenuation image.  centres, radii: the separate estimates (starts).
        background: local background attenuation under the pair.
        with_radii: also return the fitted radii.

    Returns:
        list of (2,) centres (and, with ``with_radii``, the list of radii).
    """
    half = max(np.linalg.norm(c - centres[0]) + r for c, r in zip(centres, radii)) + 4.0
    middle = np.mean(centres, axis=0)
    gy, gx, patch = window(attenuation, middle, half)
    patch = patch - background
    peak = float(patch.max())
    start = np.concatenate([[c[0], c[1], r, peak / max(r, 1.0)] for c, r in zip(centres, radii)])
    fit = require_converged(
        scipy.optimize.least_squares(lambda p: (sphere_profiles(p, gx, gy) - patch).ravel(), start, method="lm"),
        f"the joint fit of touching spheres near {np.round(middle, 1).tolist()} px",
    )
    rows = fit.x.reshape(-1, 4)
    centres_fit = [row[:2] for row in rows]
    return (centres_fit, [abs(float(row[2])) for row in rows]) if with_radii else centres_fit


def measure_pair(attenuation: Array, start: Array, radius: float, r_max: float) -> list[tuple[Array, float, float]]:
    """Two overlapping spheres around ``start`` (one merged blob), by k-means then a joint fit.

    Returns:
        [(centre, radius, background)] * 2, or [] when the region does not split into two.
    """
    background = annulus_median(attenuation, start, 2 * r_max + 2.0, 2 * r_max + 6.0)
    ys, xs, patch = window(attenuation, start, 2 * r_max)
    excess = patch - background
    inside = excess > 0.3 * excess.max()
    points = np.column_stack([xs[inside], ys[inside]]).astype(np.float64)
    weights = excess[inside]
    if len(points) < 10:
        return []
    axis = np.linalg.svd((points - points.mean(axis=0)) * np.sqrt(weights[:, None]), full_matrices=False)[2][0]
    side = (points - points.mean(axis=0)) @ axis > 0
    centres = [np.average(points[mask], axis=0, weights=weights[mask]) for mask in (side, ~side) if mask.any()]
    if len(centres) < 2:
        return []
    try:
        fitted, radii = split_merged(attenuation, centres, [radius, radius], background, with_radii=True)
    except ConvergenceError:
        return []  # the two-sphere model does not fit: the caller measures it as one blob
    if np.linalg.norm(fitted[0] - fitted[1]) < 0.5 * (radii[0] + radii[1]):
        return []
    return [(c, r, background) for c, r in zip(fitted, radii)]


def detect_spheres(
    image: np.ndarray,
    circle: ViewingCircle,
    radius_range_px: tuple[float, float],
    threshold_sigmas: float = 8.0,
    edge_margin_px: float = 4.0,
) -> SphereDetections:
    """Find sphere blobs and their sub-pixel centres.

    Candidates are the local maxima of a centre-surround (difference of Gaussians) response of the
    attenuation image at the spheres' scale, so a sphere lying on a wider dark structure (a yoke, a
    plate edge) is still found on its own. Each is then measured against its local background
    (the median attenuation in an annulus around it): the background-subtracted attenuation's
    weighted centroid, re-centred until it stops moving, and its radius from the second moment.
    Two spheres closer than their radii allow are fitted jointly (``split_merged``).

    Args:
        image: shape (H, W), grey, metal dark on light.
        circle: the viewing circle; blobs that it cuts are dropped.
        radius_range_px: (min, max) expected imaged sphere radius, px.
        threshold_sigmas: candidate threshold in noise sigmas of the response.
        edge_margin_px: no candidate closer than this to the rim.

    Returns:
        SphereDetections, in no particular order.
    """
    r_min, r_max = radius_range_px
    r_mid = float(np.sqrt(r_min * r_max))
    a = attenuation_image(image, r_max)
    inside = circle.mask(a.shape, margin_px=edge_margin_px)
    a32 = a.astype(np.float32)
    response = cv2.GaussianBlur(a32, (0, 0), 0.5 * r_mid) - smooth_wide(a32, 1.5 * r_mid)
    sigma = noise_level(response, inside)
    size = int(2 * np.floor(r_min) + 1)
    peaks = (response >= cv2.dilate(response, np.ones((size, size), np.uint8))) & inside
    threshold = max(threshold_sigmas * sigma, PEAK_FRACTION * float(response[peaks].max(initial=0.0)))
    ys, xs = np.nonzero(peaks & (response > threshold))
    order = np.argsort(-response[ys, xs])
    blobs = []
    for x, y in zip(xs[order], ys[order]):
        if any(np.hypot(x - b[0][0], y - b[0][1]) < r_min for b in blobs):
            continue  # a second maximum on the same blob
        others = [(b[0], b[1]) for b in blobs]
        measured = measure_blob(a, np.array([x, y], dtype=np.float64), r_mid, others)
        if measured is None:
            continue
        if measured is ELONGATED or measured[1] > 1.3 * r_max:
            pair = measure_pair(a, np.array([x, y], dtype=np.float64), r_mid, r_max)
            if pair and all(0.7 * r_min <= r <= 1.3 * r_max for _, r, _ in pair):
                blobs.extend(pair)  # resolve_touching refits them together and marks them merged
                continue
            # not two spheres: one on a curved structure (a marker on a washer's ring)
            measured = measure_blob(
                a, np.array([x, y], dtype=np.float64), r_mid, others, max_elongation=LAST_RESORT_ELONGATION
            )
            if not isinstance(measured, tuple):
                continue
        centre, radius, background = measured
        if not (0.7 * r_min <= radius <= 1.3 * r_max):
            continue
        if circle.radius_px - np.hypot(*(centre - circle.centre_px)) < radius + RIM_CLEARANCE_PX:
            continue  # cut by the field stop: its centroid would be biased
        blobs.append((centre, radius, background))
    return resolve_touching(a, blobs)


def measure_blob(
    attenuation: Array,
    start: Array,
    radius: float,
    others: list[tuple[Array, float]] = (),
    max_elongation: float | None = None,
) -> tuple[Array, float, float] | str | None:
    """Centre (2,), radius and local background of the blob near ``start``; None if no filled disc,
    ``ELONGATED`` if the blob is too elongated to be a single sphere.

    The background is the median in an annulus [r + 3, r + 7] px; centre and radius are refined
    together three times (the window follows the radius). Pixels of blobs already measured
    (``others``: (centre, radius)) are left out, so a touching neighbour neither pulls the
    centroid nor raises the background.
    """
    half = int(np.ceil(3 * radius + 12))
    h, w = attenuation.shape
    x0, y0 = int(max(0, start[0] - half)), int(max(0, start[1] - half))
    local = attenuation[y0 : int(min(h, start[1] + half + 1)), x0 : int(min(w, start[0] + half + 1))]
    offset = np.array([x0, y0], dtype=np.float64)
    local = local.copy()
    gy, gx = np.ogrid[0 : local.shape[0], 0 : local.shape[1]]
    for c, r in others:
        c = c - offset
        if np.hypot(*(c - (start - offset))) < r + 3 * radius + 12:
            local[(gx - c[0]) ** 2 + (gy - c[1]) ** 2 <= (r + 1.5) ** 2] = np.nan
    centre = start - offset
    background = 0.0
    for _ in range(3):
        plane = annulus_plane(local, centre, radius + 3.0, radius + 7.0)
        background = plane[0]
        excess = np.nan_to_num(
            np.maximum(local - (plane[0] + plane[1] * (gx - centre[0]) + plane[2] * (gy - centre[1])), 0.0)
        )
        centre = weighted_centroid(excess, centre, radius + WINDOW_MARGIN_PX, window=radius + 8.0)
        radius = profile_radius(excess, centre, radius + WINDOW_MARGIN_PX)
        if not np.isfinite(radius) or radius <= 0 or radius > half / 3:
            return None
    row, col = int(round(centre[1])), int(round(centre[0]))
    if not (0 <= row < local.shape[0] and 0 <= col < local.shape[1]):
        return None
    if elongation(excess, centre, radius + WINDOW_MARGIN_PX) > (max_elongation or MAX_ELONGATION):
        return ELONGATED  # two overlapping spheres (or a streak), not one: the caller may try a pair
    disc = disc_values(np.nan_to_num(local), centre, radius) - background
    if disc.size == 0 or not np.isfinite(local[row, col]) or local[row, col] - background < 0.5 * disc.max():
        return None  # a ring (washer) or a crescent, not a filled disc
    return centre + offset, float(radius), float(background)


def resolve_touching(attenuation: Array, blobs: list[tuple[Array, float, float]]) -> SphereDetections:
    """Refit pairs of blobs whose measurement windows overlap by a joint two-sphere fit."""
    centres = [b[0] for b in blobs]
    merged = np.zeros(len(blobs), dtype=bool)
    for i in range(len(blobs)):
        for j in range(i + 1, len(blobs)):
            (ci, ri, bi), (cj, rj, bj) = blobs[i], blobs[j]
            if np.linalg.norm(ci - cj) < ri + rj + WINDOW_MARGIN_PX:
                centres[i], centres[j] = split_merged(attenuation, [ci, cj], [ri, rj], 0.5 * (bi + bj))
                merged[i] = merged[j] = True
    radii = np.array([b[1] for b in blobs])
    return SphereDetections(np.array(centres).reshape(-1, 2), radii, merged)


def annulus_plane(attenuation: Array, centre: Array, inner: float, outer: float) -> Array:
    """Background plane (b0, bx, by) fitted to the annulus inner <= d < outer around ``centre``.

    b0 is the background at ``centre``; a robust second pass drops annulus pixels farther than
    3 MAD from the first plane (a neighbouring structure crossing the annulus). A blob lying on a
    sloping background (a marker on the edge of the yoke or a washer) is then measured against
    the slope, not against a flat median that would pull its centroid downhill.
    """
    ys, xs, patch = window(attenuation, centre, outer)
    d2 = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2
    use = (d2 >= inner**2) & (d2 < outer**2) & np.isfinite(patch)
    if use.sum() < 6:
        return np.array([annulus_median(attenuation, centre, inner, outer), 0.0, 0.0])
    A = np.column_stack([np.ones(use.sum()), xs[use] - centre[0], ys[use] - centre[1]])
    v = patch[use]
    coefficients = _plane_fit(A, v)
    residual = v - A @ coefficients
    keep = np.abs(residual) <= 3 * 1.4826 * np.median(np.abs(residual)) + 1e-12
    if keep.sum() >= 6:
        coefficients = _plane_fit(A[keep], v[keep])
    return coefficients


def _plane_fit(A: Array, v: Array) -> Array:
    """Least squares of (N, 3) ``A`` against (N,) ``v`` by the 3x3 normal equations (an annulus of
    pixels about its centre is well conditioned; an SVD per call cost more than the rest of the fit)."""
    try:
        return np.linalg.solve(A.T @ A, A.T @ v)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(A, v, rcond=None)[0]


def annulus_median(attenuation: Array, centre: Array, inner: float, outer: float) -> float:
    """Median attenuation in the annulus inner <= d < outer around ``centre``."""
    ys, xs, patch = window(attenuation, centre, outer)
    d2 = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2
    ring = patch[(d2 >= inner**2) & (d2 < outer**2)]
    ring = ring[np.isfinite(ring)]
    return float(np.median(ring)) if ring.size else 0.0


def disc_values(attenuation: Array, centre: Array, radius: float) -> Array:
    """The attenuation values within ``radius`` of ``centre``."""
    ys, xs, patch = window(attenuation, centre, radius)
    return patch[(xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= radius**2]


def window(attenuation: Array, centre: Array, half: float) -> tuple[Array, Array, Array]:
    """Pixel coordinate grids and values of the square window of half-size ``half`` (clipped)."""
    h, w = attenuation.shape
    x0, x1 = int(max(0, np.floor(centre[0] - half))), int(min(w, np.ceil(centre[0] + half) + 1))
    y0, y1 = int(max(0, np.floor(centre[1] - half))), int(min(h, np.ceil(centre[1] + half) + 1))
    ys, xs = np.mgrid[y0:y1, x0:x1]
    return ys, xs, attenuation[y0:y1, x0:x1]


def detect_spheres_thesis(
    image: np.ndarray,
    circle: ViewingCircle,
    radius_range_px: tuple[float, float],
    threshold: int | None = None,
) -> SphereDetections:
    """The thesis's sphere finder (Section 6.1.1): threshold, Canny, contours, minEnclosingCircle.

    Args:
        image: shape (H, W), uint8 grey.
        circle: circles whose centre lies outside it are ignored.
        radius_range_px: (min, max) accepted circle radius, px.
        threshold: the grey level below which a pixel is metal (the thesis fixed it by experiment;
            None takes Otsu's level inside the field).
    """
    grey = image if image.dtype == np.uint8 else cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    inside = circle.mask(grey.shape, margin_px=2.0)
    if threshold is None:
        threshold, _ = cv2.threshold(grey[inside].reshape(1, -1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    binary = np.where((grey < threshold) & inside, 0, 255).astype(np.uint8)
    edges = cv2.Canny(binary, 50, 150)
    contours, _ = cv2.findContours(edges, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    centres, radii = [], []
    for contour in contours:
        (x, y), r = cv2.minEnclosingCircle(contour)
        if radius_range_px[0] <= r <= radius_range_px[1] and circle.contains(np.array([[x, y]]))[0]:
            centres.append((x, y))
            radii.append(r)
    return SphereDetections(
        np.array(centres, dtype=np.float64).reshape(-1, 2), np.array(radii), np.zeros(len(radii), dtype=bool)
    )
