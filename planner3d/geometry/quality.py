"""The thesis's calibration quality report and acceptance rule (Section 6.1.4, Appendix D).

Measures, exactly the thesis's: ground-truth error (mm) of the calibration spheres triangulated
from both views against the object file ("StereoCalError" 1); back-projection error of each view
(px): object-file points through P against the distortion-corrected detected centres (2, 3); and
triangulation errors (px): the triangulated points back-projected into each view, and both views
pooled ("TriangulationError"). Each as min / mean / max / std. Rejected when the ground-truth std
exceeds 2.5 mm, or any back-projection or triangulation std exceeds 2 px (thresholds configurable).

Beyond the thesis: given each sphere's error measured while it was held out of the fit
(``geometry.plausibility.held_out_errors_mm``), the ground-truth error reported and judged is that
one (an over-fitted camera reproduces its own fitted spheres perfectly); the in-fit error is kept
beside it. Likewise, given each view's held-out residuals (``ViewCalibration.held_out_residuals_px``,
leave-one-out in closed form), the back-projection error reported and judged is each sphere's
with it held out of its view's fit: with the local residual spline the in-fit figure is ~0.01 px
and says nothing about the calibration between the spheres.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import numpy.typing as npt

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import project
from planner3d.geometry.checks import check_points, check_same_count
from planner3d.geometry.triangulation import reprojection_errors, triangulator

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Stats:
    """min / mean / max / std (population std, as numpy) of a set of errors."""

    min: float
    mean: float
    max: float
    std: float

    @staticmethod
    def of(values: npt.ArrayLike) -> Stats:
        v = np.asarray(values, dtype=np.float64)
        return Stats(float(v.min()), float(v.mean()), float(v.max()), float(v.std()))


@dataclass(frozen=True)
class AcceptanceThresholds:
    """The thesis's acceptance rule (Section 6.1.4); every limit is on a standard deviation."""

    ground_truth_std_mm: float = 2.5
    backprojection_std_px: float = 2.0
    triangulation_std_px: float = 2.0


@dataclass(frozen=True)
class QualityReport:
    """The thesis's error report for a calibrated view pair.

    Attributes:
        ground_truth_mm: triangulated spheres vs the object file, mm.
        backprojection_px: per view name, object points through P vs corrected detections, px.
        triangulation_px: per view name and ``"combined"``, triangulated points back-projected, px.
        accepted: the acceptance rule's verdict.  reasons: every limit exceeded, spelled out.
        ground_truth_errors_mm: shape (N,), per sphere (for colouring in the viewer).
        triangulated_mm: shape (N, 3), the spheres triangulated from both views, world mm.
        ground_truth_in_fit_mm: the thesis's ground-truth error on the fitted spheres, when
            ``ground_truth_mm`` is the held-out one (else None).
        ground_truth_method: how ``ground_truth_mm`` was measured.
        backprojection_in_fit_px: per view, the thesis's in-fit back-projection error, when
            ``backprojection_px`` is the held-out one (else None).
        backprojection_method: how ``backprojection_px`` was measured.
    """

    ground_truth_mm: Stats
    backprojection_px: dict[str, Stats]
    triangulation_px: dict[str, Stats]
    accepted: bool
    reasons: tuple[str, ...]
    ground_truth_errors_mm: Array = field(repr=False, compare=False)
    triangulated_mm: Array = field(repr=False, compare=False, default=None)
    ground_truth_in_fit_mm: Stats | None = None
    ground_truth_method: str = "in fit"
    backprojection_in_fit_px: dict[str, Stats] | None = None
    backprojection_method: str = "in fit"

    def to_dict(self) -> dict:
        """The JSON form of ``planner3d calibrate --json`` (the spec's field names)."""
        in_fit = (
            {}
            if self.ground_truth_in_fit_mm is None
            else {"ground_truth_in_fit_mm": asdict(self.ground_truth_in_fit_mm)}
        )
        return {
            "accepted": self.accepted,
            "reasons": list(self.reasons),
            "ground_truth_mm": asdict(self.ground_truth_mm),
            "ground_truth_method": self.ground_truth_method,
            **in_fit,
            "backprojection_px": {k: asdict(v) for k, v in self.backprojection_px.items()},
            "backprojection_method": self.backprojection_method,
            **(
                {}
                if self.backprojection_in_fit_px is None
                else {"backprojection_in_fit_px": {k: asdict(v) for k, v in self.backprojection_in_fit_px.items()}}
            ),
            "triangulation_px": {k: asdict(v) for k, v in self.triangulation_px.items()},
        }


def quality_report(
    X_world: npt.ArrayLike,
    detections_raw: dict[str, npt.ArrayLike],
    views: dict[str, ViewCalibration],
    thresholds: AcceptanceThresholds = AcceptanceThresholds(),
    method: str = "optimal",
    held_out_errors_mm: npt.ArrayLike | None = None,
    held_out_backprojection_px: dict[str, npt.ArrayLike] | None = None,
) -> QualityReport:
    """The thesis's report for two calibrated views (Section 6.1.4).

    Args:
        X_world: shape (N, 3), the object file's centres of the spheres found in both views, mm.
        detections_raw: view name -> shape (N, 2), detected centres in the raw image, same order.
        views: view name -> its calibration (exactly two views, same names, in order).
        thresholds: the acceptance limits.
        method: ``"optimal"`` (ours) or ``"dlt"`` (the thesis's TriangulateDLT).
        held_out_errors_mm: shape (N,), each sphere's ground-truth error while held out of the
            fit (``plausibility.held_out_errors_mm``): then reported and judged in place of the
            in-fit one.
        held_out_backprojection_px: view name -> shape (N,), each sphere's back-projection error
            (corrected px) with it held out of that view's fit (``held_out_backprojection``): then
            reported and judged in place of the in-fit one.
    """
    X_world = check_points(X_world, 3, "X_world")
    names = list(views)
    corrected = {}
    for name in names:
        raw = check_points(detections_raw[name], 2, f"detections of view {name}")
        check_same_count(X_world, raw, "X_world", f"detections of view {name}")
        corrected[name] = views[name].distortion.to_corrected(raw)
    (n1, n2), (P1, P2) = names, (views[names[0]].P, views[names[1]].P)
    solve = triangulator(method)
    X_tri = solve(P1, P2, corrected[n1], corrected[n2])
    ground_truth = np.linalg.norm(X_tri - X_world, axis=1)
    back = {name: Stats.of(np.linalg.norm(project(views[name].P, X_world) - corrected[name], axis=1)) for name in names}
    e1, e2 = reprojection_errors(P1, P2, corrected[n1], corrected[n2], X_tri)
    tri = {n1: Stats.of(e1), n2: Stats.of(e2), "combined": Stats.of(np.concatenate([e1, e2]))}
    in_fit, label = None, "in fit"
    if held_out_errors_mm is not None:
        in_fit, label = Stats.of(ground_truth), "held out"
        ground_truth = np.asarray(held_out_errors_mm, dtype=np.float64).reshape(-1)
        check_same_count(X_world, ground_truth, "X_world", "held_out_errors_mm")
    back_in_fit, back_label = None, "in fit"
    if held_out_backprojection_px is not None:
        back_in_fit, back_label = back, "held out (leave-one-out, closed form)"
        back = {}
        for name in names:
            errors = np.asarray(held_out_backprojection_px[name], dtype=np.float64).reshape(-1)
            check_same_count(X_world, errors, "X_world", f"held-out back-projection errors of view {name}")
            back[name] = Stats.of(errors)
    reasons = acceptance_reasons(Stats.of(ground_truth), back, tri, thresholds)
    return QualityReport(
        Stats.of(ground_truth),
        back,
        tri,
        not reasons,
        reasons,
        ground_truth,
        X_tri,
        in_fit,
        label,
        back_in_fit,
        back_label,
    )


def held_out_backprojection(view: ViewCalibration, detections_raw: npt.ArrayLike, rows: npt.ArrayLike) -> Array | None:
    """(N,) back-projection errors (corrected px) of detections (N, 2) with each held out of the view's fit.

    Args:
        view: the view's calibration, with ``held_out_residuals_px`` of its fitted spheres.
        detections_raw: shape (N, 2), raw centres of the reported spheres.
        rows: shape (N,), each reported sphere's row among the view's fitted spheres.

    Returns:
        |corrected(x + e_i) - corrected(x)| with e_i the held-out raw residual, or None when the
        view has no held-out residuals (pre-calibrated).
    """
    if view.held_out_residuals_px is None:
        return None
    raw = check_points(detections_raw, 2, "detections_raw")
    predicted = raw + np.asarray(view.held_out_residuals_px)[np.asarray(rows)]
    return np.linalg.norm(view.distortion.to_corrected(predicted) - view.distortion.to_corrected(raw), axis=1)


def acceptance_reasons(
    ground_truth: Stats, back: dict[str, Stats], tri: dict[str, Stats], limits: AcceptanceThresholds
) -> tuple[str, ...]:
    """Every limit of the thesis's rule that the report exceeds, as a sentence each."""
    reasons = []
    if ground_truth.std > limits.ground_truth_std_mm:
        reasons.append(f"ground-truth error std {ground_truth.std:.2f} mm exceeds {limits.ground_truth_std_mm:g} mm")
    for name, stats in back.items():
        if stats.std > limits.backprojection_std_px:
            reasons.append(
                f"back-projection error std of view {name} {stats.std:.2f} px exceeds "
                f"{limits.backprojection_std_px:g} px"
            )
    for name, stats in tri.items():
        if stats.std > limits.triangulation_std_px:
            label = "both views combined" if name == "combined" else f"view {name}"
            reasons.append(
                f"triangulation error std of {label} {stats.std:.2f} px exceeds {limits.triangulation_std_px:g} px"
            )
    return tuple(reasons)
