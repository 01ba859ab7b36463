"""The planning session (the viewer's controller) without a browser: calibrate, pick, plan, rehearse.

Oracles: the simulator's ground truth (pixels, world points, the arm's true base pose), the
command line's ``plan_case`` and the arm's forward kinematics, not the session's own numbers.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from planner3d.arm.kinematics import forward_kinematics, gyro_centre, needle_direction
from planner3d.errors import PlannerError
from planner3d.io.case import load_case
from planner3d.viewer.session import (
    ACTIONS,
    Change,
    PlanningSession,
    depth_checks,
    dial_angles_deg,
    parse_joint_angles,
)
from planner3d.workflow.case_plan import plan_case


@pytest.fixture(scope="module")
def session(case_folder, tmp_path_factory):
    s = PlanningSession(load_case(case_folder), history_path=tmp_path_factory.mktemp("db") / "r.sqlite")
    s.calibrate()
    s.proceed()
    return s


def point_line_distance(point, origin, direction):
    d = direction / np.linalg.norm(direction)
    offset = point - origin
    return float(np.linalg.norm(offset - (offset @ d) * d))


def test_before_calibrating_every_action_is_refused_with_a_reason_and_nothing_raises(case_folder, tmp_path):
    s = PlanningSession(load_case(case_folder), history_path=tmp_path / "r.sqlite")
    refused = {a.name: s.why_not(a, "entry") for a in ACTIONS}
    assert refused["calibrate"] is None
    assert all(refused[a.name] for a in ACTIONS if a.name != "calibrate"), refused
    # The buttons of the old viewer that raised AttributeError before Proceed: now a message.
    for action, call in (
        ("accept_suggestion", lambda: s.accept_suggestion("entry")),
        ("remove", lambda: s.remove("entry")),
        ("undo", s.undo),
        ("pick", lambda: s.pick("0deg", "entry", (10, 10))),
        ("score", s.score),
    ):
        assert s.run(action, call) is None
        assert s.errors[action]
    assert s.step() == 0 and "Calibrate" in s.next_instruction()


def test_recorded_picks_give_the_command_lines_plan(session):
    expected = plan_case(session.case, session.calibration)
    np.testing.assert_allclose(session.plan.joint_angles_deg, expected.joint_angles_deg, atol=1e-6)
    assert session.plan.insertion_depth_mm == pytest.approx(expected.insertion_depth_mm, abs=1e-6)
    np.testing.assert_allclose(dial_angles_deg(session.plan), expected.joint_angles_display)
    assert session.verdict().status == "reachable" and session.step() == 3
    assert "Set the arm" in session.next_instruction("entry")


def test_picks_at_true_pixels_plan_a_needle_through_the_true_points(session):
    s = session
    s.start_attempt()  # every pick cleared
    assert s.picks.picks() == () and s.plan is None
    truth = s.case.ground_truth
    s.set_snaps(curve=False, feature=False)
    s.set_joint_angles(truth.joint_angles_deg)
    for n in s.names:
        vt = truth.views[n]
        for marker_id, px in zip(s.markers.ids, vt.marker_centres_px):
            s.pick(n, marker_id, px)
        s.pick(n, "entry", vt.entry_px)
        s.pick(n, "target", vt.target_px)
    T_world_wrist = truth.T_world_base @ forward_kinematics(s.arm, s.plan.joint_angles_deg)
    origin, direction = gyro_centre(T_world_wrist), needle_direction(T_world_wrist)
    assert point_line_distance(truth.target_world_mm, origin, direction) < 1.5
    assert point_line_distance(truth.entry_world_mm, origin, direction) < 1.5
    s.set_snaps(curve=True, feature=True)


def test_a_pick_moved_far_by_the_curve_snap_asks_for_confirmation_and_the_plan_says_check_picks(session):
    truth = session.case.ground_truth
    view = session.names[1]
    session.set_snaps(curve=True, feature=True)
    session.pick(view, "entry", np.asarray(truth.views[view].entry_px) + [0.0, 40.0])
    assert (view, "entry") in session.unconfirmed
    why = session.unconfirmed[(view, "entry")]
    assert "moved" in why and "px" in why
    verdict = session.verdict()
    assert verdict.status == "check picks" and any("entry" in r for r in verdict.reasons)
    assert session.step() == 2 and "Check" in session.next_instruction("entry")
    session.keep_as_clicked(view, "entry")
    assert (view, "entry") not in session.unconfirmed
    np.testing.assert_allclose(
        session.picks.get(view, "entry").point_px, np.asarray(truth.views[view].entry_px) + [0.0, 40.0]
    )
    assert session.picks.get(view, "entry").source == "kept"
    # Far off the other pick's epipolar line: the planner's own flag keeps it at "check picks".
    assert session.verdict().status == "check picks" and any("epipolar" in r for r in session.verdict().reasons)
    session.undo()
    session.undo()
    assert session.verdict().status == "reachable", session.verdict()


def test_joint_angles_refuse_non_numbers_and_values_outside_the_arms_limits(session):
    before = session.theta_imaging.copy()
    limits = session.arm.joint_limits_deg
    with pytest.raises(PlannerError, match=r"θ5 = 400° is outside the arm's range"):
        session.set_joint_angles([*before[:4], "400"])
    with pytest.raises(PlannerError, match=r"θ2: 'abc' is not a number"):
        session.set_joint_angles([before[0], "abc", *before[2:]])
    np.testing.assert_array_equal(session.theta_imaging, before)
    np.testing.assert_allclose(parse_joint_angles(["1.5", " -2 ", 3, "4°", 0], limits), [1.5, -2, 3, 4, 0])
    with pytest.raises(PlannerError, match="not a finite number"):
        parse_joint_angles(["nan", 0, 0, 0, 0], limits)


def test_implausible_implied_depths_are_named():
    assert depth_checks(80.0, 150.0, 40.0) == ()
    (long,) = depth_checks(266.9, 150.0, 40.0)
    assert "266.9 mm is longer than the 150 mm needle" in long
    (short,) = depth_checks(12.0, 150.0, 40.0)
    assert "in front of the entry" in short


def test_correcting_one_marker_label_by_clicking_swaps_the_two_labels(session):
    view = session.names[0]
    m1, m2 = (np.array(session.picks.get(view, m).point_px) for m in ("M1", "M2"))
    session.pick(view, "M1", m2 + [0.7, -0.5])  # a click on M2's dot, with M1 selected
    np.testing.assert_allclose(session.picks.get(view, "M1").point_px, m2, atol=1e-9)
    np.testing.assert_allclose(session.picks.get(view, "M2").point_px, m1, atol=1e-9)
    session.pick(view, "M2", m2)  # and back
    np.testing.assert_allclose(session.picks.get(view, "M1").point_px, m1, atol=1e-9)


def test_concurrent_clicks_from_two_tabs_are_all_kept(session):
    truth = session.case.ground_truth
    session.set_snaps(curve=False, feature=False)
    count = session.pick_count
    clicks = [(n, k) for n in session.names for k in ("entry", "target")]

    def click(n, k):
        session.pick(n, k, getattr(truth.views[n], f"{k}_px"))

    threads = [threading.Thread(target=click, args=c) for c in clicks]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert session.pick_count == count + len(clicks)
    for n, k in clicks:
        np.testing.assert_allclose(session.picks.get(n, k).point_px, getattr(truth.views[n], f"{k}_px"))
    session.set_snaps(curve=True, feature=True)


def test_rehearsal_scores_hides_the_truth_on_the_next_attempt(session):
    truth = session.case.ground_truth
    session.start_attempt("Dr Test")
    assert session.picks.picks() == () and not session.revealed
    assert session.why_not("score") is not None
    for n in session.names:
        session.pick(n, "entry", truth.views[n].entry_px)
        assert session.why_not("score") is not None  # the score is the plan's needle: every pick is needed
        session.pick(n, "target", truth.views[n].target_px)
        for marker_id, px in zip(session.markers.ids, truth.views[n].marker_centres_px):
            session.pick(n, marker_id, px)
    attempt = session.score()
    # the true pixels were picked (the oracle: the simulator's ground truth): the trainee's own part
    # is nil and the needle misses by what the planner itself leaves (as tests/rehearsal bounds it)
    assert attempt.score.picks_target_miss_mm <= 0.3 and attempt.score.picks_entry_miss_mm <= 0.3
    assert attempt.score.target_miss_mm < 1.5
    assert session.revealed and attempt.trainee == "Dr Test" and len(session.attempts()) == 1
    session.start_attempt()
    assert not session.revealed and session.picks.picks() == ()


def test_a_trainee_copy_opens_in_rehearsal_and_knows_the_experts_picks(case_folder, tmp_path):
    trainee = load_case(case_folder.parent / f"{case_folder.name}-trainee")
    s = PlanningSession(trainee, history_path=tmp_path / "r.sqlite")
    assert s.rehearsal and s.expert_selections == load_case(case_folder).selections


def test_listeners_hear_every_change_and_errors_stay_with_their_control(session):
    heard = []
    session.subscribe(heard.append)
    session.run("angles", lambda: session.set_joint_angles(["x", 0, 0, 0, 0]))
    assert "θ1" in session.errors["angles"] and any(Change.ERRORS in h.changes for h in heard)
    session.run("angles", lambda: session.set_joint_angles(session.theta_imaging))
    assert "angles" not in session.errors and any(Change.PLAN in h.changes for h in heard)
    session.unsubscribe(heard.append)


def test_auto_label_finds_every_marker_on_the_default_case(case_folder, tmp_path):
    """rep1-run1's detector misses M4 in one view (it lies on a washer's edge): the session's
    auto-label recovers it as the planner does, and every label sits on its true centre."""
    s = PlanningSession(load_case(case_folder), history_path=tmp_path / "r.sqlite", rehearsal=True)
    s.calibrate()
    s.proceed()
    s.label_markers()
    truth = s.case.ground_truth
    for n in s.names:
        for marker_id, px in zip(s.markers.ids, truth.views[n].marker_centres_px):
            assert np.linalg.norm(s.picks.get(n, marker_id).point_px - px) < 1.5, (n, marker_id)
    assert s.target_views is not None  # measured markers: the curves follow the target images at once


def test_curves_follow_the_target_images_once_the_markers_are_picked(case_folder, tmp_path):
    from planner3d.geometry.epipolar import point_line_distance as line_distance
    from planner3d.geometry.stereo import epipolar_line_of_pick

    s = PlanningSession(load_case(case_folder), history_path=tmp_path / "r.sqlite")
    s.calibrate()
    s.proceed()  # the recorded picks: every marker in both views
    first, second = s.names
    assert s.target_views is not None and s.target_views.moved_view == second
    assert (
        s.picks.curve_views[second] is s.target_views.views[second]
        and s.picks.curve_views[first] is s.calibration.views[first]
    )
    truth = s.case.ground_truth.views
    s.remove("entry")
    s.pick(first, "entry", truth[first].entry_px)
    assert "re-positioning" in s.next_instruction("entry")  # the user is told which curve this is
    s.pick(second, "entry", np.asarray(truth[second].entry_px) + [0.0, 5.0])  # off the washer's centre: no feature snap
    pick = s.picks.get(second, "entry")
    assert pick.source == "curve" and pick.feature is None
    moved = s.picks.curve_views
    line = epipolar_line_of_pick(moved[first], moved[second], s.picks.get(first, "entry").point_px)
    assert (
        abs(line_distance(line[None], moved[second].distortion.to_corrected(np.array([pick.point_px])))[0]) < 1e-6
    )  # on the corrected curve
    # re-planning with nothing changed gives the same views and plan (the curve-snapped picks are
    # never fed back into the correction)
    views, display = s.target_views, s.plan.joint_angles_display.copy()
    for _ in range(3):
        s.set_joint_angles(list(s.theta_imaging))
        assert (s.target_views.rotation_deg, s.target_views.translation_mm) == (
            views.rotation_deg,
            views.translation_mm,
        )
        np.testing.assert_array_equal(s.plan.joint_angles_display, display)
    # the entry/target feature snap off: the markers are still measured (as `planner3d plan` does)
    s.set_snaps(curve=True, feature=False)
    assert s.target_views is not None
    s.set_snaps(curve=True, feature=True)
    s.remove("M2")
    assert (
        s.target_views is None and s.picks.curve_views[second] is s.calibration.views[second]
    )  # back to the calibration's curves


def test_a_click_is_answered_with_its_pick_and_curve_before_the_snap_and_the_plan(session):
    """Issue 18.3: the first announcement of a click carries the click and its curve in the other
    image; the snaps follow, then the plan."""
    view, other = session.names
    seen = []

    def listener(event):
        picks = session.picks
        pick = picks.get(view, "target")
        seen.append((event.changes, event.click, pick.source, picks.curve(other, "target") is not None))

    session.subscribe(listener)
    try:
        session.pick(view, "target", np.add(session.case.selections[view].target, [0.3, 0.0]))  # on the washer
    finally:
        session.unsubscribe(listener)
    assert seen[0] == (frozenset({Change.CLICK}), (view, "target"), "click", True)
    later = [changes for changes, *_ in seen[1:]]
    assert any(Change.PICKS in c and Change.PLAN not in c for c in later)  # the snaps before the plan
    assert Change.PLAN in later[-1] and seen[-1][2] == "washer"  # snapped by the end


def test_an_older_computation_never_publishes_over_a_newer_input(session):
    truth = session.case.ground_truth
    view = session.names[0]
    with session.lock:
        old_version, old_input = session.version, session._input()
    session.pick(view, "entry", np.asarray(truth.views[view].entry_px) + [0.5, 0.0])
    newest = session.result
    session._compute(old_version, old_input)  # a slow computation of an earlier input finishing late
    assert session.result is newest


def test_the_live_arm_never_waits_on_a_computation(session):
    """A reading arrives while a pick is being snapped and planned (seconds): it is taken at once."""
    import time

    from planner3d.readout.reader import LinkStatus, Reading

    truth = session.case.ground_truth
    view = session.names[1]
    started = threading.Event()

    def slow_listener(event):
        started.set()

    session.subscribe(slow_listener)
    worker = threading.Thread(
        target=session.pick, args=(view, "target", np.asarray(truth.views[view].target_px) + [2.0, 1.0])
    )
    worker.start()
    assert started.wait(30.0)
    took = []
    for _ in range(5):
        start = time.perf_counter()
        session.live_update(Reading(LinkStatus.DISCONNECTED, "test", None, None, None, None, None, "test"))
        took.append(time.perf_counter() - start)
    busy = worker.is_alive()
    worker.join()
    session.unsubscribe(slow_listener)
    assert busy, "the pick ended before the readings: nothing was measured"
    assert max(took) < 0.05, took


def test_everything_shown_is_derived_from_the_current_input(case_folder, tmp_path, monkeypatch):
    """An upload drops the picks, the moved-pick confirmations, the target views, the plan and its
    verification at once (issue 18.2); after Proceed nothing unconfirmed is left from before."""
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    s = PlanningSession(load_case(case_folder), history_path=tmp_path / "r.sqlite")
    s.calibrate()
    s.proceed()
    view = s.names[1]
    s.pick(view, "entry", np.asarray(s.case.ground_truth.views[view].entry_px) + [0.0, 40.0])
    assert s.unconfirmed and s.target_views is not None and s.plan is not None
    s.upload_calibration_image(view, s.calibration_images[view])
    assert s.picks is None and s.plan is None and s.unconfirmed == {} and s.target_views is None
    assert s.verification is None and s.step() == 0
    s.calibrate()
    s.proceed()
    assert s.unconfirmed == {} and s.verdict().status == "reachable", s.verdict()


def test_a_disabled_action_says_why_and_an_error_goes_when_its_step_is_left(case_folder, tmp_path):
    """Issue 19 items 6 and 7: every action is a declaration with a reason; a pick refused before
    targeting is not shown any more once targeting."""
    s = PlanningSession(load_case(case_folder), history_path=tmp_path / "r.sqlite")
    s.run("pick", lambda: s.pick(s.names[0], "entry", (10.0, 10.0)))
    assert "proceed" in s.errors["pick"] and "pick" not in s.stale_errors()
    s.calibrate()
    assert "pick" in s.stale_errors()
    assert all(a.label and a.folder for a in ACTIONS)


def test_a_typed_imaging_angle_far_from_the_read_one_asks_for_confirmation(session):
    """Issue 19 item 2: θ1 47.79 mistyped as "-0" does not go through; the refusal names the old
    and the new value; confirmed, the plan is made with it."""
    before = session.theta_imaging.copy()
    plan = session.plan
    typed = [*before]
    typed[0] = "-0"
    with pytest.raises(PlannerError, match=rf"θ1 {before[0]:.1f}° -> -?0\.0° \(\d+ counts\).*Confirm new angles"):
        session.set_joint_angles(typed)
    np.testing.assert_array_equal(session.theta_imaging, before)
    assert session.plan is plan and session.why_not("confirm_angles") is None
    session.set_joint_angles([*before[:4], before[4] + session.case.joint_step_deg[4]])  # one count: no question
    session.confirm_angles() if session.pending_angles is not None else None
    session.set_joint_angles(typed, confirmed=True)
    assert session.theta_imaging[0] == 0.0 and session.pending_angles is None
    session.set_joint_angles(list(before), confirmed=True)
    np.testing.assert_array_equal(session.theta_imaging, before)


def test_the_viewers_predicted_miss_is_the_command_lines_for_the_same_clicks(case_folder, tmp_path, capsys):
    """Issue 19 (the viewer's predicted miss): the same clicks made in the viewer and recorded in a
    case for ``planner3d plan --json`` give the same predicted miss, pick by pick (each pick's
    uncertainty follows its snap: a marker's fitted centre, a washer ring, a bare click)."""
    import json

    from planner3d.cli import main
    from planner3d.io.case import ViewSelection
    from planner3d.viewer.uploads import write_case_copy

    case = load_case(case_folder.parent / "rep1-run2-trainee")
    s = PlanningSession(case, history_path=tmp_path / "r.sqlite")
    s.calibrate()
    s.proceed()
    s.set_snaps(curve=False, feature=True)  # the command line never moves a recorded pick onto a curve
    truth, rng = case.ground_truth, np.random.default_rng(3)
    selections = {}
    for n in s.names:
        vt = truth.views[n]
        clicks = {m: tuple(px + rng.uniform(-1.5, 1.5, 2)) for m, px in zip(s.markers.ids, vt.marker_centres_px)}
        entry, target = (tuple(np.asarray(px) + rng.uniform(-1.5, 1.5, 2)) for px in (vt.entry_px, vt.target_px))
        for kind, px in (*clicks.items(), ("entry", entry), ("target", target)):
            s.pick(n, kind, px)
        selections[n] = ViewSelection(clicks, entry, target)
    assert s.plan is not None and s.result.stage == "plan"
    sources = {p.source for p in s.result.picks.values()}
    assert "marker" in sources and len(sources) > 1, sources  # snap provenance differs between picks
    copy = write_case_copy(
        case, tmp_path / "same-clicks", selections=selections, joint_angles_deg=tuple(s.theta_imaging)
    )
    capsys.readouterr()
    assert main(["plan", str(copy.folder), "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)["predicted_miss"]
    viewer = s.plan.predicted_miss.to_dict()
    assert viewer["target_p95_mm"] == pytest.approx(cli["target_p95_mm"], rel=1e-9)
    for n in s.names:
        assert viewer["pick_sigma_px"][n] == pytest.approx(cli["pick_sigma_px"][n], rel=1e-9)
    for point in ("entry", "target"):
        assert viewer["picks"][point] == pytest.approx(cli["picks"][point], rel=1e-9)
