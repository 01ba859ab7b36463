"""Sphere blobs in an X-ray image and their sub-pixel centres (thesis Sections 4.3.4, 6.1.1).

Default pipeline (``detect_spheres``):

1. Attenuation image: the smooth background (vignetting, perspex, soft tissue) is estimated by a
   grey-level closing larger than any sphere, and a = log(background) - log(image): metal is dark
   on a light background, so a is the sphere's line integral up to the video chain.
2. Candidates: connected regions of a above a noise-scaled threshold inside the viewing circle,
   kept if their size fits the expected imaged radius.
3. Centre: the attenuation-weighted centroid in a disc around the region, re-centred until it
   stops moving (a sphere's chord-length profile is symmetric about its centre's image).
   Regions holding two touching spheres (the cone beam merges some pairs) are split by fitting a
   sum of sphere profiles.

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

Array = npt.NDArray[np.float64]

CENTROID_ITERATIONS = 8
BACKGROUND_REDUCTION = 4
WINDOW_MARGIN_PX = 3.0
#: A blob must clear the field's rim by this much beyond its radius to count, px.
RIM_CLEARANCE_PX = 2.0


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
    size = int(2 * np.ceil(2.2 * max_radius_px / factor) + 1)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    background = cv2.morphologyEx(small, cv2.MORPH_CLOSE, kernel)
    background = cv2.GaussianBlur(background, (0, 0), max(2.0 / factor, 0.8))
    if factor > 1:
        background = cv2.resize(background, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.maximum(np.log(np.maximum(background, grey)) - np.log(grey), 0.0).astype(np.float64)


def noise_level(attenuation: Array, inside: npt.NDArray[np.bool_]) -> float:
    """Robust sigma of the attenuation's noise in the field (median absolute deviation)."""
    values = attenuation[inside]
    return float(1.4826 * np.median(np.abs(values - np.median(values)))) + 1e-6


def candidate_regions(attenuation: Array, inside: npt.NDArray[np.bool_], threshold: float) -> tuple[int, np.ndarray, np.ndarray]:
    """Connected regions (8-connected) of attenuation > threshold inside the field."""
    binary = ((attenuation > threshold) & inside).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    return count, labels, stats


def weighted_centroid(attenuation: Array, start: Array, radius: float) -> Array:
    """Attenuation-weighted centroid in a disc, re-centred until it moves < 1e-4 px (2,)."""
    h, w = attenuation.shape
    centre = start.astype(np.float64)
    for _ in range(CENTROID_ITERATIONS):
        x0, x1 = int(max(0, np.floor(centre[0] - radius))), int(min(w, np.ceil(centre[0] + radius) + 1))
        y0, y1 = int(max(0, np.floor(centre[1] - radius))), int(min(h, np.ceil(centre[1] + radius) + 1))
        ys, xs = np.mgrid[y0:y1, x0:x1]
        weights = attenuation[y0:y1, x0:x1] * ((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2 <= radius**2)
        total = weights.sum()
        if total <= 0:
            return centre
        new = np.array([(weights * xs).sum(), (weights * ys).sum()]) / total
        moved = np.linalg.norm(new - centre)
        centre = new
        if moved < 1e-4:
            break
    return centre


def profile_radius(attenuation: Array, centre: Array, window: float) -> float:
    """Radius of a sphere blob from its second moment: <d^2> = 2 R^2 / 5 for a chord profile."""
    h, w = attenuation.shape
    x0, x1 = int(max(0, centre[0] - window)), int(min(w, centre[0] + window + 1))
    y0, y1 = int(max(0, centre[1] - window)), int(min(h, centre[1] + window + 1))
    ys, xs = np.mgrid[y0:y1, x0:x1]
    d2 = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2
    weights = attenuation[y0:y1, x0:x1] * (d2 <= window**2)
    return float(np.sqrt(2.5 * (weights * d2).sum() / max(weights.sum(), 1e-12)))


def sphere_profiles(params: Array, xs: Array, ys: Array) -> Array:
    """Sum of K sphere chord profiles A sqrt(R^2 - d^2); params (K, 4) rows (cx, cy, R, A)."""
    model = np.zeros_like(xs, dtype=np.float64)
    for cx, cy, R, A in params.reshape(-1, 4):
        model += A * np.sqrt(np.maximum(R**2 - (xs - cx) ** 2 - (ys - cy) ** 2, 0.0))
    return model


def region_pixels(labels: np.ndarray, stats: np.ndarray, label: int) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of one connected region, searched within its bounding box only."""
    x, y, w, h = stats[label, :4]
    ys, xs = np.nonzero(labels[y : y + h, x : x + w] == label)
    return ys + y, xs + x


def split_merged(attenuation: Array, labels: np.ndarray, stats: np.ndarray, label: int, count: int, radius: float) -> list[Array]:
    """Centres of ``count`` touching spheres in one region, by a joint fit of sphere profiles."""
    ys, xs = region_pixels(labels, stats, label)
    weights = attenuation[ys, xs]
    points = np.column_stack([xs, ys]).astype(np.float64)
    # weighted k-means for a start
    order = np.argsort(points[:, 0] if np.ptp(points[:, 0]) > np.ptp(points[:, 1]) else points[:, 1])
    centres = np.array([np.average(points[chunk], axis=0, weights=weights[chunk]) for chunk in np.array_split(order, count)])
    for _ in range(10):
        nearest = np.argmin(((points[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
        centres = np.array([np.average(points[nearest == k], axis=0, weights=weights[nearest == k]) if np.any(nearest == k) else centres[k] for k in range(count)])
    x0, x1 = max(0, xs.min() - 4), min(attenuation.shape[1], xs.max() + 5)
    y0, y1 = max(0, ys.min() - 4), min(attenuation.shape[0], ys.max() + 5)
    gy, gx = np.mgrid[y0:y1, x0:x1]
    patch = attenuation[y0:y1, x0:x1]
    peak = patch.max()
    start = np.concatenate([[c[0], c[1], radius, peak / radius] for c in centres])
    fit = scipy.optimize.least_squares(lambda p: (sphere_profiles(p, gx, gy) - patch).ravel(), start, method="lm")
    return [row[:2] for row in fit.x.reshape(-1, 4)]


def detect_spheres(
    image: np.ndarray,
    circle: ViewingCircle,
    radius_range_px: tuple[float, float],
    threshold_sigmas: float = 8.0,
    edge_margin_px: float = 4.0,
) -> SphereDetections:
    """Find sphere blobs and their sub-pixel centres (the default pipeline above).

    Args:
        image: shape (H, W), grey, metal dark on light.
        circle: the viewing circle; blobs closer than ``edge_margin_px`` to its rim are dropped.
        radius_range_px: (min, max) expected imaged sphere radius, px.
        threshold_sigmas: region threshold in noise sigmas of the attenuation image.
        edge_margin_px: margin inside the field's rim.

    Returns:
        SphereDetections, in no particular order.
    """
    r_min, r_max = radius_range_px
    a = attenuation_image(image, r_max)
    inside = circle.mask(a.shape, margin_px=edge_margin_px)
    sigma = noise_level(a, inside)
    strong = np.percentile(a[inside], 99.9)
    threshold = max(threshold_sigmas * sigma, 0.2 * strong)
    count, labels, stats = candidate_regions(a, inside, threshold)
    area_single_max = np.pi * (1.15 * r_max) ** 2
    area_single_min = 0.25 * np.pi * r_min**2
    centres, radii, merged = [], [], []
    for label in range(1, count):
        area = stats[label, cv2.CC_STAT_AREA]
        if area < area_single_min:
            continue
        ys, xs = region_pixels(labels, stats, label)
        weights = a[ys, xs]
        start = np.array([np.average(xs, weights=weights), np.average(ys, weights=weights)])
        r_region = np.sqrt(area / np.pi)
        if area > 1.6 * np.pi * r_region_single(r_min, r_max) ** 2 and area < 4.5 * area_single_max:
            n = int(np.clip(round(area / (np.pi * r_region_single(r_min, r_max) ** 2)), 2, 4))
            for c in split_merged(a, labels, stats, label, n, r_region_single(r_min, r_max)):
                centres.append(c)
                radii.append(np.nan)
                merged.append(True)
            continue
        if area > area_single_max:
            continue
        centre = weighted_centroid(a, start, r_region + WINDOW_MARGIN_PX)
        radius = profile_radius(a, centre, r_region + WINDOW_MARGIN_PX)
        if not (0.7 * r_min <= radius <= 1.3 * r_max):
            continue
        if a[int(round(centre[1])), int(round(centre[0]))] < 0.5 * weights.max():
            continue  # a ring (washer) or a crescent, not a filled disc
        if circle.radius_px - np.hypot(*(centre - circle.centre_px)) < radius + RIM_CLEARANCE_PX:
            continue  # cut by the field stop: its centroid would be biased
        centres.append(centre)
        radii.append(radius)
        merged.append(False)
    return SphereDetections(np.array(centres).reshape(-1, 2), np.array(radii), np.array(merged, dtype=bool))


def r_region_single(r_min: float, r_max: float) -> float:
    """The radius of a single sphere's thresholded region, taken midway in the expected range."""
    return 0.5 * (r_min + r_max)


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
    return SphereDetections(np.array(centres, dtype=np.float64).reshape(-1, 2), np.array(radii), np.zeros(len(radii), dtype=bool))
