"""The viewer's server without a browser: the live arm through the session's lock, verification, auto-label.

Oracles: the simulator's ground truth (the arm's true angles and base pose) and the arm's forward
kinematics, not the viewer's own numbers. The browser itself is driven in ``test_browser``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from planner3d.arm.kinematics import forward_kinematics, gyro_centre, needle_direction
from planner3d.io.case import load_case
from planner3d.viewer.app import PlannerViewer


@pytest.fixture(scope="module")
def viewer(case_folder, tmp_path_factory):
    v = PlannerViewer(load_case(case_folder), port=8620, history_path=tmp_path_factory.mktemp("db") / "r.sqlite")
    v.session.calibrate()
    v.session.proceed()
    yield v
    v.stop()


def point_line_distance(point, origin, direction):
    d = direction / np.linalg.norm(direction)
    offset = point - origin
    return float(np.linalg.norm(offset - (offset @ d) * d))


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
    viewer.session.capture_imaging_angles()
    np.testing.assert_allclose(viewer.session.theta_imaging, target, atol=viewer.session.live_step_deg.max())
    assert viewer.session.live_reading.is_live and viewer.session.why_not("capture") is None


@pytest.fixture(scope="module")
def verify_viewer(case_folder, tmp_path_factory):
    """rep1-run2 (all eight marker blobs detected) with a verify pair that is its target pair itself
    (the arm not moved since imaging): the needle 'as set' is then the arm's needle at imaging,
    which the ground truth knows (true angles, true base)."""
    from dataclasses import replace

    from planner3d.io.case import case_files, write_case
    from planner3d.workflow.verify import VerifyBlock

    case = load_case(case_folder.parent / "rep1-run2")
    block = VerifyBlock(
        {"0deg": "verify_0.png", "20deg": "verify_20.png"}, case.joint_angles_deg, dict(case.selections)
    )
    files = {
        **case_files(case),
        "verify_0.png": case.image_path("0deg", "target"),
        "verify_20.png": case.image_path("20deg", "target"),
    }
    tmp = tmp_path_factory.mktemp("verify")
    with_verify = write_case(replace(case, extra={**case.extra, "verify": block.to_json()}), tmp / "with-verify", files)
    v = PlannerViewer(with_verify, port=8635, history_path=tmp / "r.sqlite")
    v.session.calibrate()
    v.session.proceed()
    yield v
    v.stop()


def test_verification_round_draws_the_needle_as_set(verify_viewer):
    v = verify_viewer
    verification = v.session.verify()
    truth = v.session.case.ground_truth
    T_world_wrist = truth.T_world_base @ forward_kinematics(v.session.arm, truth.joint_angles_deg)
    true_origin, true_direction = gyro_centre(T_world_wrist), needle_direction(T_world_wrist)
    # Four markers a few cm apart, imaged after the C-arm was re-positioned: about a degree.
    assert np.degrees(np.arccos(np.clip(verification.line.direction @ true_direction, -1, 1))) < 2.0
    assert point_line_distance(verification.line.origin_mm, true_origin, true_direction) < 1.5
    assert v.server.scene.get_handle_by_name("/verify/needle_as_set") is not None


def test_wrist_markers_are_auto_labelled_at_their_true_pixels(verify_viewer):
    v = verify_viewer
    s = v.session
    for m in s.markers.ids:
        s.remove(m)
    assert all(s.picks.get(n, m) is None for n in s.names for m in s.markers.ids)
    s.label_markers()
    for n in s.names:
        got = np.array([s.picks.get(n, m).point_px for m in s.markers.ids])
        # Blob centres vs the projected sphere centres (a cone beam images a sphere's centre off its blob's).
        assert np.all(np.linalg.norm(got - s.case.ground_truth.views[n].marker_centres_px, axis=1) < 2.0)
