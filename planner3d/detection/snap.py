"""A pick refined from the image before it is triangulated (thesis Section 6.2, improved).

Raw human clicks carry about a pixel of noise; with entry and target 10 mm apart that alone
tilts the needle by a degree. So a click may move to the image feature under it, but only when
the feature is unambiguous: a wrong snap is worse than none, so every check below refuses
(feature ``"none"``, the click unchanged) rather than guess.

- ``washer`` (phantom 1, thesis 7.2.1): a steel washer seen obliquely is an elliptical ring whose
  attenuation is point-symmetric about the image of its centre. Its centre is found by a local
  least-squares fit of a blurred elliptical-ring model (centre, inner semi-axis, axis ratio, angle,
  outer/inner ratio, contrast, blur) to the background-subtracted attenuation near the click,
  with the other washer as a second ring of the same shape and size (phantom 1's washers are a
  pair: in the 20° view nearly concentric, in the 0° view about half a ring apart), a plane for
  what is left of the background, and a robust loss so that the sponge edges, the yoke and the
  needle guide crossing the window pull the centre as little as possible. The snap is refused
  unless the fit is good (residual, contrast over noise, centre uncertainty, the two washers
  equally dark), the click lies well inside that ring's hole and nearer its centre than the
  other's, and the model-free point-symmetry centre of the ring agrees with the fitted one. In the
  0° view the needle guide, pointing down the target line, often images as a third ring over
  the washers: when the checks fail, the fit is repeated with such an *intruder* ring (its own
  shape, found in the residual), and taken only if it then passes and the washer's centre moved
  less than 0.5 px; many 0° clicks are still refused.
- ``marker``: a wrist marker's blob -> its sub-pixel centre (``spheres.measure_blob``), refused
  unless two of three starts find the same filled disc of a marker's size under the click and
  the blob is point-symmetric about it (nothing else lies over it).
- ``blob``: a contrast-filled calyx -> the area centroid of its half-maximum region (the region
  of a uniform ellipsoid's projection is an ellipse about the image of its centre), refused
  unless the region is compact (convex, not cut by the window), point-symmetric about the
  centroid (no marker or yoke over it) and the click lies near its centre.
- ``auto`` (what ``planner3d plan`` and the viewer use for entry and target): ``washer`` only.
  A calyx's blob centroid is its *target* (the simulator's ``target_px``, the calyx centre) but
  not its *entry*, which lies ``entry_depth_mm`` back along the approach (``simulate.scene``,
  ``_entry_target``): at the blob's end or outside it. ``auto`` does not know which of the two a
  click is, so it never snaps to a blob; the ``blob`` kind is there for an explicit target snap.
  Entry and target are never wrist markers, so ``auto`` does not snap to markers either.

Every result says what it snapped to and how far the pick moved, so the user sees it and may
switch it off.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt
import scipy.optimize
import scipy.special

from planner3d.detection.spheres import attenuation_image, measure_blob, noise_level
from planner3d.errors import PlannerError
from planner3d.geometry.optimise import converged

Array = npt.NDArray[np.float64]

KINDS = ("auto", "marker", "washer", "blob")
#: Smallest washer inner semi-axis looked for, px (a 3 mm washer images at about 7 px).
MIN_RING_PX = 3.0
#: Scale step of the ring search (inner semi-axis ratio between neighbouring scales).
RING_SCALE_STEP = 1.12
#: The click must lie within this fraction of the fitted ring's inner ellipse, and within
#: MAX_MOVE_PX of its centre: the snap corrects a click aimed at the centre (about 1 px of noise),
#: not a click elsewhere.
MAX_CLICK_RHO = 0.4
MAX_MOVE_PX = 3.0
#: The chosen ring's centre must be at most this fraction of the distance to any other ring's centre.
MAX_DISTANCE_RATIO = 0.5
#: The two washers of a pair image at the same size to within this fraction (their heights differ
#: by 10 mm at about 600 mm from the source: under 2 %).
PAIR_SIZE_TOLERANCE = 0.05
#: Residuals beyond this fraction of the window's bright attenuation weigh less and less: the
#: fit's robust loss (what a marker, an edge or the needle guide adds is not pulled towards).
ROBUST_SCALE = 0.1
FIT_LOSS = "soft_l1"
#: A fit stops after this many iterations; where it stands then is judged by the checks.
MAX_FIT_EVALUATIONS = 40
#: Fitting an intruder ring (``ring_model``) may move the washer's centre by at most this, px.
MAX_INTRUDER_SHIFT_PX = 0.5
#: A ring fit uses at most about this many pixels (a regular subsample of larger windows).
MAX_FIT_PIXELS = 3000
#: Largest edge blur fitted, px.
MAX_BLUR_PX = 3.0
#: The fitted attenuation's background is a closing this many inner radii (plus 4 px) wide.
BACKGROUND_SCALE = 1.0
#: Edge blur used when screening for a second ring, px (the display's blur plus a washer's thickness seen at 20°).
SCREEN_BLUR_PX = 1.2
#: Largest accepted robust residual RMS inside the ring, as a fraction of its contrast.
MAX_RELATIVE_RESIDUAL = 0.12
#: Smallest accepted ring contrast, in noise sigmas of the attenuation.
MIN_CONTRAST_SIGMAS = 8.0
#: Largest accepted 1-sigma uncertainty of the fitted centre, px.
MAX_CENTRE_SIGMA_PX = 0.15
#: The fitted centre and the model-free symmetry centre must agree to this, px.
MAX_DISAGREEMENT_PX = 0.2
#: Largest accepted asymmetry of the ring about its centre (``symmetry_centre``).
MAX_ASYMMETRY = 0.12
#: A second ring weaker than this fraction of the first is no partner (ignored); a partner
#: weaker than MIN_PAIR_CONTRAST_RATIO is refused: two identical washers image equally dark.
MIN_PARTNER_CONTRAST = 0.25
MIN_PAIR_CONTRAST_RATIO = 0.7
#: Entry and target snapped closer than this, px, have merged into one ring (``snap_entry_target``).
MERGE_PX = 2.0
#: Marker blobs: accepted imaged radius range, px, the starting radius guesses, px, and the click's
#: largest distance from the centre, in radii.
MARKER_RADIUS_PX = (2.5, 20.0)
MARKER_START_RADII_PX = (4.0, 7.0, 11.0)
MARKER_CLICK_RADII = 0.7
MARKER_BACKGROUND_PX = 15.0
#: Largest accepted point asymmetry (``point_asymmetry``) of a marker's and of a blob's image.
MAX_MARKER_ASYMMETRY = 0.05
MAX_BLOB_ASYMMETRY = 0.01
#: Blobs: smallest solidity (area / convex hull area) and area of the half-maximum region, and the
#: click's largest distance from its centroid as a fraction of its minor semi-axis.
MIN_BLOB_SOLIDITY = 0.93
MIN_BLOB_AREA_PX = 20.0
BLOB_CLICK_FRACTION = 0.35


@dataclass(frozen=True)
class SnapResult:
    """Where a pick ended up.

    Attributes:
        point_px: (x, y) the refined pick (the click itself when nothing was found).
        click_px: (x, y) the click.
        feature: ``"marker"``, ``"washer"``, ``"blob"`` or ``"none"``.
        moved_px: distance from the click to ``point_px``.
        reason: why a snap was refused, where that is worth telling the user ("" otherwise).
    """

    point_px: tuple[float, float]
    click_px: tuple[float, float]
    feature: str
    moved_px: float
    reason: str = ""


@dataclass(frozen=True)
class RingFit:
    """Washer rings fitted together (window px, one shared shape) and their quality figures.

    Attributes:
        centres_px: (K, 2) ring centres.  inner_px: (K,) inner semi-major axes.  contrasts: (K,)
            attenuation of each ring's band.  centre_sigmas_px: (K,) 1-sigma centre uncertainty from
            the fit's Jacobian.  relative_residuals: (K,) robust residual RMS over each ring's
            support / its contrast.
        axis_ratio: minor / major.  angle_rad: major-axis direction.  outer_ratio: outer / inner.
        blur_px: edge blur sigma, px.
        cost: the fit's robust cost.
        params: the fitted ``ring_model`` parameters.
        origin_px: (2,) the point the model's background plane is about.
        index: the ring of interest.
    """

    centres_px: Array
    inner_px: Array
    contrasts: Array
    centre_sigmas_px: Array
    relative_residuals: Array
    axis_ratio: float
    angle_rad: float
    outer_ratio: float
    blur_px: float
    cost: float
    params: Array
    origin_px: Array
    index: int = 0

    @property
    def centre_px(self) -> Array:
        """(2,) centre of the ring of interest."""
        return self.centres_px[self.index]

    @property
    def others_px(self) -> Array:
        """(K - 1, 2) centres of the other rings (those with at least a quarter of its contrast)."""
        keep = np.arange(len(self.contrasts)) != self.index
        keep &= self.contrasts >= MIN_PARTNER_CONTRAST * self.contrasts[self.index]
        return self.centres_px[keep]

    def nearest(self, point: Array) -> RingFit:
        """The same fit with the ring nearest ``point`` (2,) as the ring of interest."""
        strong = self.contrasts >= MIN_PARTNER_CONTRAST * self.contrasts.max()
        d = np.where(strong, np.linalg.norm(self.centres_px - point, axis=1), np.inf)
        return replace(self, index=int(np.argmin(d)))

    def rho(self, points: Array) -> Array:
        """Elliptical radius of points (N, 2) about the ring of interest, in inner semi-axes, (N,)."""
        d = np.atleast_2d(points) - self.centre_px
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        u, v = c * d[:, 0] + s * d[:, 1], (-s * d[:, 0] + c * d[:, 1]) / self.axis_ratio
        return np.hypot(u, v) / self.inner_px[self.index]


@dataclass(frozen=True, eq=False)
class FitWindow:
    """The pixels a ring fit uses: a disc around the click (all (N,), window px)."""

    xs: Array
    ys: Array
    values: Array
    origin: Array


def _result(click: Array, point: Array | None, feature: str) -> SnapResult:
    c = (float(click[0]), float(click[1]))
    if point is None:
        return SnapResult(c, c, "none", 0.0)
    return SnapResult((float(point[0]), float(point[1])), c, feature, float(np.linalg.norm(point - click)))


def snap_pick(
    image: np.ndarray, click_px: npt.ArrayLike, kind: str = "auto", feature_radius_px: float = 48.0
) -> SnapResult:
    """Move a click to the feature under it, or refuse (module docstring).

    Args:
        image: shape (H, W), raw grey image, metal and contrast dark on light.
        click_px: (2,) the click, raw px.
        kind: one of ``KINDS``.
        feature_radius_px: the largest feature radius looked for (a washer's outer semi-axis,
            a blob's half length), px; sets the window and the background estimate.

    Returns:
        SnapResult; ``feature == "none"`` (and the click unchanged) unless a feature of that kind
        is clearly under the click.
    """
    if kind not in KINDS:
        raise PlannerError(f"unknown snap kind {kind!r} (expected one of {', '.join(KINDS)})")
    click = np.asarray(click_px, dtype=np.float64).reshape(2)
    window = _window(image, click, int(np.ceil(1.6 * feature_radius_px + 8)))
    if window is None:
        return _result(click, None, "none")
    grey, offset = window
    local = click - offset
    if kind in ("auto", "washer"):
        centre, feature = snap_washer(grey, local, feature_radius_px), "washer"
    elif kind == "marker":
        centre, feature = snap_marker(attenuation_image(grey, MARKER_BACKGROUND_PX), local), "marker"
    else:
        centre, feature = snap_blob(attenuation_image(grey, feature_radius_px), local), "blob"
    return _result(click, None if centre is None else centre + offset, feature)


def snap_entry_target(
    image: np.ndarray, entry_px: npt.ArrayLike, target_px: npt.ArrayLike, feature_radius_px: float = 48.0
) -> tuple[SnapResult, SnapResult]:
    """Entry and target snapped (``auto``) so that they never merge into one ring.

    Each is snapped on its own first. When both land on washers within ``MERGE_PX`` of each
    other although the clicks were farther apart (the two washers nearly coincide in the 20°
    view and one ring fit took both), the two rings are fitted jointly from the two clicks
    (``snap_washer_pair``); if that fit does not separate them, both snaps are refused (the
    clicks kept) with the reason.

    Returns:
        (entry's SnapResult, target's SnapResult).
    """
    entry, target = (np.asarray(p, dtype=np.float64).reshape(2) for p in (entry_px, target_px))
    a, b = snap_pick(image, entry, "auto", feature_radius_px), snap_pick(image, target, "auto", feature_radius_px)
    return entry_target_from_singles(image, entry, target, a, b, feature_radius_px)


def entry_target_from_singles(
    image: np.ndarray,
    entry_px: npt.ArrayLike,
    target_px: npt.ArrayLike,
    entry_alone: SnapResult,
    target_alone: SnapResult,
    feature_radius_px: float = 48.0,
) -> tuple[SnapResult, SnapResult]:
    """``snap_entry_target`` from the two clicks' own snaps (``snap_pick(image, click, "auto",
    feature_radius_px)`` of each, made before): a caller that keeps them (the viewer: one click
    moved, the other's snap unchanged) snaps only the moved one again."""
    entry, target = (np.asarray(p, dtype=np.float64).reshape(2) for p in (entry_px, target_px))
    a, b = entry_alone, target_alone
    apart = float(np.linalg.norm(np.subtract(a.point_px, b.point_px)))
    if a.feature != "washer" or b.feature != "washer" or apart > MERGE_PX or np.linalg.norm(entry - target) <= MERGE_PX:
        return a, b
    joint = snap_washer_pair(image, entry, target, feature_radius_px)
    if joint is not None:
        return _result(entry, joint[0], "washer"), _result(target, joint[1], "washer")
    reason = (
        f"entry and target snapped to one ring ({apart:.1f} px apart) and a joint fit of the two washers "
        "did not separate them: both kept as clicked"
    )
    return replace(_result(entry, None, "none"), reason=reason), replace(_result(target, None, "none"), reason=reason)


def snap_washer_pair(
    image: np.ndarray, entry: Array, target: Array, max_radius_px: float
) -> tuple[Array, Array] | None:
    """Centres (2,) x 2 of the entry's and the target's washers fitted together as a pair, each
    ring started at its own click, or None unless both rings pass the fit's checks (contrast,
    residual, centre uncertainty), lie within ``MAX_MOVE_PX`` of their clicks and stay at least
    ``MERGE_PX`` apart (raw px)."""
    middle = 0.5 * (entry + target)
    window = _window(image, middle, int(np.ceil(1.6 * max_radius_px + 8 + np.linalg.norm(entry - target))))
    if window is None:
        return None
    grey, offset = window
    clicks = [entry - offset, target - offset]
    wide = attenuation_image(grey, max_radius_px)
    noise = pixel_noise(wide)
    scale = ring_scale(wide, clicks[0], max_radius_px, noise)
    if scale is None:
        return None
    attenuation = attenuation_image(grey, BACKGROUND_SCALE * scale)
    data = _fit_window(attenuation, middle - offset, 2.0 * scale + 6.0 + 0.5 * float(np.linalg.norm(entry - target)))
    single = None if data is None else fit_rings(data, [(clicks[0], scale)])
    fit = None if single is None else fit_rings(data, [(c, scale) for c in clicks], single, blur_px=SCREEN_BLUR_PX)
    if fit is None or np.linalg.norm(fit.centres_px[0] - fit.centres_px[1]) < MERGE_PX:
        return None
    for i, click in enumerate(clicks):
        if fit.contrasts[i] < MIN_CONTRAST_SIGMAS * noise or fit.relative_residuals[i] > MAX_RELATIVE_RESIDUAL:
            return None
        if fit.centre_sigmas_px[i] > MAX_CENTRE_SIGMA_PX or np.linalg.norm(fit.centres_px[i] - click) > MAX_MOVE_PX:
            return None
    return fit.centres_px[0] + offset, fit.centres_px[1] + offset


def pixel_noise(attenuation: Array) -> float:
    """Robust sigma of the attenuation's pixel noise, from differences of pixels 2 apart.

    (A percentile of the values would take the yoke or the sponge for background when they fill
    much of the window; differences are only disturbed along edges.)
    """
    diff = (attenuation[:, 2:] - attenuation[:, :-2]) / np.sqrt(2.0)
    return noise_level(diff, np.ones(diff.shape, dtype=bool))


def _window(image: np.ndarray, click: Array, half: int) -> tuple[np.ndarray, Array] | None:
    """The square window of half-size ``half`` around the click (clipped), and its offset (2,)."""
    h, w = image.shape[:2]
    if not (0 <= click[0] < w and 0 <= click[1] < h):
        return None
    x0, y0 = int(max(0, np.floor(click[0]) - half)), int(max(0, np.floor(click[1]) - half))
    x1, y1 = int(min(w, np.floor(click[0]) + half + 1)), int(min(h, np.floor(click[1]) + half + 1))
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    return image[y0:y1, x0:x1], np.array([x0, y0], dtype=np.float64)


# ---------------------------------------------------------------------------------------------
# washers


def snap_washer(grey: np.ndarray, click: Array, max_radius_px: float) -> Array | None:
    """Centre (2,) of the washer ring whose hole holds the click, or None (module docstring).

    1. the ring's scale from a ring detector at the click (``ring_scale``), on the attenuation
       against a background wider than any washer;
    2. the attenuation again, against a background just wider than this washer's band: the
       edges of wider structures (the yoke, the sponge, the needle guide) go into the background;
    3. one ring fitted from the click (its shape: axis ratio, angle, outer ratio, blur);
    4. a second ring of that shape searched over a polar grid of offsets by linear least squares
       of the contrasts (``second_ring_start``): the other washer, which may lie almost
       concentric (20° view) or half a ring away (0° view);
    5. both fitted together; the ring nearest the click is the one snapped to, if it passes the
       checks (``_acceptable``: contrast, residual, centre uncertainty, the click well inside its
       hole and nearer its centre than the other's, the pair equally dark);
    6. and if the model-free point-symmetry centre (``symmetry_centre``) agrees with it;
    7. failing that, once more with an intruder ring (``intruder_start``) in the model.

    Args:
        grey: (H, W) the image window around the click.
        click: (2,) the click in the window, px.
        max_radius_px: the largest outer semi-axis looked for, px.
    """
    wide = attenuation_image(grey, max_radius_px)
    noise = pixel_noise(wide)
    scale = ring_scale(wide, click, max_radius_px, noise)
    if scale is None:
        return None
    attenuation = attenuation_image(grey, BACKGROUND_SCALE * scale)
    data = _fit_window(attenuation, click, 2.0 * scale + 6.0)
    if data is None:
        return None
    single = fit_rings(data, [(click, scale)])
    if single is None or single.contrasts[0] < MIN_CONTRAST_SIGMAS * noise or single.rho(click)[0] > 1.0:
        return None  # no ring, or the click is not in its hole: not worth looking for a pair
    pair = second_ring_start(data, single, click, scale)
    double = None if pair is None else fit_rings(data, list(pair), single, blur_px=SCREEN_BLUR_PX)
    fit = single if double is None or double.cost >= single.cost else double
    fit = fit.nearest(click)
    if _passes(fit, attenuation, click, noise):
        return fit.centre_px
    start = intruder_start(attenuation, fit)
    if start is None:
        return None
    rings = [(c, float(r)) for c, r in zip(fit.centres_px, fit.inner_px)]
    again = fit_rings(data, rings, fit, intruder=start)
    if again is None:
        return None
    again = again.nearest(click)
    if np.linalg.norm(again.centre_px - fit.centre_px) > MAX_INTRUDER_SHIFT_PX:
        return None  # explaining the intruder relocates the washer: neither fit is trusted
    return again.centre_px if _passes(again, attenuation, click, noise) else None


def _passes(fit: RingFit, attenuation: Array, click: Array, noise: float) -> bool:
    """The fit's checks (``_acceptable``), then the model-free symmetry centre's agreement."""
    if not _acceptable(fit, click, noise):
        return False
    symmetric, asymmetry = symmetry_centre(attenuation, fit)
    return asymmetry <= MAX_ASYMMETRY and np.linalg.norm(symmetric - fit.centre_px) <= MAX_DISAGREEMENT_PX


def intruder_start(attenuation: Array, fit: RingFit) -> tuple[Array, float] | None:
    """Start (centre (2,), inner radius) of a ring-shaped object the washer fit leaves in its residual, or None.

    The ring detector (``ring_kernel``) runs over what the fit does not explain, at scales from
    0.6 to 2.5 washer inner radii; its strongest response near the washers, at least half a
    washer radius from their centres, is the start.
    """
    h, w = attenuation.shape
    ys, xs = np.mgrid[:h, :w].astype(np.float64)
    residual = (attenuation - ring_model(fit.params, xs, ys, len(fit.contrasts), fit.origin_px)).astype(np.float32)
    inner = float(fit.inner_px[0])
    near = np.hypot(xs - fit.centre_px[0], ys - fit.centre_px[1]) <= fit.outer_ratio * inner
    for c in fit.centres_px:
        near &= np.hypot(xs - c[0], ys - c[1]) >= 0.5 * inner
    best, best_start = 0.0, None
    for s in inner * np.geomspace(0.6, 2.5, 8):
        response = cv2.filter2D(residual, -1, ring_kernel(s), borderType=cv2.BORDER_REPLICATE)
        k = int(np.argmax(np.where(near, response, -np.inf)))
        if response.flat[k] > best:
            best, best_start = float(response.flat[k]), (np.array([xs.flat[k], ys.flat[k]]), float(s))
    return best_start


def symmetry_centre(attenuation: Array, fit: RingFit) -> tuple[Array, float]:
    """Centre (2,) about which the ring of interest is most nearly point-symmetric, and its asymmetry.

    The rest of the fitted model (background plane, the other ring, their overlap) is taken off
    the attenuation, and the centre c minimising sum_x (J(c + x) - J(c - x))^2 over a disc just
    wider than the ring is found: a washer's image is symmetric under a 180° rotation about the
    image of its centre whatever its blur, thickness or the display's response, so this is a
    model-free second estimate. The asymmetry is that sum over 2 sum_x J(c + x)^2 at the optimum
    (0 for a perfectly symmetric ring, 1 for no relation); anything else lying over the ring (a
    marker, an edge the background did not take) raises it.

    Args:
        attenuation: (H, W) the attenuation the fit was made on.
        fit: the ring fit.
    """
    h, w = attenuation.shape
    ys, xs = np.mgrid[:h, :w].astype(np.float64)
    n = len(fit.contrasts)
    rest = ring_model(fit.params, xs, ys, n, fit.origin_px, skip=fit.index)
    J = (attenuation - rest).astype(np.float32)
    radius = fit.outer_ratio * fit.inner_px[fit.index] + 2.0 * fit.blur_px + 1.0
    offsets = disc_offsets(radius)
    simplex = fit.centre_px + np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    best = scipy.optimize.minimize(
        lambda c: point_asymmetry(J, c, offsets),
        fit.centre_px,
        method="Nelder-Mead",
        options={"xatol": 0.01, "fatol": 1e-7, "initial_simplex": simplex},
    )
    return best.x, float(best.fun) if converged(best) else np.inf  # not converged: no agreement to claim


def disc_offsets(radius: float) -> Array:
    """(N, 2) integer offsets (x, y) within ``radius`` of the origin."""
    r = int(np.ceil(radius))
    oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
    disc = ox**2 + oy**2 <= radius**2
    return np.column_stack([ox[disc], oy[disc]]).astype(np.float64)


def point_asymmetry(values: np.ndarray, centre: Array, offsets: Array) -> float:
    """sum (J(c + x) - J(c - x))^2 / (2 sum J(c + x)^2) over offsets x (N, 2); inf if any falls outside.

    0 for an image point-symmetric about ``centre`` (bilinear sampling of ``values`` (H, W)).
    """
    J = np.asarray(values, dtype=np.float32)
    c = np.asarray(centre, dtype=np.float64)

    def sample(sign: float) -> Array:
        m = (c + sign * offsets).astype(np.float32)
        return cv2.remap(
            J, m[None, :, 0], m[None, :, 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan
        ).ravel()

    plus, minus = sample(1.0), sample(-1.0)
    if np.isnan(plus).any() or np.isnan(minus).any():
        return np.inf
    return float(np.sum((plus - minus) ** 2) / max(2.0 * np.sum(plus.astype(np.float64) ** 2), 1e-12))


def _acceptable(fit: RingFit, click: Array, noise: float) -> bool:
    i = fit.index
    if fit.contrasts[i] < MIN_CONTRAST_SIGMAS * noise or fit.inner_px[i] < MIN_RING_PX:
        return False
    if fit.relative_residuals[i] > MAX_RELATIVE_RESIDUAL or fit.centre_sigmas_px[i] > MAX_CENTRE_SIGMA_PX:
        return False
    if fit.rho(click)[0] > MAX_CLICK_RHO or np.linalg.norm(click - fit.centre_px) > MAX_MOVE_PX:
        return False  # the click was not aimed at this ring's centre
    d = np.linalg.norm(click - fit.centre_px)
    if any(d > MAX_DISTANCE_RATIO * np.linalg.norm(click - o) for o in fit.others_px):
        return False  # another ring's centre is nearly as close: which one was meant?
    ratio = fit.contrasts.min() / fit.contrasts.max()
    return not (MIN_PARTNER_CONTRAST <= ratio < MIN_PAIR_CONTRAST_RATIO)  # a pair of unequal washers: doubtful


def ring_kernel(scale: float) -> np.ndarray:
    """Ring detector at inner radius ``scale``: mean over the band [1.15, 1.85] s minus mean over the hole
    [0, 0.75] s."""
    half = int(np.ceil(1.9 * scale)) + 1
    y, x = np.mgrid[-half : half + 1, -half : half + 1]
    r = np.hypot(x, y)
    band = ((r >= 1.15 * scale) & (r <= 1.85 * scale)).astype(np.float32)
    hole = (r <= 0.75 * scale).astype(np.float32)
    return band / band.sum() - hole / hole.sum()


def ring_scale(attenuation: Array, click: Array, max_radius_px: float, noise: float) -> float | None:
    """Inner radius (px) at which a ring detector around the click responds most, or None if too weak."""
    scales = MIN_RING_PX * RING_SCALE_STEP ** np.arange(0, 40)
    scales = scales[scales * 2.0 <= max_radius_px * 1.05]
    x0, y0 = int(round(click[0])), int(round(click[1]))
    h, w = attenuation.shape
    best, best_scale = -np.inf, None
    for s in scales:
        kernel = ring_kernel(s)
        k = kernel.shape[0] // 2
        r = 2
        if x0 - r - k < 0 or y0 - r - k < 0 or x0 + r + k >= w or y0 + r + k >= h:
            break
        patch = attenuation[y0 - r - k : y0 + r + k + 1, x0 - r - k : x0 + r + k + 1].astype(np.float32)
        response = float(cv2.matchTemplate(patch, kernel, cv2.TM_CCORR).max())
        if response > best:
            best, best_scale = response, float(s)
    if best_scale is None or best < 0.5 * MIN_CONTRAST_SIGMAS * noise:
        return None
    return best_scale


def ring_model(params: Array, xs: Array, ys: Array, n_rings: int, origin: Array, skip: int | None = None) -> Array:
    """Blurred elliptical rings plus a background plane, shape of ``xs``.

    params: [q, angle, outer_ratio, blur, b0, bx, by, overlap] + [cx, cy, inner, contrast] of the
    first ring + [cx, cy, inner / first inner, contrast] of each other ring (``_rings``), and
    optionally [cx, cy, inner, contrast, outer_ratio, q, angle] of an *intruder*: a ring-shaped
    object of its own shape lying over the washers (the needle guide's tube seen end-on).
    Each ring is the band between two concentric similar ellipses (a thin plate seen obliquely:
    uniform path length), its edges blurred by a Gaussian; where two rings overlap the sum is
    reduced by ``overlap`` (the display compresses dark values). ``skip`` leaves that ring's own
    band out (but keeps the overlap correction): what the rest of the model explains. The plane
    is about ``origin`` (2,).
    """
    q, angle, ratio, blur, b0, bx, by, overlap = params[:8]
    model = b0 + bx * (xs - origin[0]) + by * (ys - origin[1])
    bands = []
    for k, (cx, cy, inner, contrast) in enumerate(_rings(params, n_rings)):
        band = _ring_band(xs, ys, (cx, cy), inner, q, angle, ratio, blur)
        bands.append(band)
        if k != skip:
            model = model + contrast * band
    if n_rings > 1:
        model = model - overlap * bands[0] * bands[1]
    if params.size > 8 + 4 * n_rings:  # another ring-shaped object over the washers, its own shape
        cx, cy, inner, contrast, own_ratio, own_q, own_angle = params[8 + 4 * n_rings :]
        model = model + contrast * _ring_band(xs, ys, (cx, cy), inner, own_q, own_angle, own_ratio, blur)
    return model


def _rings(params: Array, n_rings: int) -> Array:
    """(n_rings, 4) rows [cx, cy, inner, contrast] from ``ring_model``'s parameters."""
    rows = params[8 : 8 + 4 * n_rings].reshape(n_rings, 4).copy()
    rows[1:, 2] *= rows[0, 2]
    return rows


def _fit_window(attenuation: Array, centre: Array, half: float) -> FitWindow | None:
    """The pixels within ``half`` of ``centre``, or None if too few."""
    h, w = attenuation.shape
    x0, x1 = int(max(0, np.floor(centre[0] - half))), int(min(w, np.ceil(centre[0] + half) + 1))
    y0, y1 = int(max(0, np.floor(centre[1] - half))), int(min(h, np.ceil(centre[1] + half) + 1))
    ys, xs = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    inside = np.hypot(xs - centre[0], ys - centre[1]) <= half
    if inside.sum() < 50:
        return None
    step = int(np.ceil(inside.sum() / MAX_FIT_PIXELS))  # a large ring needs no more pixels than a small one
    xs, ys, values = xs[inside][::step], ys[inside][::step], attenuation[y0:y1, x0:x1][inside][::step]
    return FitWindow(xs, ys, values, np.asarray(centre, dtype=np.float64).copy())


def _ring_band(
    xs: Array, ys: Array, centre: Array, inner: float, q: float, angle: float, ratio: float, blur: float
) -> Array:
    """One blurred elliptical band (0..1), shape of ``xs`` (see ``ring_model``)."""
    return _band_terms(xs, ys, centre, inner, q, angle, ratio, blur, derivatives=False)[0]


def _band_terms(xs, ys, centre, inner, q, angle, ratio, blur, derivatives: bool = True) -> tuple[Array, Array | None]:
    """``_ring_band`` and, with ``derivatives``, its partial derivatives (N, 7) with respect to
    [cx, cy, inner, q, angle, ratio, blur] (analytic: the chain rule through the elliptical
    radius rho, the edge width sqrt(2) blur |grad rho| and erfc)."""
    c, s = np.cos(angle), np.sin(angle)
    dx, dy = xs - centre[0], ys - centre[1]
    w = -s * dx + c * dy
    u, v = c * dx + s * dy, w / q
    uu, vq = u * u, v / q
    rho0 = np.sqrt(uu + v * v)
    rho = rho0 + 1e-9
    g = np.sqrt(uu + vq * vq)
    grad = g / rho  # |d rho / d x|: the normal distance to an ellipse is (rho - a) / grad
    clipped = grad < 1e-3
    width = np.sqrt(2.0) * blur * np.maximum(grad, 1e-3)
    z1, z2 = (rho - ratio * inner) / width, (rho - inner) / width
    band = 0.5 * (scipy.special.erfc(z1) - scipy.special.erfc(z2))
    if not derivatives:
        return band, None
    e1, e2 = np.exp(-(z1 * z1)), np.exp(-(z2 * z2))
    uw = u * w
    # d rho and d g (g = |(u, v / q)|) with respect to [cx, cy, q, angle], through (u, v, q)
    d_rho = np.empty((4, *u.shape))
    d_rho[0] = (s / q) * v - c * u
    d_rho[1] = -(s * u) - (c / q) * v
    d_rho[2] = -(v * vq)
    d_rho[3] = uw - u * vq
    d_rho /= np.maximum(rho0, 1e-12)
    d_g = np.empty_like(d_rho)
    d_g[0] = (s / q**2) * vq - c * u
    d_g[1] = -(s * u) - (c / q**2) * vq
    d_g[2] = -2.0 * vq * vq / q
    d_g[3] = uw - u * vq / q**2
    d_g /= np.maximum(g, 1e-12)
    # the edge width sqrt(2) blur grad, grad = g / rho (constant where clipped)
    d_width = (d_g - grad * d_rho) * (np.sqrt(2.0) * blur * ~clipped / rho)
    # d band = -(1 / sqrt(pi)) (e1 dz1 - e2 dz2), z = (rho - a) / width
    k_width = (-1.0 / np.sqrt(np.pi)) / width
    e1z1, e2z2 = e1 * z1, e2 * z2
    geometric = k_width * ((e1 - e2) * d_rho - (e1z1 - e2z2) * d_width)  # (4, N): cx, cy, q, angle
    out = np.empty((7, *u.shape))
    out[0], out[1], out[3], out[4] = geometric
    out[2] = k_width * (e2 - ratio * e1)  # inner
    out[5] = -inner * k_width * e1  # ratio
    out[6] = (-1.0 / np.sqrt(np.pi)) * (e2z2 - e1z1) / blur  # blur: sqrt(2) grad / width = 1 / blur
    return band, out.T


def ring_model_jacobian(params: Array, xs: Array, ys: Array, n_rings: int, origin: Array) -> Array:
    """d ``ring_model`` / d params, shape (N, P), analytic (the fit's ``jac``; skip=None)."""
    return ring_model_and_jacobian(params, xs, ys, n_rings, origin)[1]


def ring_model_and_jacobian(params: Array, xs: Array, ys: Array, n_rings: int, origin: Array) -> tuple[Array, Array]:
    """``ring_model`` (skip=None) and its Jacobian (N, P) from one evaluation of each band: the
    fit asks for the Jacobian at almost every point it evaluates (its steps are nearly all
    accepted), so computing both together spares a second pass of the bands (same values)."""
    q, angle, ratio, blur, b0, bx, by, overlap = params[:8]
    model = b0 + bx * (xs - origin[0]) + by * (ys - origin[1])
    J = np.zeros((xs.size, params.size))
    J[:, 4], J[:, 5], J[:, 6] = 1.0, xs - origin[0], ys - origin[1]
    rows = _rings(params, n_rings)
    bands, partials = [], []
    for cx, cy, inner, _ in rows:
        band, d = _band_terms(xs, ys, (cx, cy), inner, q, angle, ratio, blur)
        bands.append(band)
        partials.append(d)
        model = model + rows[len(bands) - 1, 3] * band
    if n_rings > 1:
        model = model - overlap * bands[0] * bands[1]
    # the model's sensitivity to each band: its contrast, less the overlap's product term
    weights = [rows[k, 3] - (overlap * bands[1 - k] if n_rings > 1 and k < 2 else 0.0) for k in range(n_rings)]
    first_inner = params[10]
    for k, (band, d, weight) in enumerate(zip(bands, partials, weights)):
        weight = np.asarray(weight)
        J[:, 0] += weight * d[:, 3]
        J[:, 1] += weight * d[:, 4]
        J[:, 2] += weight * d[:, 5]
        J[:, 3] += weight * d[:, 6]
        col = 8 + 4 * k
        J[:, col] = weight * d[:, 0]
        J[:, col + 1] = weight * d[:, 1]
        if k == 0:
            J[:, col + 2] += weight * d[:, 2]
        else:  # inner_k = rel_k * first inner
            J[:, col + 2] = weight * d[:, 2] * first_inner
            J[:, 10] += weight * d[:, 2] * params[col + 2]
        J[:, col + 3] = band
    if n_rings > 1:
        J[:, 7] = -bands[0] * bands[1]
    if params.size > 8 + 4 * n_rings:
        i = 8 + 4 * n_rings
        cx, cy, inner, contrast, own_ratio, own_q, own_angle = params[i:]
        band, d = _band_terms(xs, ys, (cx, cy), inner, own_q, own_angle, own_ratio, blur)
        model = model + contrast * band
        J[:, i], J[:, i + 1], J[:, i + 2], J[:, i + 3] = (
            contrast * d[:, 0],
            contrast * d[:, 1],
            contrast * d[:, 2],
            band,
        )
        J[:, i + 4], J[:, i + 5], J[:, i + 6] = contrast * d[:, 5], contrast * d[:, 3], contrast * d[:, 4]
        J[:, 3] += contrast * d[:, 6]
    return model, J


def second_ring_start(data: FitWindow, single: RingFit, click: Array, scale: float) -> list[tuple[Array, float]] | None:
    """Starts [(centre (2,), inner radius)] x 2 for a pair of rings of one shape, or None.

    The second ring is tried on a polar grid of offsets (0.2 to 2 inner radii) from the first,
    which sits at the click or at the single ring's centre, with the single ring's shape or a
    plain one (outer = 2 inner, the detector's scale, a sharp edge): a single ring fitted to two
    near-concentric rings lands between them with a widened band and a blurred edge. For each,
    the background plane and the contrasts are solved by linear least squares; the pair with the
    smallest residual wins.
    """
    xs, ys, values = data.xs[::2], data.ys[::2], data.values[::2]  # every other pixel is enough to rank starts
    base = [np.ones_like(xs), xs - data.origin[0], ys - data.origin[1]]
    q, angle = single.axis_ratio, single.angle_rad
    shapes = [
        (float(single.inner_px[0]), (q, angle, single.outer_ratio, min(single.blur_px, SCREEN_BLUR_PX))),
        (scale, (q, angle, 2.0, SCREEN_BLUR_PX)),
    ]

    scale2 = (ROBUST_SCALE * max(float(np.percentile(values, 90)), 1e-3)) ** 2
    best, best_cost = None, np.inf
    for inner, shape in shapes:
        for first in (click, single.centre_px):
            band1 = _ring_band(xs, ys, first, inner, *shape)
            centres = first + _partner_offsets(inner)
            bands2 = _ring_band(xs[None, :], ys[None, :], (centres[:, :1], centres[:, 1:]), inner, *shape)
            costs = _pair_costs(np.column_stack([*base, band1]), bands2, values, scale2)
            k = int(np.argmin(costs))
            if costs[k] < best_cost:
                best, best_cost = [(first.copy(), inner), (centres[k], inner)], float(costs[k])
    return best


def _partner_offsets(inner: float) -> Array:
    """(K, 2) offsets of the second ring's trial centres from the first (``second_ring_start``):
    radii 0.25 to 2 inner radii, every 30° inside one inner radius and every 20° beyond."""
    rows = []
    for r in np.array([0.25, 0.5, 0.8, 1.1, 1.4, 1.7, 2.0]) * inner:
        t = np.radians(np.arange(0, 360, 30 if r < inner else 20))
        rows.append(r * np.column_stack([np.cos(t), np.sin(t)]))
    return np.vstack(rows)


def _pair_costs(shared: Array, bands2: Array, values: Array, scale2: float) -> Array:
    """Robust cost (K,) of each trial pair, all at once: the columns ``shared`` (N, 4) (background
    plane, first band) with each trial's second band ``bands2`` (K, N) and their product, the
    contrasts solved by iteratively reweighted linear least squares (two rounds: what the pair
    cannot explain weighs little); inf where a contrast comes out non-positive.

    The (K, 6, 6) normal equations are assembled by blocks (shared x shared, shared x own,
    own x own), so no (K, N, 6) design matrix is formed.
    """
    K, N = bands2.shape
    own = np.stack([bands2, shared[:, 3] * bands2], axis=1)  # (K, 2, N)
    pairs = (shared[:, :, None] * shared[:, None, :]).reshape(N, 16)
    weights = np.ones((K, N))
    for _ in range(2):
        w_own = own * weights[:, None, :]  # (K, 2, N)
        G = np.empty((K, 6, 6))
        G[:, :4, :4] = (weights @ pairs).reshape(K, 4, 4)
        G[:, :4, 4:] = np.swapaxes(w_own @ shared, 1, 2)
        G[:, 4:, :4] = w_own @ shared
        G[:, 4:, 4:] = w_own @ np.swapaxes(own, 1, 2)
        rhs = np.concatenate([weights @ (shared * values[:, None]), w_own @ values], axis=1)
        coef = np.linalg.solve(G + 1e-12 * np.eye(6), rhs[:, :, None])[:, :, 0]
        r2 = (coef[:, :4] @ shared.T + np.einsum("ki,kin->kn", coef[:, 4:], own) - values) ** 2
        weights = 1.0 / (1.0 + r2 / scale2)
    costs = np.sum(np.log1p(r2 / scale2), axis=1)
    costs[(coef[:, 3] <= 0) | (coef[:, 4] <= 0) | ~np.isfinite(costs)] = np.inf
    return costs


def fit_rings(
    data: FitWindow,
    rings: list[tuple[Array, float]],
    shape: RingFit | None = None,
    blur_px: float | None = None,
    intruder: tuple[Array, float] | None = None,
) -> RingFit | None:
    """Least-squares fit of ``ring_model`` (robust loss) to the window's pixels; None if it fails.

    Args:
        data: the pixels fitted.
        rings: starts [(centre (2,), inner radius px)], one or two.
        shape: a previous fit whose shape starts this one (default: a near-circular ring, outer = 2 inner).
        blur_px: the starting edge blur (default: the shape's, or 1.2 px).
        intruder: start (centre (2,), inner radius px) of an intruder ring (``ring_model``), or None.
    """
    xs, ys, values = data.xs, data.ys, data.values
    n = len(rings)
    contrast = max(float(np.percentile(values, 90)), 1e-3)
    if shape is None:
        start = [0.95, 0.0, 2.0, 1.2, 0.0, 0.0, 0.0, 0.0]
    else:
        start = [shape.axis_ratio, shape.angle_rad, shape.outer_ratio, shape.blur_px, 0.0, 0.0, 0.0, 0.0]
    if blur_px is not None:
        start[3] = blur_px
    lower = [0.35, -2 * np.pi, 1.3, 0.3, -np.inf, -np.inf, -np.inf, 0.0]
    upper = [1.0, 2 * np.pi, 4.0, MAX_BLUR_PX, np.inf, np.inf, np.inf, np.inf]
    for k, (c, s) in enumerate(rings):
        if k == 0:
            start += [c[0], c[1], s, contrast]
            lower += [c[0] - s, c[1] - s, 0.5 * s, 0.0]
            upper += [c[0] + s, c[1] + s, 2.0 * s, np.inf]
        else:  # the other washer of the pair: the same size to within the magnification difference
            start += [c[0], c[1], 1.0, contrast]
            lower += [c[0] - 0.5 * s, c[1] - 0.5 * s, 1.0 - PAIR_SIZE_TOLERANCE, 0.0]
            upper += [c[0] + 0.5 * s, c[1] + 0.5 * s, 1.0 + PAIR_SIZE_TOLERANCE, np.inf]
    if intruder is not None:
        (c, s), q0 = intruder, start[0]
        start += [c[0], c[1], s, contrast, 1.5, q0, start[1]]
        lower += [c[0] - s, c[1] - s, 0.5 * s, 0.0, 1.1, 0.35, -2 * np.pi]
        upper += [c[0] + s, c[1] + s, 2.0 * s, np.inf, 4.0, 1.0, 2 * np.pi]
    start = np.clip(start, np.array(lower) + 1e-9, np.array(upper) - 1e-9)
    latest: dict[str, Array] = {}  # the Jacobian at the point last evaluated (``ring_model_and_jacobian``)

    def residuals(p: Array) -> Array:
        model, latest["jac"] = ring_model_and_jacobian(p, xs, ys, n, data.origin)
        latest["at"] = p.copy()
        return model - values

    def jacobian(p: Array, *_) -> Array:
        if "at" in latest and np.array_equal(p, latest.pop("at")):
            return latest.pop("jac")  # handed over once: the solver scales it in place
        return ring_model_jacobian(p, xs, ys, n, data.origin)

    try:
        fit = scipy.optimize.least_squares(
            residuals,
            start,
            bounds=(lower, upper),
            jac=jacobian,
            loss=FIT_LOSS,
            f_scale=ROBUST_SCALE * contrast,
            x_scale="jac",
            max_nfev=MAX_FIT_EVALUATIONS,
            tr_solver="lsmr",
        )
    except (ValueError, np.linalg.LinAlgError):
        return None
    if fit.status < 0 or not np.isfinite(fit.cost):
        return None  # (status 0, out of evaluations, is judged by the quality checks like any other)
    p = fit.x
    q, angle, ratio, blur = (float(v) for v in p[:4])
    per_ring = _rings(p, n)
    dof = max(values.size - p.size, 1)
    try:
        jac = np.asarray(fit.jac)
        if n == 1:
            jac[:, 7] = 0.0  # the overlap term does nothing for one ring
        normal = np.einsum("mi,mj->ij", jac, jac)
        normal[7, 7] += 1e-12 if n > 1 else 1.0
        cov = np.linalg.inv(normal) * (2.0 * fit.cost / dof)
        sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        sig = np.full(p.size, np.inf)
    centre_sigmas = np.hypot(sig[8 : 8 + 4 * n : 4], sig[9 : 8 + 4 * n : 4])
    residual = fit.fun
    relative = []
    for cx, cy, inner, ring_contrast in per_ring:
        support = _ring_band(xs, ys, (cx, cy), inner, q, angle, ratio + 0.1, blur) > 0.5
        support |= _ring_band(xs, ys, (cx, cy), 1e-3, q, angle, inner / 1e-3, blur) > 0.5  # the hole
        rms = 1.4826 * float(np.median(np.abs(residual[support]))) if support.any() else np.inf
        relative.append(rms / ring_contrast if ring_contrast > 0 else np.inf)
    return RingFit(
        per_ring[:, :2].copy(),
        per_ring[:, 2].copy(),
        per_ring[:, 3].copy(),
        centre_sigmas,
        np.array(relative),
        q,
        angle,
        ratio,
        blur,
        float(fit.cost),
        p,
        data.origin,
    )


# ---------------------------------------------------------------------------------------------
# markers and blobs


def snap_marker(attenuation: Array, click: Array) -> Array | None:
    """Sub-pixel centre (2,) of the filled disc (a wrist marker) under the click, or None.

    ``spheres.measure_blob`` (local-background centroid, re-centred) is started at the click with
    three radius guesses; all that find a disc of a marker's size holding the click must agree.
    """
    found = []
    for radius in MARKER_START_RADII_PX:
        measured = measure_blob(attenuation, click, radius)
        if not isinstance(measured, tuple):
            continue  # no filled disc, or an elongated one (two spheres, a streak)
        centre, r, background = measured
        if MARKER_RADIUS_PX[0] <= r <= MARKER_RADIUS_PX[1] and np.linalg.norm(centre - click) <= MARKER_CLICK_RADII * r:
            found.append((centre, r, background))
    if len(found) < 2 or max(np.linalg.norm(c - found[0][0]) for c, _, _ in found) > MAX_DISAGREEMENT_PX:
        return None  # fewer than two starts find the disc, or they disagree
    centre = np.mean([c for c, _, _ in found], axis=0)
    _, r, background = found[0]
    if point_asymmetry(attenuation - background, centre, disc_offsets(r + 2.0)) > MAX_MARKER_ASYMMETRY:
        return None  # a sphere's blob is point-symmetric: something else lies over this one
    return centre


def snap_blob(attenuation: Array, click: Array) -> Array | None:
    """Area centroid (2,) of the half-maximum region of the blob under the click, or None.

    Refused unless the region is compact (solidity), inside the window, and the click lies near
    its centre (within BLOB_CLICK_FRACTION of its minor semi-axis): a click at the end of a
    blob (a calyx's entry) is not moved to its middle.
    """
    row, col = _pixel(click)
    level = float(np.median(attenuation[max(0, row - 2) : row + 3, max(0, col - 2) : col + 3]))
    noise = pixel_noise(attenuation)
    if level < MIN_CONTRAST_SIGMAS * noise:
        return None
    _, labels = cv2.connectedComponents((attenuation > 0.5 * level).astype(np.uint8), connectivity=8)
    region = labels == labels[row, col]
    if labels[row, col] == 0 or region[0].any() or region[-1].any() or region[:, 0].any() or region[:, -1].any():
        return None  # not under the click, or cut by the window: not a compact blob
    contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    hull = cv2.convexHull(max(contours, key=len))
    area = float(region.sum())
    if area < MIN_BLOB_AREA_PX or area / max(cv2.contourArea(hull), 1.0) < MIN_BLOB_SOLIDITY:
        return None
    yy, xx = np.nonzero(region)
    centre = np.array([xx.mean(), yy.mean()])
    minor = 2.0 * np.sqrt(
        max(np.linalg.eigvalsh(np.cov(np.vstack([xx, yy])))[0], 0.0)
    )  # uniform ellipse: var = a^2 / 4
    if np.linalg.norm(centre - click) > BLOB_CLICK_FRACTION * minor:
        return None
    if point_asymmetry(attenuation, centre, np.column_stack([xx, yy]) - centre) > MAX_BLOB_ASYMMETRY:
        return None  # an ellipsoid's blob is point-symmetric: something else lies over this one
    return centre


def _pixel(point: Array) -> tuple[int, int]:
    return int(round(point[1])), int(round(point[0]))
