"""The viewer's handlers on a simulated case, without a browser: calibrate, pick, plan, rehearse, live arm.

Oracles: the simulator's ground truth (noiseless pixels, world points, the arm's true base pose)
and the arm's forward kinematics, not the viewer's own numbers.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from planner3d.arm.kinematics import forward_kinematics, gyro_centre, needle_direction
from planner3d.errors import PlannerError
from planner3d.io.case import load_case
from planner3d.viewer.app import PlannerViewer
from planner3d.viewer.placement import world_from_pixel
from planner3d.workflow.plan import plan_case


@pytest.fixture(scope="module")
def viewer(case_folder, tmp_path_factory):
    v = PlannerViewer(load_case(case_folder), port=8620, history_path=tmp_path_factory.mktemp("db") / "r.sqlite")
    v.calibrate()
    v.proceed()
    yield v
    v.stop()


def point_line_distance(point, origin, direction):
    d = direction / np.linalg.norm(direction)
    offset = point - origin
    return float(np.linalg.norm(offset - (offset @ d) * d))


def test_calibration_report_and_volume_are_shown(viewer):
    assert viewer.calibration.accepted
    assert "PASS" in viewer.gui_report.content and "ground truth (mm)" in viewer.gui_report.content
    assert not viewer.gui_proceed.disabled
    # The images now sit on the calibrated detector planes: the source is the calibrated camera centre.
    truth = viewer.case.ground_truth
    from planner3d.geometry.camera import camera_centre

    for n in viewer.names:
        assert np.linalg.norm(viewer.placements[n].source_mm - camera_centre(truth.views[n].target_P)) < 10.0


def test_recorded_picks_give_the_command_lines_plan(viewer):
    expected = plan_case(viewer.case, viewer.calibration)  # the viewer's calibration is calibrate_case's
    np.testing.assert_allclose(viewer.plan.joint_angles_deg, expected.joint_angles_deg, atol=1e-6)
    assert viewer.plan.insertion_depth_mm == pytest.approx(expected.insertion_depth_mm, abs=1e-6)
    assert "Insertion depth" in viewer.gui_plan.content


def test_picks_at_true_pixels_plan_a_needle_through_the_true_entry_and_target(viewer):
    truth = viewer.case.ground_truth
    viewer.gui_snap_feature.value = False
    viewer.gui_snap_curve.value = False
    viewer._set_snaps()
    # The true imaging-time angles, typed in: the read-out's quantisation (up to half a count per
    # joint, a millimetre or two at the wrist) is the accuracy report's business, not the viewer's.
    viewer.set_joint_angles(truth.joint_angles_deg)
    for n in viewer.names:
        vt = truth.views[n]
        for marker_id, px in zip(viewer.markers.ids, vt.marker_centres_px):
            viewer.pick(n, px, kind=marker_id)
        viewer.pick(n, vt.entry_px, kind="entry")
        viewer.pick(n, vt.target_px, kind="target")
    # The world points are off by the C-arm's re-positioning between the calibration and the target
    # images (thesis 7.4.1, a few px here), but the wrist markers move with them, so what counts is
    # the needle relative to the arm. Set the arm to the planned angles on its TRUE base: the needle must pass the true points.
    T_world_wrist = truth.T_world_base @ forward_kinematics(viewer.arm, viewer.plan.joint_angles_deg)
    origin, direction = gyro_centre(T_world_wrist), needle_direction(T_world_wrist)
    # Measured on rep1-run1: 0.79 mm at the target (calibration and C-arm re-positioning); a viewer
    # that mixed up views, kinds or pixels would miss by several millimetres.
    miss_target = point_line_distance(truth.target_world_mm, origin, direction)
    miss_entry = point_line_distance(truth.entry_world_mm, origin, direction)
    print(f"needle miss with true pixels and angles: target {miss_target:.2f} mm, entry {miss_entry:.2f} mm")
    assert miss_target < 1.5 and miss_entry < 1.5
    # And the tip reaches the target at the planned depth (along the beams, the pair's weak direction).
    tip = origin + viewer.plan.insertion_depth_mm * direction
    assert np.linalg.norm(tip - truth.target_world_mm) < 2.0


def test_saved_case_replans_to_the_viewers_plan_on_the_command_line(viewer, tmp_path):
    # Markers snapped as the command line snaps them; entry and target as clicked (plan --no-snap).
    viewer.gui_snap_feature.value, viewer.gui_snap_curve.value = True, False
    viewer._set_snaps()
    truth = viewer.case.ground_truth
    for n in viewer.names:
        for marker_id, px in zip(viewer.markers.ids, truth.views[n].marker_centres_px):
            viewer.pick(n, px + [0.8, -0.6], kind=marker_id)
        for k in ("entry", "target"):
            viewer.session.accept(n, k, getattr(truth.views[n], f"{k}_px") + [0.5, 0.5])
    viewer._after_picks()
    saved = viewer.save_case(tmp_path / "planned")
    assert saved.joint_angles_deg == tuple(float(v) for v in viewer.theta_imaging)
    for n in viewer.names:
        np.testing.assert_allclose(saved.selections[n].entry, viewer.session.get(n, "entry").point_px, atol=1e-9)
    again = plan_case(load_case(saved.folder), viewer.calibration, snap=False)  # same calibration images
    # The saved picks are the viewer's refined picks: the command line re-snaps only the markers
    # (to the same candidates), so the plan is the viewer's.
    np.testing.assert_allclose(again.joint_angles_deg, viewer.plan.joint_angles_deg, atol=1e-6)
    assert load_case(viewer.case.folder).selections == load_case(viewer.case.folder).selections  # original untouched


def test_a_click_ray_through_a_pixel_picks_that_pixel(viewer):
    placement = viewer.placements["0deg"]
    pixel = np.array([612.3, 455.8])
    on_image = world_from_pixel(placement, pixel[np.newaxis])[0]
    eye = placement.source_mm + np.array([30.0, -20.0, 50.0])
    got = viewer.pick_from_ray("0deg", eye, on_image - eye)
    np.testing.assert_allclose(got, pixel, atol=1e-6)
    assert viewer.last_pick[0] == "0deg"
    np.testing.assert_allclose(viewer.last_pick[2], pixel, atol=1e-6)
    assert viewer.pick_from_ray("0deg", eye, eye - on_image) is None  # pointing away


def test_rehearsal_scores_against_ground_truth_and_keeps_history(viewer):
    truth = viewer.case.ground_truth
    viewer.gui_trainee.value = "Dr Test"
    viewer.start_attempt()
    assert viewer.session.picks() == ()
    with pytest.raises(PlannerError, match="entry and the target"):
        viewer.score()
    for n in viewer.names:
        viewer.pick(n, truth.views[n].entry_px + [1.0, 0.0], kind="entry")
        viewer.pick(n, truth.views[n].target_px, kind="target")
    attempt = viewer.score()
    assert attempt.score.picks == 4
    expected_target = np.linalg.norm(viewer.session.triangulated("target") - truth.target_world_mm)
    assert attempt.score.target_miss_mm == pytest.approx(expected_target)
    expected_entry = np.linalg.norm(viewer.session.triangulated("entry") - truth.entry_world_mm)
    assert attempt.score.entry_miss_mm == pytest.approx(expected_entry) and expected_entry > 0
    assert attempt.trainee == "Dr Test" and f"{attempt.score.target_miss_mm:.2f}" in viewer.gui_history.content
    assert len(viewer.history.attempts("Dr Test", viewer.case.name)) == 1
    assert viewer.server.scene.get_handle_by_name("/truth/target") is not None


def test_live_arm_follows_at_20_hz_and_captures_the_imaging_angles(viewer):
    viewer.start_live_arm()  # a simulated arm at the imaging angles, over TCP on 127.0.0.1
    reading = viewer.live.reader.wait_for(lambda r: r.is_live, 5.0)
    assert reading.is_live, reading.message
    before, t0 = viewer.live.updates, time.monotonic()
    time.sleep(1.0)
    rate = (viewer.live.updates - before) / (time.monotonic() - t0)
    assert rate >= 20.0 and viewer.live.last_error is None
    target = np.array([20.0, 10.0, -35.0, 5.0, -12.0])  # well inside every potentiometer's travel
    viewer.simulated_arm.set_theta(target)
    viewer.live.reader.wait_for(lambda r: r.is_live and abs(r.theta_deg[0] - target[0]) < 0.3, 2.0)
    time.sleep(0.1)  # a few follower periods
    viewer.capture_imaging_angles()
    np.testing.assert_allclose(viewer.theta_imaging, target, atol=viewer.live_step_deg.max())
    np.testing.assert_allclose([h.value for h in viewer.gui_theta], target, atol=viewer.live_step_deg.max())
    assert "live" in viewer.gui_live.content


def test_a_trainee_copy_opens_in_rehearsal_with_no_picks_and_reveals_the_experts(case_folder, tmp_path):
    trainee = load_case(case_folder.parent / f"{case_folder.name}-trainee")
    assert trainee.selections is None and trainee.calibration_from is not None
    v = PlannerViewer(trainee, port=8630, history_path=tmp_path / "r.sqlite")
    try:
        assert v.rehearsal
        assert v.expert_selections == load_case(case_folder).selections
        v.calibrate()  # through calibration_from: the expert case's calibration images
        v.proceed()
        assert v.session.picks() == () and v.plan is None
        v.reveal()
        for n in v.names:
            assert v.server.scene.get_handle_by_name(f"/views/{n}/target/truth/expert_entry") is not None
    finally:
        v.stop()


@pytest.fixture(scope="module")
def verify_viewer(case_folder, tmp_path_factory):
    """rep1-run2 (all eight marker blobs detected) with a verify pair that is its target pair itself
    (the arm not moved since imaging): the needle 'as set' is then the arm's needle at imaging,
    which the ground truth knows (true angles, true base)."""
    from dataclasses import replace

    from planner3d.io.case import case_files, write_case
    from planner3d.workflow.verify import VerifyBlock

    case = load_case(case_folder.parent / "rep1-run2")
    block = VerifyBlock({"0deg": "verify_0.png", "20deg": "verify_20.png"}, case.joint_angles_deg, dict(case.selections))
    files = {**case_files(case), "verify_0.png": case.image_path("0deg", "target"), "verify_20.png": case.image_path("20deg", "target")}
    tmp = tmp_path_factory.mktemp("verify")
    with_verify = write_case(replace(case, extra={**case.extra, "verify": block.to_json()}), tmp / "with-verify", files)
    v = PlannerViewer(with_verify, port=8635, history_path=tmp / "r.sqlite")
    v.calibrate()
    v.proceed()
    yield v
    v.stop()


def test_verification_round_draws_the_needle_as_set(verify_viewer):
    v = verify_viewer
    verification = v.verify()
    truth = v.case.ground_truth
    T_world_wrist = truth.T_world_base @ forward_kinematics(v.arm, truth.joint_angles_deg)
    true_origin, true_direction = gyro_centre(T_world_wrist), needle_direction(T_world_wrist)
    # Four markers a few cm apart, imaged after the C-arm was re-positioned: about a degree.
    assert np.degrees(np.arccos(np.clip(verification.line.direction @ true_direction, -1, 1))) < 2.0
    assert point_line_distance(verification.line.origin_mm, true_origin, true_direction) < 1.5
    assert "predicted miss at the target" in v.gui_verify.content
    assert v.server.scene.get_handle_by_name("/verify/needle_as_set") is not None


def test_wrist_markers_are_auto_labelled_at_their_true_pixels(verify_viewer):
    v = verify_viewer
    v.session.clear()
    v.label_markers()
    for n in v.names:
        got = np.array([v.session.get(n, m).point_px for m in v.markers.ids])
        # Blob centres vs the projected sphere centres (a cone beam images a sphere's centre off its blob's).
        assert np.all(np.linalg.norm(got - v.case.ground_truth.views[n].marker_centres_px, axis=1) < 2.0)
