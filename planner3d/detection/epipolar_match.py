"""A pick's correspondence along its epipolar curve, by matching image patches.

The thesis's recommendation (Section 8.2): "a means to automatically detect the corresponding
points". Once a point is picked in one view, its match in the other view lies on the epipolar
curve (``planner3d.geometry.stereo.epipolar_curve_of_pick``); this module slides the pick's patch
along that curve and scores each sample by zero-normalised cross-correlation (ZNCC, the measure
OpenCV's ``TM_CCOEFF_NORMED`` computes), then refines the best sample by a parabola through its
neighbours' scores. The viewer offers the result as a suggestion; the user accepts or ignores it.

Patches are sampled with bilinear interpolation at sub-pixel centres (``cv2.getRectSubPix``).
Samples whose patch would leave the image get no score (NaN).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.geometry.checks import check_points

Array = npt.NDArray[np.float64]

#: Default half-size of the matched patch, px (the patch is 2 r + 1 pixels square). On the bundled
#: simulated cases 12 px often matched the wrong washer or calyx; 20 px finds the right one.
PATCH_RADIUS_PX = 20
#: A patch whose grey-level std is below this is flat: nothing to match, px grey levels.
FLAT_STD = 1e-6


@dataclass(frozen=True, eq=False)
class CurveMatch:
    """The best match of a patch along a curve.

    Attributes:
        point_px: shape (2,), the suggested raw pixel in the other image (sub-sample refined).
        score: ZNCC at the best sample, in [-1, 1] (1 = identical up to gain and offset).
        index: the best sample's index into the curve.
        scores: shape (M,), ZNCC of every curve sample (NaN where the patch leaves the image or is flat).
    """

    point_px: Array
    score: float
    index: int
    scores: Array


def patch_at(image: npt.ArrayLike, centre_px: npt.ArrayLike, radius_px: int) -> Array:
    """The (2 r + 1, 2 r + 1) patch centred on a sub-pixel point, bilinear, float64.

    Args:
        image: shape (H, W), grey (any integer or float type).
        centre_px: shape (2,), (x, y) raw pixel (x right, y down, pixel centres at integers).
        radius_px: half-size r, px.
    """
    size = 2 * int(radius_px) + 1
    grey = np.asarray(image, dtype=np.float32)
    x, y = (float(v) for v in np.asarray(centre_px, dtype=np.float64))
    return cv2.getRectSubPix(grey, (size, size), (x, y)).astype(np.float64)


def zncc(template: Array, patches: Array) -> Array:
    """Zero-normalised cross-correlation of one template with a stack of patches.

    Args:
        template: shape (h, w).
        patches: shape (M, h, w).

    Returns:
        shape (M,), in [-1, 1]; NaN where a patch is flat.
    """
    t = template - template.mean()
    p = patches - patches.mean(axis=(1, 2), keepdims=True)
    norm = np.sqrt(np.sum(t**2) * np.sum(p**2, axis=(1, 2)))
    with np.errstate(invalid="ignore", divide="ignore"):
        score = np.sum(p * t, axis=(1, 2)) / norm
    score[norm <= FLAT_STD] = np.nan
    return score


def match_along_curve(
    image_from: npt.ArrayLike,
    pick_from_px: npt.ArrayLike,
    image_to: npt.ArrayLike,
    curve_px: npt.ArrayLike,
    radius_px: int = PATCH_RADIUS_PX,
) -> CurveMatch:
    """Find the pick's correspondence along its epipolar curve in the other image.

    Args:
        image_from: shape (H1, W1), the image the pick was made in.
        pick_from_px: shape (2,), the pick, raw px.
        image_to: shape (H2, W2), the other image.
        curve_px: shape (M, 2), M >= 1, the pick's epipolar curve in ``image_to``, raw px, in order
            along the curve (as ``epipolar_curve_of_pick`` returns it).
        radius_px: half-size of the matched patch, px.

    Returns:
        The best match. The refined point lies on the curve's polyline between the best sample's
        neighbours.

    Raises:
        PlannerError: empty curve, a pick whose patch is flat or leaves its image, or no curve
            sample with a full, non-flat patch.
    """
    curve = check_points(curve_px, 2, "curve_px", min_count=1)
    pick = np.asarray(pick_from_px, dtype=np.float64).reshape(2)
    if not _patch_inside(np.asarray(image_from).shape, pick[np.newaxis], radius_px)[0]:
        raise PlannerError(
            f"pick {pick.round(1).tolist()} px is closer than {radius_px} px to its image's border: no patch to match"
        )
    template = patch_at(image_from, pick, radius_px)
    if template.std() <= FLAT_STD:
        raise PlannerError(f"the image around pick {pick.round(1).tolist()} px is flat: nothing to match")
    inside = _patch_inside(np.asarray(image_to).shape, curve, radius_px)
    patches = np.stack([patch_at(image_to, c, radius_px) for c in curve])
    scores = zncc(template, patches)
    scores[~inside] = np.nan
    if not np.any(np.isfinite(scores)):
        raise PlannerError("no sample of the epipolar curve has a full, non-flat patch in the other image")
    best = int(np.nanargmax(scores))
    return CurveMatch(_refine(curve, scores, best), float(scores[best]), best, scores)


def _patch_inside(shape: tuple[int, ...], centres: Array, radius_px: int) -> npt.NDArray[np.bool_]:
    """Per centre (N,): does the (2 r + 1)-patch lie inside an image of ``shape`` (H, W)?"""
    height, width = shape[:2]
    r = int(radius_px)
    x, y = centres[:, 0], centres[:, 1]
    return (x - r >= 0) & (y - r >= 0) & (x + r <= width - 1) & (y + r <= height - 1)


def _refine(curve: Array, scores: Array, best: int) -> Array:
    """Sub-sample peak: a parabola through the scores at best-1, best, best+1, along the polyline."""
    if best == 0 or best == len(curve) - 1 or not np.all(np.isfinite(scores[best - 1 : best + 2])):
        return curve[best].copy()
    s_minus, s0, s_plus = scores[best - 1 : best + 2]
    curvature = s_minus - 2.0 * s0 + s_plus
    if curvature >= 0.0:
        return curve[best].copy()
    offset = float(np.clip(0.5 * (s_minus - s_plus) / curvature, -0.5, 0.5))
    neighbour = curve[best + 1] if offset > 0 else curve[best - 1]
    return curve[best] + abs(offset) * (neighbour - curve[best])
