"""End to end in a real browser: Debian's chromium driven by Playwright, against a live viewer.

Everything by clicks: the panel's buttons by their labels, the images by computing where a pixel
appears on the canvas from the tab's own camera (``client.camera``) and the picking plane's
placement. The oracle for the clicks is the simulator's ground truth (true pixels); the server's
log (its stderr) must stay free of tracebacks. Screenshots of each step go to tests/artifacts/. The
last test opens a real pre-calibrated case (real-wrist-0002) in the points mode.

Every wait is for a condition, within a budget sized from measurement on a loaded 2-core machine
(``STEP_S`` and the heavier budgets in conftest.py; Playwright's own waits default to ``STEP_S`` through the
context, never to its 5 s); no fixed sleeps. Each wait's time is printed at the end (``-s``), with
the load, to size the budgets again.
"""

from __future__ import annotations

import csv
import os
import time
from pathlib import Path

import numpy as np
import pytest

from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.viewer.app import PlannerViewer

from .conftest import (
    COMPUTE_S,
    STEP_S,
    TAB_S,
    WAITED,
    camera_settled,
    click_pixel,
    new_page,
    pick_at,
    press,
    shot,
    wait_planned,
    wait_until,
)


def wait_text(page, text: str, timeout_s: float = STEP_S) -> None:
    """Until ``text`` shows on the page."""
    start = time.monotonic()
    page.get_by_text(text).first.wait_for(timeout=timeout_s * 1000)
    WAITED[f"text {text!r}"] = max(WAITED.get(f"text {text!r}", 0.0), time.monotonic() - start)


def handlers_idle(viewer) -> bool:
    """No client message waits for or runs in viser's handler pool (every button's handler has run)."""
    pool = viewer.server._thread_executor
    return pool._work_queue.empty() and pool._idle_semaphore._value >= len(pool._threads)


@pytest.fixture(autouse=True)
def pages_closed(browser):
    """Every page a test opened is closed after it, passed or failed: a page left drawing the 3D
    scene would starve the next test's pages on a loaded machine."""
    yield
    for context in browser.contexts:
        context.close()


@pytest.fixture(scope="module", autouse=True)
def waits_printed():
    yield
    load = os.getloadavg()
    print(f"\nbrowser waits (s) at load {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min):")
    for what, seconds in sorted(WAITED.items(), key=lambda kv: -kv[1]):
        print(f"  {seconds:7.2f}  {what}")


@pytest.fixture(scope="module")
def viewer(case_folder, tmp_path_factory, log):
    """A trainee's copy (ground truth, no picks) of rep1-run2, whose eight marker blobs are all detected."""
    v = PlannerViewer(
        load_case(case_folder.parent / "rep1-run2-trainee"),
        port=8660,
        history_path=tmp_path_factory.mktemp("db") / "r.sqlite",
    )
    yield v
    v.stop()


def open_tab(browser, viewer, known: set[int], heading: str = "1 · Calibrate"):
    page = new_page(browser)
    page.goto(viewer.url)
    tab = wait_until(
        lambda: next((t for i, t in viewer.tabs.items() if i not in known), None),
        TAB_S,
        "the tab's websocket connection",
    )
    known.add(tab.client.client_id)
    wait_text(page, heading, TAB_S)
    return page, tab


def test_the_whole_targeting_workflow_by_clicks_then_a_rehearsal_attempt(browser, viewer, log):
    known: set[int] = set()
    page, tab = open_tab(browser, viewer, known)
    s = viewer.session
    truth = s.case.ground_truth
    shot(page, "1_opened")
    press(page, "Calibrate")
    wait_until(lambda: s.calibration is not None, COMPUTE_S, "the calibration")
    wait_text(page, "PASS")
    shot(page, "2_calibrated")
    press(page, "Proceed to targeting")
    wait_until(lambda: s.picks is not None, COMPUTE_S, "targeting")
    press(page, "Auto-label wrist markers")
    wait_until(
        lambda: all(s.picks.get(n, m) is not None for n in s.names for m in s.markers.ids),
        COMPUTE_S,
        "the wrist markers labelled",
    )
    shot(page, "3_auto_labelled")
    wait_until(lambda: camera_settled(tab), STEP_S, "the picking camera")
    for kind in ("entry", "target"):
        for n in s.names:
            got = pick_at(page, tab, n, kind, getattr(truth.views[n], f"{kind}_px"), STEP_S).clicked_px
            assert np.linalg.norm(np.array(got) - getattr(truth.views[n], f"{kind}_px")) < 2.0, (kind, n, got)
            if kind == "entry" and n == s.names[0]:
                shot(page, "4_entry_in_one_view_curve_in_the_other")
    wait_planned(s, n, kind, COMPUTE_S)
    if s.unconfirmed:
        press(page, "Confirm moved picks")
    wait_text(page, "Insertion depth", COMPUTE_S)
    wait_until(lambda: s.plan is not None, STEP_S, "the plan")
    shot(page, "5_plan_shown")
    press(page, "3D")  # one click away: the arm posed by the plan, its ghost at imaging, the target vector
    wait_until(lambda: not camera_settled(tab), STEP_S, "the 3D camera")
    shot(page, "5b_plan_in_3D")
    press(page, "needle")
    shot(page, "5c_down_the_needle")
    press(page, "2D picking")
    wait_until(lambda: camera_settled(tab), STEP_S, "the picking camera again")
    # Rehearsal: score, the truth shown; the next attempt hides it again.
    page.get_by_role("textbox").first.wait_for()
    press(page, "Score attempt")
    wait_until(lambda: s.revealed, COMPUTE_S, "the score")
    wait_text(page, "target miss")
    wait_until(
        lambda: tab.client.scene.get_handle_by_name(f"/picking/{s.names[0]}/marks/truth_target") is not None,
        STEP_S,
        "the truth drawn",
    )
    shot(page, "6_scored_truth_shown")
    press(page, "Start attempt")
    wait_until(lambda: not s.revealed, STEP_S, "the next attempt")
    wait_until(
        lambda: tab.client.scene.get_handle_by_name(f"/picking/{s.names[0]}/marks/truth_target") is None,
        STEP_S,
        "the truth hidden",
    )
    wait_until(lambda: viewer.server.scene.get_handle_by_name("/truth/target") is None, STEP_S, "the 3D truth hidden")
    shot(page, "7_next_attempt_truth_hidden")
    assert "Traceback" not in log.text.getvalue()
    page.close()


def test_two_tabs_keep_their_own_layouts_and_neither_loses_a_click(browser, viewer, log):
    s = viewer.session
    assert s.picks is not None, "targeting (the previous test)"
    truth = s.case.ground_truth
    known = set(viewer.tabs)
    page1, tab1 = open_tab(browser, viewer, known)
    page2, tab2 = open_tab(browser, viewer, known)
    press(page2, "3D")
    wait_until(lambda: not camera_settled(tab2), STEP_S, "tab 2's 3D camera")
    wait_until(lambda: camera_settled(tab1), STEP_S, "tab 1's picking camera")
    shot(page2, "8_tab2_in_3D")
    assert tab1.layout == "2D picking" and tab2.layout == "3D"
    press(page2, "2D picking")
    wait_until(lambda: camera_settled(tab2), STEP_S, "tab 2's picking camera")
    page2.get_by_role("button", name="+", exact=True).first.click()  # tab 2 zooms its left image; tab 1's stays fit
    wait_until(lambda: tab2.viewports[s.names[0]].zoom == 2.0, STEP_S, "tab 2's zoom")
    assert tab1.viewports[s.names[0]].zoom == 1.0
    tab1.set_kind("entry")
    tab2.set_kind("target")
    count = s.picks.pick_count
    view = s.names[1]
    click_pixel(page1, tab1, view, truth.views[view].entry_px)
    click_pixel(page2, tab2, view, truth.views[view].target_px)
    wait_until(lambda: s.picks.pick_count >= count + 2, STEP_S, "both clicks")
    assert np.linalg.norm(np.array(s.picks.get(view, "entry").clicked_px) - truth.views[view].entry_px) < 2.0
    assert np.linalg.norm(np.array(s.picks.get(view, "target").clicked_px) - truth.views[view].target_px) < 2.0
    shot(page1, "9_tab1_after_both_clicks")
    shot(page2, "10_tab2_zoomed_after_both_clicks")
    page2.close()
    # θ5 = 400 and "abc" are refused with a message; the angles are unchanged.
    before = s.theta_imaging.copy()
    for value, message in (("400", "outside the arm's range"), ("abc", "is not a number")):
        field = page1.get_by_role("textbox").nth(4 if value == "400" else 1)  # θ1…θ5 are the panel's first text fields
        field.fill(value)
        field.press("Enter")
        press(page1, "Submit angles")
        wait_text(page1, message)
        shot(page1, f"11_angles_{value}_refused")
        np.testing.assert_array_equal(s.theta_imaging, before)
        field.fill(f"{before[4] if value == '400' else before[1]:g}")
        field.press("Enter")
    # A reload is a new tab built from the same session: the picks are still there and drawn.
    known = set(viewer.tabs)
    page1.reload()
    tab3 = wait_until(
        lambda: next((t for i, t in viewer.tabs.items() if i not in known), None), TAB_S, "the reloaded tab"
    )
    wait_until(
        lambda: tab3.client.scene.get_handle_by_name(f"/picking/{view}/marks/entry/ring") is not None,
        TAB_S,
        "the picks drawn again",
    )
    assert s.picks.get(view, "entry") is not None and s.picks.get(view, "target") is not None
    shot(page1, "13_reloaded_picks_kept")
    assert "Traceback" not in log.text.getvalue()
    page1.close()


def test_every_button_before_calibrating_raises_nothing_on_the_server(browser, case_folder, tmp_path, log):
    v = PlannerViewer(load_case(case_folder), port=8670, history_path=tmp_path / "r.sqlite")
    try:
        page, tab = open_tab(browser, v, set())
        wait_until(lambda: camera_settled(tab), STEP_S, "the picking camera")
        click_pixel(page, tab, v.session.names[0], (600.0, 500.0))  # a click on an image before calibrating
        wait_text(page, "calibrate and proceed to targeting")
        buttons = page.get_by_role("button")
        pressed = 0
        for i in range(buttons.count()):
            button = buttons.nth(i)
            label = button.inner_text().strip()
            if not label or label in ("Calibrate", "3D") or label.startswith("Upload") or not button.is_visible():
                continue
            button.click(force=True)  # disabled ones too: nothing may happen, and nothing may raise
            pressed += 1
        assert pressed >= 15
        wait_until(lambda: handlers_idle(v), STEP_S, "every button's handler run")
        shot(page, "12_every_button_before_calibrating")
        assert "Traceback" not in log.text.getvalue() and "exception" not in log.text.getvalue().lower()
        assert v.session.calibration is None and v.session.picks is None
    finally:
        v.stop()


def distance_to_polyline(point, polyline) -> float:
    a, b = polyline[:-1], polyline[1:]
    t = np.clip(
        np.einsum("ij,ij->i", point - a, b - a) / np.maximum(np.einsum("ij,ij->i", b - a, b - a), 1e-12), 0.0, 1.0
    )
    return float(np.min(np.linalg.norm(a + t[:, None] * (b - a) - point, axis=1)))


def test_pick_one_bead_in_each_real_image_see_it_triangulated_and_export_csv(browser, log, tmp_path):
    """real-wrist-0002 (two real 1760 x 1760 biplane X-rays, XMALab's calibration, no arm): one bead
    a few pixels off in each image (snapped onto the detector's centre), the point in the points
    panel, the CSV exported. The oracle is ``planner3d markers``'s matched bead."""
    viewer = PlannerViewer(load_case(assets_dir() / "cases" / "real-wrist-0002"), port=8690)
    s = viewer.session
    try:
        start = time.monotonic()
        page, tab = open_tab(browser, viewer, set(), "2 · Pick")
        print(f"\nreal 1760 x 1760 case: tab built {time.monotonic() - start:.2f} s after page load")
        wait_until(lambda: camera_settled(tab), STEP_S, "the picking camera")
        shot(page, "1_opened", "realview")
        beads = s.beads(timeout_s=COMPUTE_S)
        a, b = s.names
        # A bead well inside both images, matched by ``planner3d markers`` (the detector, the epipolar match).
        match = next(m for m in beads.matched if all(200 < v < 1560 for n in (a, b) for v in m.px[n]))
        click_pixel(page, tab, a, match.px[a] + [2.5, -2.0])
        wait_until(
            lambda: s.picks.get(a, "P1") is not None and s.picks.get(a, "P1").feature == "bead",
            STEP_S,
            "the first pick snapped to its bead",
        )
        assert np.linalg.norm(s.picks.get(a, "P1").point_px - match.px[a]) < 0.5
        curve = s.picks.curve(b, "P1")
        assert distance_to_polyline(match.px[b], curve) < 1.5  # the curve passes through the bead in the other image
        wait_until(
            lambda: tab.client.scene.get_handle_by_name(f"/picking/{b}/marks/P1/curve") is not None,
            STEP_S,
            "the curve drawn",
        )
        shot(page, "2_bead_in_one_view_curve_in_the_other", "realview")
        for _ in range(2):  # shift+click zooms the other image in about its bead (x4): the curve through it, magnified
            page.keyboard.down("Shift")
            click_pixel(page, tab, b, match.px[b])
            page.keyboard.up("Shift")
        wait_until(lambda: tab.viewports[b].zoom == 4.0, STEP_S, "the zoom about the bead")
        assert (
            tab.viewports[a].zoom == 1.0 and s.picks.get(b, "P1") is None
        )  # a zoom is no pick, and only its image zooms
        shot(page, "2b_other_view_zoomed_about_its_bead", "realview")
        click_pixel(page, tab, b, match.px[b] + [-2.0, 2.5])
        wait_until(lambda: s.points()[0].world_mm is not None, STEP_S, "the point triangulated")
        point = s.points()[0]
        np.testing.assert_allclose(point.world_mm, match.world_mm, atol=1e-6)
        wait_text(page, ", ".join(f"{v:.2f}" for v in point.world_mm))  # in the points panel
        shot(page, "3_point_in_the_panel", "realview")
        folder = page.get_by_role("textbox").nth(1)  # the panel's text fields: Name, Folder
        folder.fill(str(tmp_path))
        folder.press("Enter")
        page.get_by_role("button", name="Export CSV", exact=True).click()
        wait_text(page, "Wrote 1 point")
        written = list(tmp_path.glob("real-wrist-0002-points-*.csv"))
        assert len(written) == 1
        rows = list(csv.DictReader(written[0].open()))
        assert [r["name"] for r in rows] == ["P1"]
        np.testing.assert_allclose([float(rows[0][k]) for k in ("x_mm", "y_mm", "z_mm")], match.world_mm, atol=1e-3)
        shot(page, "4_exported", "realview")
        with page.expect_download() as download:  # viser's send_file_download
            page.get_by_role("button", name="Download CSV", exact=True).click()
        assert Path(download.value.path()).read_text() == written[0].read_text()
        page.get_by_role("button", name="3D", exact=True).click()
        wait_until(lambda: not camera_settled(tab), STEP_S, "the 3D camera")
        shot(page, "5_3d_sources_frusta_point", "realview")
        page.close()
    finally:
        viewer.stop()
    assert "Traceback" not in log.text.getvalue()


def test_a_case_with_second_calibration_images_calibrates_in_the_viewer(browser, tmp_path, log):
    """Issue 21.3: a simulated phantom case whose views carry a second placement of the object
    opens, calibrates from both placements (the view's method says so) and passes."""
    from planner3d.simulate.library import simulate_case

    case = simulate_case(tmp_path / "two-placements", "phantom1", 5, second_placement=True)
    v = PlannerViewer(load_case(case.folder), port=8680, history_path=tmp_path / "r.sqlite")
    try:
        page, _ = open_tab(browser, v, set())
        press(page, "Calibrate")
        wait_until(lambda: v.session.calibration is not None, 180.0, "the calibration")
        page.get_by_text("PASS").first.wait_for(timeout=30000)
        shot(page, "13_calibrated_from_two_placements")
        assert {view.method for view in v.session.calibration.views.values()} == {"two_placements"}
        assert "Traceback" not in log.text.getvalue()
    finally:
        v.stop()
