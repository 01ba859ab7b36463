"""The picks' uncertainty carried into a predicted miss (targeting.pick_uncertainty), checked against
an independent Kabsch (scipy) and against the misses the planner itself makes from noisy picks on a
bundled simulated case (the simulator's ground truth: true pixels, the arm's true base)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner3d.arm.description import load_arm
from planner3d.errors import PlannerError
from planner3d.geometry.markers import MARKER_IDS, wrist_marker_centres
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.targeting.miss import set_needle_line
from planner3d.targeting.pick_uncertainty import (
    DEFAULT_TARGET_RADIUS_MM,
    batch_rigid_fit,
    predicted_pick_miss,
    refined_miss_spread,
)
from planner3d.targeting.view_refinement import WEIGHTINGS
from planner3d.workflow.plan import Picks, plan_from_picks
from planner3d.workflow.score import line_separation_at, true_selections

CASE = assets_dir() / "cases" / "rep1-run1"


def test_batch_rigid_fit_agrees_with_scipys_kabsch():
    rng = np.random.default_rng(1)
    source = rng.normal(size=(4, 3)) * 20
    R = Rotation.random(5, random_state=2)
    t = rng.normal(size=(5, 3)) * 100
    target = np.stack([r.apply(source) + tt for r, tt in zip(R, t)]) + rng.normal(size=(5, 4, 3)) * 0.1
    T = batch_rigid_fit(source, target)
    for s in range(5):
        c_s, c_t = source.mean(0), target[s].mean(0)
        oracle, _ = Rotation.align_vectors(target[s] - c_t, source - c_s)
        np.testing.assert_allclose(T[s, :3, :3], oracle.as_matrix(), atol=1e-9)
        np.testing.assert_allclose(T[s, :3, 3], c_t - oracle.apply(c_s), atol=1e-8)


def test_predicted_spread_matches_the_misses_of_plans_from_noisy_picks(bundled_calibration):
    """Picks at the true pixels plus 1.5 px of noise (every marker, entry and target, both views):
    the planner's own plans (default registration, exact IK angles, the arm set on its true base)
    pass the true target at distances from the true-pixel plan's line whose median and 95th
    percentile the prediction matches."""
    case = load_case(CASE)
    calibration = bundled_calibration(case)
    views, truth = calibration.views, case.ground_truth
    arm, markers = load_arm(case.arm_path()), case.load_wrist_markers()
    selections = true_selections(case)

    def plan(sel):
        picks = {
            n: Picks(
                {m: np.array(sel[n].wrist_markers[m]) for m in markers.ids},
                np.array(sel[n].entry),
                np.array(sel[n].target),
            )
            for n in views
        }
        p = plan_from_picks(
            views,
            picks,
            markers,
            np.asarray(case.joint_angles_deg),
            case.gyro_offset_mm,
            np.asarray(case.joint_step_deg),
            arm,
        )
        return set_needle_line(arm, truth.T_world_base, p.joint_angles_deg)

    sigma = 1.5
    reference = plan(selections)
    rng = np.random.default_rng(5)
    observed = []
    for _ in range(60):
        jitter = lambda xy: tuple(np.asarray(xy) + rng.normal(0.0, sigma, 2))
        noisy = {
            n: replace(
                s,
                wrist_markers={m: jitter(p) for m, p in s.wrist_markers.items()},
                entry=jitter(s.entry),
                target=jitter(s.target),
            )
            for n, s in selections.items()
        }
        observed.append(line_separation_at(plan(noisy), reference, truth.target_world_mm))
    names = list(views)
    corrected = [
        views[n].distortion.to_corrected(
            np.array([selections[n].wrist_markers[m] for m in MARKER_IDS] + [selections[n].entry, selections[n].target])
        )
        for n in names
    ]
    predicted, used = refined_miss_spread(
        views[names[0]].P,
        views[names[1]].P,
        corrected[0],
        corrected[1],
        np.full((2, 6), sigma),
        wrist_marker_centres(markers),
        WEIGHTINGS["refined-fixed"],
    )
    assert np.all(used >= sigma) and np.all(used < sigma + 0.5)  # the true pixels fit the registration
    median, p95 = np.median(observed), np.percentile(observed, 95)
    assert 0.75 < predicted.target_median_mm / median < 1.33, (predicted, median)
    assert 0.7 < predicted.target_p95_mm / p95 < 1.5, (predicted, p95)
    # and the rigid model (no re-positioning estimated) would not have matched: the linearised
    # registration is what makes the prediction right (the rigid fit predicts about twice the miss)


def test_the_predicted_miss_grows_with_a_pick_off_its_curve_and_flags_past_the_target_radius(bundled_calibration):
    case = load_case(CASE)
    calibration = bundled_calibration(case)
    markers = case.load_wrist_markers()
    good = {
        n: Picks({m: np.array(s.wrist_markers[m]) for m in MARKER_IDS}, np.array(s.entry), np.array(s.target))
        for n, s in true_selections(case).items()
    }
    from planner3d.arm.readout_spread import ReadoutSpread

    readout = ReadoutSpread(0.5, 1.0, 0.7, 1.5)
    model = wrist_marker_centres(markers)
    nominal = predicted_pick_miss(calibration.views, good, MARKER_IDS, model, readout)
    assert nominal.target_radius_mm == DEFAULT_TARGET_RADIUS_MM and not nominal.exceeds_target and nominal.flag is None
    assert nominal.target_p95_mm >= max(nominal.picks.target_p95_mm, readout.target_p95_mm)
    off = dict(good)
    off["20deg"] = replace(good["20deg"], target=good["20deg"].target + [0.0, 8.0])  # across the epipolar curve
    worse = predicted_pick_miss(calibration.views, off, MARKER_IDS, model, readout)
    assert worse.sigma_px["20deg"]["target"] > 1.5 * nominal.sigma_px["20deg"]["target"]
    assert worse.picks.target_p95_mm > 1.1 * nominal.picks.target_p95_mm
    assert "target" in " ".join(worse.least_certain())
    tight = predicted_pick_miss(calibration.views, off, MARKER_IDS, model, readout, target_radius_mm=1.0)
    assert tight.exceeds_target and "exceeds the target's radius of 1.0 mm" in tight.flag
    for bad in (-1.0, "5", float("nan"), True):
        with pytest.raises(PlannerError, match="target_radius_mm"):
            predicted_pick_miss(calibration.views, good, MARKER_IDS, model, readout, target_radius_mm=bad)


def test_plan_json_carries_the_predicted_miss_and_a_small_target_flags_the_plan(tmp_path, bundled_calibration):
    from planner3d.io.case import case_files, write_case
    from planner3d.workflow.case_plan import plan_case

    case = load_case(CASE)
    calibration = bundled_calibration(case)
    data = plan_case(case, calibration).to_dict()
    assert {"joint_angles_deg", "reachable", "reasons", "insertion_depth_mm"} <= set(data)  # the contract stays
    predicted = data["predicted_miss"]
    assert predicted["target_radius_mm"] == DEFAULT_TARGET_RADIUS_MM and not predicted["exceeds_target_radius"]
    assert set(predicted["pick_sigma_px"]) == {"0deg", "20deg"}
    small = write_case(
        replace(case, extra={**case.extra, "target_radius_mm": 0.5}, folder=None), tmp_path / "c", case_files(case)
    )
    plan = plan_case(small, calibration)
    assert plan.predicted_miss.exceeds_target and any("exceeds the target's radius of 0.5 mm" in f for f in plan.flags)
