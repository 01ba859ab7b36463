"""A wrist marker measured by a model fit (beyond the thesis).

The general sphere detector (``detection.spheres``) finds a marker as a round blob on a smooth
local background; a marker lying over the edge of a washer ring, the yoke it is set in, a link or
a calyx is not one: it is missed, or its centroid is pulled towards the structure by up to a few
px. Each marker is measured here by least squares on the attenuation image
(``spheres.attenuation_image``, where structures crossed by one ray add up): a sphere's chord
profile, its rim softened by the imaging blur, on a plane background plus two blurred, curved
steps (the edges of the structures under it), so the structure is modelled rather than averaged
into the centre. The profile's radius and blur are the image's own, taken from the markers found
in the same image (``fit_marker_shape``), so only the centre, the amplitude and the background
are fitted at each marker. It measures every detected marker (``wrist_markers.marker_candidates``)
and one the detector missed where the other three put it (``wrist_markers.recover_marker``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.optimize
import scipy.special
from scipy.special import ndtr

from planner3d.detection.spheres import window

Array = npt.NDArray[np.float64]

#: The fit window's half-size beyond the profile radius, px (the background's structure farther
#: out tells little about the centre and needs more model).
WINDOW_MARGIN_PX = 4.0
#: Edge orientations and offsets from the centre (in profile radii) scanned for the two edges' start.
EDGE_ORIENTATIONS = 16
EDGE_OFFSETS = np.array([0.0, 0.5, 1.0, 1.5])
#: The best this many pairs of the scan are fitted in full.
EDGE_STARTS = 2
#: Model evaluations allowed per fit (one converges in 10-30).
MAX_EVALUATIONS = 60
#: A fit whose centre lies farther than this from the window's centre is repeated about it, px.
RECENTRE_PX = 1.0
#: A measured marker's peak must exceed the fit's RMS residual this many times.
MIN_CONTRAST = 5.0
#: The blur (soft rim) is never taken below this, px.
MIN_BLUR_PX = 0.2


@dataclass(frozen=True)
class MarkerShape:
    """The imaged profile of the markers in one image: radius and rim blur of the chord model, px."""

    radius_px: float
    blur_px: float


def chord_profile(d2: Array, radius_px: float, blur_px: float) -> Array:
    """A sphere's chord length sqrt(R^2 - d^2) with its rim softened over ~``blur_px`` (same shape as d2).

    sqrt(2 R s softplus((R^2 - d^2) / (2 R s))): the chord inside, a smooth tail outside.
    """
    scale = 2.0 * radius_px * blur_px
    return np.sqrt(scale * np.logaddexp(0.0, (radius_px**2 - d2) / scale))


def marker_model(params: Array, gx: Array, gy: Array, shape: MarkerShape) -> Array:
    """Attenuation at pixels (gx, gy) (N,) of one marker on its background.

    Args:
        params: (6 + 4 E,) cx, cy, amplitude, b0, bx, by, then per edge: height, angle (rad),
            offset (px, along the edge normal from the centre), curvature (1/px).
        gx, gy: (N,) pixel coordinates.
        shape: the profile's radius and blur.
    """
    cx, cy, amplitude, b0, bx, by = params[:6]
    dx, dy = gx - cx, gy - cy
    model = amplitude * chord_profile(dx**2 + dy**2, shape.radius_px, shape.blur_px) + b0 + bx * dx + by * dy
    for height, angle, offset, curvature in np.reshape(params[6:], (-1, 4)):
        c, s = np.cos(angle), np.sin(angle)
        along = -s * dx + c * dy
        model = model + height * ndtr((c * dx + s * dy - offset + 0.5 * curvature * along**2) / shape.blur_px)
    return model


def marker_jacobian(params: Array, gx: Array, gy: Array, shape: MarkerShape) -> Array:
    """The derivatives (N, 6 + 4 E) of ``marker_model`` with respect to its parameters (same order).

    The chord profile's derivative is -sigmoid(z) / (2 P) per unit of d^2 (z = (R^2 - d^2) / (2 R s)),
    a step's is its Gaussian density over the blur, along its curved normal coordinate.
    """
    cx, cy, amplitude, b0, bx, by = params[:6]
    dx, dy = gx - cx, gy - cy
    R, s = shape.radius_px, shape.blur_px
    scale = 2.0 * R * s
    z = (R**2 - dx**2 - dy**2) / scale
    profile = np.sqrt(scale * np.logaddexp(0.0, z))
    slope = scipy.special.expit(z) / np.maximum(profile, 1e-12)  # -d profile / d(d^2), times 2
    J = np.empty((gx.size, params.size))
    J[:, 0] = amplitude * slope * dx - bx
    J[:, 1] = amplitude * slope * dy - by
    J[:, 2] = profile
    J[:, 3] = 1.0
    J[:, 4] = dx
    J[:, 5] = dy
    for k, (height, angle, offset, curvature) in enumerate(np.reshape(params[6:], (-1, 4))):
        c, sn = np.cos(angle), np.sin(angle)
        normal, along = c * dx + sn * dy, -sn * dx + c * dy
        u = (normal - offset + 0.5 * curvature * along**2) / s
        density = height * np.exp(-0.5 * u**2) / (np.sqrt(2.0 * np.pi) * s)
        J[:, 0] += density * (-c + curvature * along * sn)
        J[:, 1] += density * (-sn - curvature * along * c)
        j = 6 + 4 * k
        J[:, j] = ndtr(u)
        J[:, j + 1] = density * along * (1.0 - curvature * normal)
        J[:, j + 2] = -density
        J[:, j + 3] = density * 0.5 * along**2
    return J


@dataclass(frozen=True, eq=False)
class MarkerFit:
    """A marker measured by the model fit.

    Attributes:
        centre_px: (2,) raw px.
        edges: number of background edges the fit used.
        contrast: the marker's peak over the fit's RMS residual.
    """

    centre_px: Array
    edges: int
    contrast: float


def _disc(attenuation: Array, centre: Array, half: float) -> tuple[Array, Array, Array, Array]:
    """Pixels (gx, gy, values) of the disc of radius ``half`` about ``centre``, and their squared distance."""
    ys, xs, patch = window(attenuation, centre, half)
    d2 = (xs - centre[0]) ** 2 + (ys - centre[1]) ** 2
    use = d2 <= half**2
    return xs[use].astype(np.float64), ys[use].astype(np.float64), patch[use], d2[use]


def _bic(residual: Array, n_params: int) -> float:
    n = residual.size
    return n * np.log(max(float(residual @ residual) / n, 1e-30)) + n_params * np.log(n)


def fit_marker_shape(attenuation: Array, centres_px: Array, radius_guess_px: float) -> MarkerShape:
    """The markers' profile radius and blur in one image, the median over markers found there.

    Args:
        attenuation: (H, W) attenuation image.
        centres_px: (K, 2) centres of markers found in it (K >= 1).
        radius_guess_px: a start for the radius (the detector's expected radius).
    """
    radii, blurs = [], []
    for centre in np.asarray(centres_px, dtype=np.float64):
        gx, gy, v, d2 = _disc(attenuation, centre, radius_guess_px + WINDOW_MARGIN_PX)
        background = (
            float(np.median(v[d2 >= (radius_guess_px + 2.0) ** 2]))
            if np.any(d2 >= (radius_guess_px + 2.0) ** 2)
            else 0.0
        )
        start = np.array(
            [
                centre[0],
                centre[1],
                0.7 * radius_guess_px,
                1.0,
                max(v.max() - background, 1e-3) / radius_guess_px,
                background,
                0.0,
                0.0,
            ]
        )

        def residuals(p: Array) -> Array:
            shape = MarkerShape(abs(p[2]) + 1e-3, max(abs(p[3]), MIN_BLUR_PX))
            return marker_model(np.concatenate([p[:2], p[4:]]), gx, gy, shape) - v

        fit = scipy.optimize.least_squares(residuals, start, method="lm", max_nfev=400)
        radii.append(abs(fit.x[2]))
        blurs.append(max(abs(fit.x[3]), MIN_BLUR_PX))
    return MarkerShape(float(np.median(radii)), float(np.median(blurs)))


def edge_starts(
    residual: Array, jacobian: Array, centre: Array, gx: Array, gy: Array, shape: MarkerShape
) -> list[Array]:
    """Starts (height, angle, offset, 0) * 2 of the ``EDGE_STARTS`` pairs of straight blurred
    steps that best explain a fit's residual together, by linear least squares.

    The steps scanned are ``EDGE_ORIENTATIONS`` orientations at offsets ``EDGE_OFFSETS`` profile
    radii from ``centre``; each is first made orthogonal to the fit's own Jacobian, so a step is
    scored by what the marker and its plane cannot explain. The two are scored jointly: a washer
    ring, a link or the yoke seen across the marker is a band, two edges of opposite sign, neither
    of which alone explains it.

    Args:
        residual: (N,) data - model of the plain fit.  jacobian: its (N, P) Jacobian.
        centre: (2,) its centre.  gx, gy: (N,) pixels.  shape: the profile.
    """
    dx, dy = gx - centre[0], gy - centre[1]
    angles, offsets = np.meshgrid(
        np.linspace(0.0, 2 * np.pi, EDGE_ORIENTATIONS, endpoint=False), EDGE_OFFSETS * shape.radius_px
    )
    angles, offsets = angles.ravel(), offsets.ravel()
    normal = np.cos(angles)[:, None] * dx + np.sin(angles)[:, None] * dy
    columns = ndtr((normal - offsets[:, None]) / shape.blur_px).T  # (N, S)
    q, _ = np.linalg.qr(jacobian)
    columns = columns - q @ (q.T @ columns)
    gram, along = columns.T @ columns, columns.T @ residual
    diagonal = np.maximum(np.diag(gram), 1e-12)
    i, j = np.triu_indices(len(angles), 1)
    det = np.maximum(diagonal[i] * diagonal[j] - gram[i, j] ** 2, 1e-12)
    hi = (diagonal[j] * along[i] - gram[i, j] * along[j]) / det
    hj = (diagonal[i] * along[j] - gram[i, j] * along[i]) / det
    best = np.argsort(-(hi * along[i] + hj * along[j]))[:EDGE_STARTS]  # the drop in the residual's sum of squares
    return [np.array([hi[k], angles[i[k]], offsets[i[k]], 0.0, hj[k], angles[j[k]], offsets[j[k]], 0.0]) for k in best]


def measure_marker(
    attenuation: Array, predicted_px: npt.ArrayLike, shape: MarkerShape, search_px: float
) -> MarkerFit | None:
    """The marker near ``predicted_px``: the marker on a plane, or on a plane and two curved
    edges (started from ``edge_starts``), whichever explains the window better by the Bayesian
    information criterion; measured again in a window about the first centre when that lies more
    than ``RECENTRE_PX`` from the prediction (the window is then centred on the marker).

    Args:
        attenuation: (H, W) attenuation image.
        predicted_px: (2,) where the marker must be, raw px.
        shape: the image's marker profile (``fit_marker_shape``).
        search_px: the centre may lie this far from the prediction.

    Returns:
        the fit, or None when no marker of that profile is there (the centre leaves the search
        radius, the amplitude is not positive, or the marker does not stand out of the residual).
    """
    p = np.asarray(predicted_px, dtype=np.float64)
    fit = _fit_window(attenuation, p, shape)
    if fit is not None and np.hypot(*(fit.centre_px - p)) > RECENTRE_PX:
        fit = _fit_window(attenuation, fit.centre_px, shape)
    if fit is None or np.hypot(*(fit.centre_px - p)) > search_px or fit.contrast < MIN_CONTRAST:
        return None
    return fit


def _fit_window(attenuation: Array, centre: Array, shape: MarkerShape) -> MarkerFit | None:
    """``measure_marker``'s fit in the window about ``centre``; None if the window is too small
    or the amplitude not positive."""
    gx, gy, v, d2 = _disc(attenuation, centre, shape.radius_px + WINDOW_MARGIN_PX)
    if v.size < 20:
        return None
    outside = d2 >= (shape.radius_px + 2.0) ** 2
    background = float(np.median(v[outside])) if outside.any() else 0.0

    def solve(start: Array) -> tuple[float, Array, Array]:
        fit = scipy.optimize.least_squares(
            lambda q: marker_model(q, gx, gy, shape) - v,
            start,
            jac=lambda q: marker_jacobian(q, gx, gy, shape),
            method="lm",
            max_nfev=MAX_EVALUATIONS,
        )
        return _bic(fit.fun, start.size), fit.x, fit.fun

    plain = solve(
        np.array([centre[0], centre[1], max(v.max() - background, 1e-3) / shape.radius_px, background, 0.0, 0.0])
    )
    jacobian = marker_jacobian(plain[1], gx, gy, shape)
    tries = [plain] + [
        solve(np.concatenate([plain[1], edges]))
        for edges in edge_starts(-plain[2], jacobian, plain[1][:2], gx, gy, shape)
    ]
    tries = [t for t in tries if np.hypot(*(t[1][:2] - centre)) <= shape.radius_px] or [plain]
    _, x, residual = min(tries, key=lambda t: t[0])
    if x[2] <= 0:
        return None
    rms = float(np.sqrt(np.mean(residual**2))) + 1e-12
    return MarkerFit(x[:2].copy(), (x.size - 6) // 4, float(x[2] * shape.radius_px / rms))
