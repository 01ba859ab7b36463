"""The two views as the target images were taken, from the wrist markers alone (beyond the thesis).

Between the calibration images and the target images the C-arm is moved away and back to each
pose, only as well as its analogue scales allow (thesis 7.4.1). The plan undoes this with the
refined registration (``targeting.view_refinement``: view 2's small rigid correction estimated
with the wrist pose, from the markers, the entry and the target). The picking workspace needs
the correction earlier: the epipolar curve it draws for the entry and the target, and the curve
snap, must be those of the images the surgeon picks in, not of the calibration images. On the
bundled cases (auto-labelled markers) the calibration-time curve passes pixels from the true
corresponding point, the curve of the corrected views much closer (tests/workflow/test_target_views.py
bounds both). So once the four markers are picked in both images, the correction is estimated
from them alone, with the plan's weighting, and the second view moved by it.

Four markers a few centimetres apart determine the correction only roughly: where the
re-positioning is small it can make the curve a little worse (on a few bundled cases, among them
rep1-run1, the viewer's default case). A significance gate on the markers' epipolar residuals
would not help (rep1-run1's markers lie well off their curves under the calibrated views, so the
gate would let the correction through). The plan itself re-estimates the correction with the
entry and the target too.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.markers import MARKER_IDS, MarkerSet, wrist_marker_centres
from planner3d.geometry.stereo import triangulate_raw
from planner3d.targeting.plausibility import resolve_labelling
from planner3d.targeting.view_refinement import WEIGHTINGS, corrected_view, refine_target_views
from planner3d.workflow.plan import DEFAULT_REGISTRATION

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TargetViews:
    """The calibrated views moved to where the target images were taken.

    Attributes:
        views: view name -> calibration; the first view as calibrated (the world frame is its
            calibration's), the second moved by the correction.
        moved_view: the second view's name.
        rotation_deg, translation_mm: the size of its correction.
        marker_rms_px: the markers' reprojection RMS after the fit, px.
    """

    views: dict[str, ViewCalibration]
    moved_view: str
    rotation_deg: float
    translation_mm: float
    marker_rms_px: float

    def describe(self) -> str:
        """One line for the user."""
        return (
            f"corrected for the C-arm's re-positioning seen at the wrist markers "
            f"(view {self.moved_view}: {self.rotation_deg:.2f}°, {self.translation_mm:.1f} mm)"
        )


def target_views(
    views: Mapping[str, ViewCalibration],
    marker_px: Mapping[str, Mapping[str, npt.ArrayLike]],
    markers: MarkerSet,
    theta_imaging_deg: npt.ArrayLike,
    arm: ArmDescription,
    weighting: str = DEFAULT_REGISTRATION,
) -> TargetViews:
    """View 2's re-positioning from the four wrist markers picked in both target images (module docstring).

    Args:
        views: the two calibrated views (the plan's order: the first stays as calibrated).
        marker_px: view name -> marker id -> (2,) raw px, every marker of ``MARKER_IDS`` in both views.
        markers: the marker file.
        theta_imaging_deg: (5,) the imaging-time angles (they tell near-symmetric labellings apart, as in the plan).
        arm: the arm description.
        weighting: a name of ``targeting.view_refinement.WEIGHTINGS`` (default: the plan's).

    Raises:
        PlannerError: a view or a marker missing, or an unknown weighting.
    """
    if len(views) != 2:
        raise PlannerError(f"two calibrated views are needed, got {list(views)}")
    if weighting not in WEIGHTINGS:
        raise PlannerError(f"unknown weighting {weighting!r} (expected one of {', '.join(WEIGHTINGS)})")
    (n1, v1), (n2, v2) = views.items()
    missing = [f"{m} in {n}" for n in (n1, n2) for m in MARKER_IDS if m not in marker_px.get(n, {})]
    if missing:
        raise PlannerError(f"the target views need the four wrist markers in both images: missing {', '.join(missing)}")
    x1, x2 = (np.array([marker_px[n][m] for m in MARKER_IDS], dtype=np.float64) for n in (n1, n2))
    model = wrist_marker_centres(markers)
    X = triangulate_raw(v1, v2, x1, x2)
    order, _, _ = resolve_labelling(model, X, theta_imaging_deg, arm, MARKER_IDS)
    x1, x2, X = x1[list(order)], x2[list(order)], X[list(order)]
    none = np.zeros((0, 2))
    refined = refine_target_views(v1, v2, model, x1, x2, none, none, np.zeros((0, 3)), X, weighting)
    c = refined.correction
    return TargetViews(
        {n1: v1, n2: corrected_view(v2, c)},
        n2,
        float(np.degrees(np.linalg.norm(c[:3]))),
        float(np.linalg.norm(c[3:])),
        refined.marker_rms_px,
    )
