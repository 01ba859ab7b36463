"""The epipolar curves of the target images (``workflow.target_views``) against the simulator's truth.

Oracle: the true pixels of the entry and the target in both target images (the simulator's
``ground_truth``): the curve of the true point in one view should pass through the true point in
the other. The calibration-time curve misses it by the C-arm's re-positioning.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.arm.description import load_arm
from planner3d.errors import PlannerError
from planner3d.geometry.epipolar import point_line_distance
from planner3d.geometry.stereo import epipolar_line_of_pick
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.targeting.view_refinement import corrected_view
from planner3d.workflow.calibration_cache import cached_calibrate_case
from planner3d.workflow.case_plan import label_markers_of, marker_candidates_of
from planner3d.workflow.target_views import target_views

#: Bundled cases with small and large re-positioning (calibration-time curve 0.04 to 8.4 px off).
CASES = ("rep1-run1", "accuracy-5mm", "rep2-pos1", "rep2-pos5", "phantom2-calyx1", "porcine-kidney")


def curve_misses(v1, v2, truth1, truth2) -> list[float]:
    """Distances (corrected px) of the true entry and target in view 2 from the curves of the true ones in view 1."""
    out = []
    for k in ("entry_px", "target_px"):
        line = epipolar_line_of_pick(v1, v2, np.asarray(getattr(truth1, k)))
        out.append(
            abs(
                float(
                    point_line_distance(line[None], v2.distortion.to_corrected(np.asarray(getattr(truth2, k))[None]))[0]
                )
            )
        )
    return out


@pytest.fixture(scope="module")
def misses():
    arm = load_arm()
    before, after = {}, {}
    for name in CASES:
        case = load_case(assets_dir() / "cases" / name)
        views = cached_calibrate_case(case).views
        (n1, v1), (n2, v2) = views.items()
        markers = case.load_wrist_markers()
        images = {n: case.load_image(n, "target") for n in views}
        labelled = label_markers_of(
            case, views, images, {n: marker_candidates_of(case, images[n], markers) for n in views}, markers
        )
        moved = target_views(views, labelled.pixels, markers, case.joint_angles_deg, arm)
        assert moved.moved_view == n2 and moved.views[n1] is v1
        truth = case.ground_truth.views
        before[name] = curve_misses(v1, v2, truth[n1], truth[n2])
        after[name] = curve_misses(v1, moved.views[n2], truth[n1], truth[n2])
    return before, after


def test_the_target_views_curves_pass_through_the_true_corresponding_points(misses):
    before, after = misses
    b, a = np.concatenate(list(before.values())), np.concatenate(list(after.values()))
    assert np.median(a) < 0.5 * np.median(b), (before, after)
    assert a.max() < 1.5, after  # the calibration-time curves miss by up to 8.4 px on these cases
    for name in CASES:
        if min(before[name]) > 3.0:  # a large re-positioning: undone to a fraction of the confirm threshold
            assert max(after[name]) < 1.0, (name, before[name], after[name])


def test_a_zero_correction_leaves_the_view_and_missing_markers_are_named():
    case = load_case(assets_dir() / "cases" / "rep1-run1")
    views = cached_calibrate_case(case).views
    (n1, v1), (n2, v2) = views.items()
    np.testing.assert_allclose(corrected_view(v2, np.zeros(6)).P, v2.P, atol=1e-15)
    with pytest.raises(PlannerError, match="M3 in"):
        target_views(
            views,
            {n1: {"M1": (1, 1), "M2": (2, 2), "M4": (3, 3)}, n2: {}},
            case.load_wrist_markers(),
            case.joint_angles_deg,
            load_arm(),
        )
