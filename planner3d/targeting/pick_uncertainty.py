"""The picks' uncertainty carried into a predicted miss at the target (issue 19.4; beyond the thesis).

Every pick (four wrist markers, entry and target, in both views) is uncertain by

- its snap: a feature-snapped centre (a marker blob's model fit, a washer ring) is measured to a
  fraction of a pixel, a click that found no feature stands where the hand put it
  (``SIGMA_PX``);
- the other view's epipolar curve: two picks of one point lie on each other's curves (with the
  C-arm's re-positioning undone, as the viewer draws them); the distance of a pick from where the
  registration puts it is at least its error (for a marker: its misfit to the marker file);
- the calibration's predicted error away from its spheres (``targeting.view_refinement
  .calibration_sigma_px``, thesis 6.1.4's back-projection error, held out), smooth across the
  image (correlated between nearby picks, as the refinement models it).

The first two add in quadrature, independent per pick (isotropic, 1 sigma per image
coordinate); the third is added correlated. Their effect on
the needle is found by Monte Carlo, as ``arm.readout_spread`` does for the read-out: each sample
perturbs every pick and registers again, giving a wrist frame F_s and an entry and target; the
needle is laid through that entry and target in that wrist frame. The arm is set in the wrist
frame the nominal picks registered, so the sample's line in the world is ``F0 F_s^-1`` of its
own; its distance from the nominal target and entry is the miss that pick error would cause.

The registration is the planner's: ``refined_miss_spread`` linearises the targeting refinement
(``targeting.view_refinement``: wrist pose, entry, target and view 2's re-positioning estimated
together from all picks with a prior on the re-positioning; Gauss-Newton from the plain DLT
triangulation (thesis 3.4) and the rigid fit of the marker file (thesis 5.2), so each sample is a
matrix product). The read-out grid is left out; its own spread (``arm.readout_spread``) is
combined in quadrature.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from planner3d.arm.readout_spread import ReadoutSpread
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.stereo import PICK_SIGMA_PX
from planner3d.geometry.triangulation import triangulate_dlt
from planner3d.targeting.view_refinement import (
    CALIBRATION_CORRELATION_PX,
    MARKER_SIGMA_PX,
    WEIGHTINGS,
    Weighting,
    calibration_sigma_px,
)

Array = npt.NDArray[np.float64]

#: 1-sigma error per image coordinate of a pick by how it was measured, px: a wrist marker's
#: model-fit centre (``view_refinement.MARKER_SIGMA_PX``), a washer ring or calyx blob fitted
#: under the click (a model fit over a larger feature: taken as half a pixel), a click that found
#: no feature (``geometry.stereo.PICK_SIGMA_PX``).
SIGMA_PX = {"marker": MARKER_SIGMA_PX, "washer": 0.5, "blob": 0.5, "none": PICK_SIGMA_PX}
#: Monte Carlo samples (a p95 to a few per cent) and the fixed seed (the same picks, the same figure).
SAMPLES = 2000
SEED = 11
#: The target's radius where the case gives none, mm: the thesis's calyx of 10 mm or more in
#: diameter, for which 5 mm placement accuracy suffices (thesis 1.2).
DEFAULT_TARGET_RADIUS_MM = 5.0


@dataclass(frozen=True)
class PickMissSpread:
    """The miss the picks' uncertainty alone predicts, mm: median and 95th percentile at entry and target."""

    entry_median_mm: float
    entry_p95_mm: float
    target_median_mm: float
    target_p95_mm: float


@dataclass(frozen=True)
class PredictedMiss:
    """The predicted miss at the target shown with a plan, and whether it exceeds the target's radius.

    Attributes:
        picks: the picks' own part (``pick_miss_spread``).
        target_p95_mm: the picks' and the read-out's 95 % miss at the target, in quadrature, mm.
        target_radius_mm: the target's radius the miss is judged against, mm.
        sigma_px: view name -> pick name -> the pick's 1-sigma error used, px.
    """

    picks: PickMissSpread
    target_p95_mm: float
    target_radius_mm: float
    sigma_px: dict[str, dict[str, float]]

    @property
    def exceeds_target(self) -> bool:
        return self.target_p95_mm > self.target_radius_mm

    @property
    def flag(self) -> str | None:
        """The plan's flag when the predicted miss exceeds the target's radius, else None."""
        if not self.exceeds_target:
            return None
        return (
            f"the predicted miss at the target, {self.target_p95_mm:.1f} mm (95 %: picks and read-out), exceeds the "
            f"target's radius of {self.target_radius_mm:.1f} mm: re-pick the least certain points "
            f"({', '.join(self.least_certain())})"
        )

    def summary(self) -> str:
        """One line for the plan's text (``planner3d plan`` and the viewer)."""
        p = self.picks
        verdict = "EXCEEDS the target's radius" if self.exceeds_target else "within the target's radius"
        return (
            f"Predicted miss at the target (the picks' uncertainty and the read-out's): 95 % under "
            f"{self.target_p95_mm:.1f} mm, {verdict} of {self.target_radius_mm:.1f} mm (the picks alone: "
            f"median {p.target_median_mm:.1f} mm, 95 % under {p.target_p95_mm:.1f} mm)"
        )

    def least_certain(self, n: int = 2) -> list[str]:
        """The ``n`` picks with the largest error, 'view name' each."""
        items = [(s, f"{view} {name}") for view, picks in self.sigma_px.items() for name, s in picks.items()]
        return [label for _, label in sorted(items, key=lambda item: -item[0])[:n]]

    def to_dict(self) -> dict:
        """JSON-ready (mm, px)."""
        p = self.picks
        return {
            "target_p95_mm": self.target_p95_mm,
            "target_radius_mm": self.target_radius_mm,
            "exceeds_target_radius": self.exceeds_target,
            "picks": {
                "entry": {"median": p.entry_median_mm, "p95": p.entry_p95_mm},
                "target": {"median": p.target_median_mm, "p95": p.target_p95_mm},
            },
            "pick_sigma_px": self.sigma_px,
        }


def batch_rigid_fit(source: Array, target: Array) -> Array:
    """Kabsch fits of one point set onto many (Umeyama 1991, proper rotations).

    Args:
        source: (M, 3) points in the source frame.  target: (S, M, 3) the same points measured, S times.

    Returns:
        (S, 4, 4) T_target_source per sample.
    """
    cs, ct = source.mean(axis=0), target.mean(axis=1)
    H = np.einsum("mi,smj->sij", source - cs, target - ct[:, None])
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("sji,skj->sik", Vt, U)))
    D = np.zeros((len(target), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    R = np.einsum("sji,sjk,slk->sil", Vt, D, U)
    T = np.zeros((len(target), 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = ct - np.einsum("sij,j->si", R, cs)
    T[:, 3, 3] = 1.0
    return T


def line_point_distance(origin: Array, direction: Array, point: Array) -> Array:
    """Distances (S,) of a point (3,) from lines (S, 3) origins and (S, 3) unit directions."""
    v = point - origin
    return np.linalg.norm(v - np.sum(v * direction, axis=1, keepdims=True) * direction, axis=1)


def refined_miss_spread(
    P1: npt.ArrayLike,
    P2: npt.ArrayLike,
    x1_px: npt.ArrayLike,
    x2_px: npt.ArrayLike,
    snap_sigma_px: npt.ArrayLike,
    marker_model_mm: npt.ArrayLike,
    weighting: Weighting,
    calibration_px: npt.ArrayLike = (0.0, 0.0),
    samples: int = SAMPLES,
    seed: int = SEED,
) -> tuple[PickMissSpread, Array]:
    """The miss the picks' uncertainty predicts, through the planner's registration (module docstring).

    Each pick's error: its snap's (``snap_sigma_px``), its distance from where the registration
    puts it (the residual of the linearised fit: for entry and target, the distance from the other
    view's epipolar curve with the re-positioning undone; for a marker, its misfit to the marker
    file), both independent per pick; and the calibration's predicted error, correlated between
    picks as ``view_refinement`` models it (``CALIBRATION_CORRELATION_PX``).

    Args:
        P1, P2: (3, 4) the two views' projection matrices (world mm -> corrected px).
        x1_px, x2_px: (M + 2, 2) the picks in each view, corrected px: the M wrist markers (in
            ``marker_model_mm``'s order), then entry, then target.
        snap_sigma_px: (2, M + 2) each pick's snap error per image coordinate, px (``SIGMA_PX``).
        marker_model_mm: (M, 3) the markers' centres in the wrist frame (the marker file), M >= 3.
        weighting: the registration's weighting (``view_refinement.WEIGHTINGS``): the pick noise it
            assumes and its prior on view 2's re-positioning (a robust loss is taken as quadratic).
        calibration_px: (2,) the calibration's predicted error per view, px.
        samples: Monte Carlo samples.  seed: the sampling's seed.

    Returns:
        (the spread, (2, M + 2) each pick's independent 1-sigma error used: snap and residual, px).
    """
    x = np.stack([np.asarray(x1_px, dtype=np.float64), np.asarray(x2_px, dtype=np.float64)])  # (2, K, 2)
    snap = np.asarray(snap_sigma_px, dtype=np.float64)
    model = np.asarray(marker_model_mm, dtype=np.float64)
    m, k = len(model), x.shape[1]
    if x.shape != (2, m + 2, 2) or snap.shape != (2, k):
        raise ValueError(f"picks (2, {m + 2}, 2) and sigma (2, {m + 2}) expected, got {x.shape} and {snap.shape}")
    Ps = [np.asarray(P1, dtype=np.float64), np.asarray(P2, dtype=np.float64)]
    cal = np.asarray(calibration_px, dtype=np.float64)
    # the weights the registration gives each pick coordinate (view_refinement.whitening, diagonal)
    assumed = np.where(np.arange(k) < m, weighting.marker_sigma_px, weighting.point_sigma_px)
    w = 1.0 / np.sqrt(assumed[None] ** 2 + (cal[:, None] ** 2 if weighting.calibration else np.zeros((2, 1))))  # (2, K)
    prior = np.concatenate(
        [np.full(3, np.radians(weighting.rotation_sigma_deg)), np.full(3, weighting.translation_sigma_mm)]
    )
    X0 = triangulate_dlt(Ps[0], Ps[1], x[0], x[1])
    F0 = batch_rigid_fit(model, X0[None, :m])[0]
    start = np.concatenate([np.zeros(6), Rotation.from_matrix(F0[:3, :3]).as_rotvec(), F0[:3, 3], X0[m:].ravel()])

    def projected(p: Array) -> Array:
        """(2, K, 2) the picks' predictions for parameters p (view 2's correction, wrist, points)."""
        R2, Rw = Rotation.from_rotvec(p[:3]).as_matrix(), Rotation.from_rotvec(p[6:9]).as_matrix()
        world = np.vstack([model @ Rw.T + p[9:12], p[12:].reshape(2, 3)])
        out = []
        for P, W in ((Ps[0], world), (Ps[1], world @ R2.T + p[3:6])):
            h = np.hstack([W, np.ones((k, 1))]) @ P.T
            out.append(h[:, :2] / h[:, 2:])
        return np.stack(out)

    def residuals(p: Array) -> Array:
        return np.concatenate([(w[..., None] * (projected(p) - x)).ravel(), p[:6] / prior])

    step = 1e-6 * np.maximum(1.0, np.abs(start))
    J = np.stack([(residuals(start + dp) - residuals(start - dp)) / (2 * h) for dp, h in zip(np.diag(step), step)], 1)
    # Gauss-Newton: the change of the parameters for a change of the picks, (P, 2K*2)
    normal = J.T @ J
    gain = np.linalg.solve(normal, J[: 4 * k].T * np.repeat(w.ravel(), 2)[None])
    solution = start - np.linalg.solve(normal, J.T @ residuals(start))
    misfit = np.linalg.norm(projected(solution) - x, axis=2)  # (2, K) px from where the registration puts them
    independent = np.sqrt(snap**2 + misfit**2)
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=(samples, 2, k, 2)) * independent[None, :, :, None]
    for v in range(2):  # the calibration's misfit, smooth across the image
        d2 = np.sum((x[v][:, None] - x[v][None]) ** 2, axis=-1)
        C = cal[v] ** 2 * np.exp(-0.5 * d2 / CALIBRATION_CORRELATION_PX**2) + 1e-12 * np.eye(k)
        noise[:, v] += np.einsum("ij,sjc->sic", np.linalg.cholesky(C), rng.normal(size=(samples, k, 2)))
    p = solution + noise.reshape(samples, -1) @ gain.T  # (S, P)
    F = np.zeros((samples + 1, 4, 4))
    F[:, :3, :3] = Rotation.from_rotvec(np.vstack([solution[6:9], p[:, 6:9]])).as_matrix()
    F[:, :3, 3], F[:, 3, 3] = np.vstack([solution[9:12], p[:, 9:12]]), 1.0
    # the arm is set in the nominal wrist frame: the sample's line moves by F0 F_s^-1
    A = np.einsum("ij,sjk->sik", F[0], np.linalg.inv(F[1:]))
    moved = lambda q: np.einsum("sij,sj->si", A[:, :3, :3], q) + A[:, :3, 3]
    origin, ahead = moved(p[:, 12:15]), moved(p[:, 15:18])
    direction = (ahead - origin) / np.linalg.norm(ahead - origin, axis=1, keepdims=True)
    miss_target = line_point_distance(origin, direction, solution[15:18])
    miss_entry = line_point_distance(origin, direction, solution[12:15])
    spread = PickMissSpread(
        float(np.median(miss_entry)),
        float(np.percentile(miss_entry, 95)),
        float(np.median(miss_target)),
        float(np.percentile(miss_target, 95)),
    )
    return spread, independent


def predicted_pick_miss(
    views: Mapping[str, ViewCalibration],
    picks: Mapping,
    marker_ids: tuple[str, ...],
    marker_model_mm: npt.ArrayLike,
    readout: ReadoutSpread,
    target_radius_mm: object = None,
    registration: str = "refined-fixed",
) -> PredictedMiss:
    """The predicted miss of a plan's picks, with the read-out's spread, against the target's radius.

    Args:
        views: the two calibrated views, in order.
        picks: view name -> the refined picks (``workflow.plan.Picks``: ``wrist_markers`` id ->
            (2,), ``entry``, ``target`` (2,) raw px, ``snaps`` name -> an object with ``feature``).
        marker_ids: the markers' names in ``marker_model_mm``'s order.
        marker_model_mm: (M, 3) their centres in the wrist frame, mm.
        readout: the read-out's own spread (``arm.readout_spread``).
        target_radius_mm: the target's radius, mm, as the case gives it (``case.json``'s optional
            ``target_radius_mm``); None: ``DEFAULT_TARGET_RADIUS_MM``.
        registration: the plan's wrist registration (a ``view_refinement.WEIGHTINGS`` name; the
            others, rigid fits, are approximated by the default's linearisation).

    Raises:
        PlannerError: a target radius that is not a positive number of millimetres.
    """
    radius = DEFAULT_TARGET_RADIUS_MM if target_radius_mm is None else target_radius_mm
    if isinstance(radius, bool) or not isinstance(radius, int | float) or not (0 < radius < 1e4):
        raise PlannerError(f"field 'target_radius_mm': must be a positive number of mm, got {target_radius_mm!r}")
    names = list(views)
    order = list(marker_ids) + ["entry", "target"]
    corrected, snap, calibration = [], [], []
    for n in names:
        p, view = picks[n], views[n]
        raw = np.array([p.wrist_markers[m] for m in marker_ids] + [p.entry, p.target], dtype=np.float64)
        corrected.append(view.distortion.to_corrected(raw))
        calibration.append(calibration_sigma_px(view))
        snaps = getattr(p, "snaps", {}) or {}
        feature = [snaps[name].feature if name in snaps else "none" for name in order]
        snap.append([SIGMA_PX.get(f, PICK_SIGMA_PX) for f in feature])
    weighting = WEIGHTINGS.get(registration, WEIGHTINGS["refined-fixed"])
    spread, independent = refined_miss_spread(
        views[names[0]].P,
        views[names[1]].P,
        corrected[0],
        corrected[1],
        np.array(snap),
        marker_model_mm,
        weighting,
        calibration,
    )
    sigma = {
        n: {name: float(np.hypot(independent[v, i], calibration[v])) for i, name in enumerate(order)}
        for v, n in enumerate(names)
    }
    total = float(np.hypot(spread.target_p95_mm, readout.target_p95_mm))
    return PredictedMiss(spread, total, float(radius), sigma)
