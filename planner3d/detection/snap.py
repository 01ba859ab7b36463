"""A pick refined from the image before it is triangulated (thesis Section 6.2, improved).

Raw human clicks carry about a pixel of noise; with entry and target 10 mm apart that alone
tilts the needle by a degree. So a click moves to the image feature under it:

- ``marker``: a wrist marker's blob -> its sub-pixel centre (attenuation-weighted centroid);
- ``washer``: a washer's ring (seen obliquely, an elliptical ring) -> the centre of the ring,
  the attenuation-weighted centroid of the ring's pixels (a ring's mass centre is its centre);
- ``blob``: a contrast-filled calyx -> the centroid of the blob under the cursor;
- ``auto``: whichever of these the structure under the click is (a region with a hole around the
  click is a washer; a small filled disc a marker; anything else dark a blob).

Every result says what it snapped to and how far the pick moved, so the user sees it and may
switch it off.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.detection.spheres import attenuation_image, weighted_centroid
from planner3d.errors import PlannerError

Array = npt.NDArray[np.float64]

KINDS = ("auto", "marker", "washer", "blob")
#: Half-size of the window examined around a click, px.
WINDOW_PX = 60
#: A snap that would move the pick farther than this is refused (the click was not on a feature), px.
MAX_MOVE_PX = 25.0


@dataclass(frozen=True)
class SnapResult:
    """Where a pick ended up.

    Attributes:
        point_px: (x, y) the refined pick (the click itself when nothing was found).
        click_px: (x, y) the click.
        feature: ``"marker"``, ``"washer"``, ``"blob"`` or ``"none"``.
        moved_px: distance from the click to ``point_px``.
    """

    point_px: tuple[float, float]
    click_px: tuple[float, float]
    feature: str
    moved_px: float


def _unsnapped(click: Array) -> SnapResult:
    return SnapResult((float(click[0]), float(click[1])), (float(click[0]), float(click[1])), "none", 0.0)


def snap_pick(image: np.ndarray, click_px: npt.ArrayLike, kind: str = "auto", feature_radius_px: float = 30.0) -> SnapResult:
    """Move a click to the feature under it (module docstring).

    Args:
        image: shape (H, W), raw grey image, metal and contrast dark on light.
        click_px: (2,) the click, raw px.
        kind: one of ``KINDS``.
        feature_radius_px: the largest feature radius looked for (sets the background window), px.

    Returns:
        SnapResult; ``feature == "none"`` when no feature of that kind is under the click.
    """
    if kind not in KINDS:
        raise PlannerError(f"unknown snap kind {kind!r} (expected one of {', '.join(KINDS)})")
    click = np.asarray(click_px, dtype=np.float64)
    h, w = image.shape[:2]
    half = int(max(WINDOW_PX, 2 * feature_radius_px))
    x0, y0 = int(max(0, click[0] - half)), int(max(0, click[1] - half))
    x1, y1 = int(min(w, click[0] + half + 1)), int(min(h, click[1] + half + 1))
    if x1 - x0 < 8 or y1 - y0 < 8:
        return _unsnapped(click)
    a = attenuation_image(image[y0:y1, x0:x1], feature_radius_px)
    local = click - [x0, y0]
    region, has_hole = region_at(a, local)
    if region is None:
        return _unsnapped(click)
    feature = classify(region, has_hole) if kind == "auto" else kind
    if feature == "washer" and not has_hole:
        return _unsnapped(click)
    weights = a * region
    if feature == "marker":
        radius = np.sqrt(region.sum() / np.pi) + 3.0
        centre = weighted_centroid(a, np.array(np.unravel_index(np.argmax(weights), a.shape)[::-1], dtype=np.float64), radius)
    else:
        ys, xs = np.nonzero(region)
        centre = np.array([np.average(xs, weights=weights[ys, xs]), np.average(ys, weights=weights[ys, xs])])
    point = centre + [x0, y0]
    moved = float(np.linalg.norm(point - click))
    if moved > MAX_MOVE_PX:
        return _unsnapped(click)
    return SnapResult((float(point[0]), float(point[1])), (float(click[0]), float(click[1])), feature, moved)


def region_at(attenuation: Array, point: Array) -> tuple[npt.NDArray[np.bool_] | None, bool]:
    """The dark region under (or nearest within a few px of) a point, and whether it encloses it.

    Returns:
        (mask of the region, True if the point lies in a hole of the region) or (None, False).
    """
    values = attenuation[attenuation > 0]
    if values.size == 0:
        return None, False
    sigma = 1.4826 * np.median(np.abs(attenuation - np.median(attenuation))) + 1e-6
    threshold = max(6 * sigma, 0.3 * float(attenuation.max()))
    binary = (attenuation > threshold).astype(np.uint8)
    count, labels = cv2.connectedComponents(binary, connectivity=8)
    px, py = int(round(point[0])), int(round(point[1]))
    label = labels[py, px]
    if label == 0:
        # inside a hole, or a few px beside a region: take the region that surrounds or is nearest
        filled_labels = [k for k in range(1, count) if _fill_holes(labels == k)[py, px]]
        if filled_labels:
            mask = labels == filled_labels[0]
            return mask, True
        distance, nearest = _nearest_label(labels, px, py)
        if distance > 4:
            return None, False
        label = nearest
    return labels == label, False


def _fill_holes(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
    """The mask with its enclosed holes filled."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros(mask.shape, np.uint8)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    return filled.astype(bool)


def _nearest_label(labels: np.ndarray, px: int, py: int) -> tuple[float, int]:
    ys, xs = np.nonzero(labels)
    if len(xs) == 0:
        return np.inf, 0
    d = np.hypot(xs - px, ys - py)
    i = int(np.argmin(d))
    return float(d[i]), int(labels[ys[i], xs[i]])


def classify(region: npt.NDArray[np.bool_], has_hole: bool) -> str:
    """``washer`` for a ring around the click, ``marker`` for a small compact disc, else ``blob``."""
    if has_hole:
        return "washer"
    area = region.sum()
    contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    perimeter = max(cv2.arcLength(max(contours, key=len), True), 1.0)
    circularity = 4 * np.pi * area / perimeter**2
    return "marker" if area < np.pi * 12**2 and circularity > 0.7 else "blob"
