"""Issue 19 in a real browser: what the surgeon and the trainee read is safe, fair and legible.

Each test drives the viewer as a person would (Debian's chromium through Playwright; the panel's
buttons by their labels) and checks what the page shows, with a screenshot of each step in
tests/artifacts/ (``legible_*.png``). Waits are on conditions (what the page or the session
shows), each with its budget. The server's log must stay free of tracebacks.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from planner3d.geometry.transforms import matrix_from_wxyz
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.simulate.library import VERIFIED_CASE
from planner3d.viewer.app import PlannerViewer
from planner3d.viewer.placement import image_corners, screen_from_world

from .conftest import (
    STEP_S,
    TAB_S,
    camera_settled,
    canvas_from_pixel,
    new_page,
    pick_at,
    press,
    wait_planned,
    wait_until,
)
from .conftest import shot as conftest_shot

CASES = assets_dir() / "cases"
#: A screen-sized 3D label's width per character, px (measured on the screenshots: "source 20deg",
#: 12 characters, 84 px with its padding).
CAPTION_CHAR_PX = 7.0
#: Ports of this file's viewers (viser moves on to the next free one when taken).
PORT = 8730


def open_viewer(name: str, tmp_path, port: int, **options) -> PlannerViewer:
    return PlannerViewer(load_case(CASES / name), port=port, history_path=tmp_path / "r.sqlite", **options)


def open_page(browser, viewer, size=(1600, 1000)):
    page = new_page(browser, size)
    page.goto(viewer.url)
    wait_until(lambda: viewer.tabs, TAB_S, "the tab's websocket connection")
    page.get_by_text("1 · Calibrate").first.wait_for()
    return page


def close_pages(browser) -> None:
    """Close this test's pages (an open page keeps rendering its WebGL canvas, starving the next)."""
    for context in browser.contexts:
        context.close()


def button(page, label: str):
    return page.get_by_role("button", name=label, exact=True).first


def shot(page, name: str) -> str:
    time.sleep(1.0)  # labels and textures reach the canvas a moment after the server sent them
    return conftest_shot(page, name, "legible")


def calibrate_and_proceed(page, session) -> None:
    press(page, "Calibrate")
    wait_until(lambda: session.calibration is not None, 180.0, "the calibration")
    page.get_by_text("PASS").first.wait_for(timeout=STEP_S * 1000)
    press(page, "Proceed to targeting")
    wait_until(lambda: session.picks is not None, STEP_S, "targeting")


def pick_entry_and_target(page, tab, pixels: dict) -> None:
    """Click entry and target in both views at ``pixels[view][kind]``; confirm moved picks if asked."""
    s = tab.session
    wait_until(lambda: camera_settled(tab), STEP_S, "the picking camera")
    for kind in ("entry", "target"):
        for n in s.names:
            pick_at(page, tab, n, kind, pixels[n][kind], STEP_S)
    wait_planned(s, n, kind, STEP_S)
    if s.unconfirmed:
        press(page, "Confirm moved picks")
    wait_until(lambda: s.plan is not None and not s.unconfirmed, STEP_S, "the plan")


def auto_label(page, session) -> None:
    """Press Auto-label and wait for every wrist marker labelled in both images."""
    press(page, "Auto-label wrist markers")
    s = session
    wait_until(lambda: all(s.picks.get(n, m) is not None for n in s.names for m in s.markers.ids), STEP_S, "markers")


def no_traceback(log) -> None:
    assert "Traceback" not in log.text.getvalue()


def test_the_verification_round_can_be_tried_on_a_bundled_case(browser, log, tmp_path):
    """Issue 19.11: a bundled case with a verification pair; Verify is enabled once planned and
    reports the needle as set. (Before: no bundled case had verify images, the button stayed disabled.)"""
    viewer = open_viewer(VERIFIED_CASE, tmp_path, PORT)
    try:
        page = open_page(browser, viewer)
        s = viewer.session
        assert s.verify_block is not None, f"{VERIFIED_CASE} carries no verification pair"
        calibrate_and_proceed(page, s)
        wait_until(lambda: s.plan is not None, STEP_S, "the plan from the recorded picks")
        page.get_by_text("Insertion depth").first.wait_for(timeout=STEP_S * 1000)
        page.get_by_text("5 · Verify").first.click()
        verify = button(page, "Verify (verify images)")
        wait_until(verify.is_enabled, STEP_S, "the Verify button enabled")
        shot(page, "11_verify_enabled")
        verify.click(no_wait_after=True)
        wait_until(lambda: s.verification is not None, 120.0, "the verification")
        result = page.get_by_text("predicted miss at the target").first
        result.wait_for(timeout=STEP_S * 1000)
        result.scroll_into_view_if_needed()
        shot(page, "11_verified")
        no_traceback(log)
    finally:
        close_pages(browser)
        viewer.stop()


def test_the_score_shows_the_trainees_own_part_first_and_not_settable_for_an_unreachable_plan(browser, log, tmp_path):
    """Issue 19.3: a near-perfect attempt reads its own part first with the system's floor beside
    it (and why they need not add up); an attempt whose plan the arm cannot reach reads "not
    settable" with the reason, not a miss. (Before: "target miss 0.81 mm" alone, and a plain miss
    for the unreachable plan.)"""
    viewer = open_viewer("rep1-run2-trainee", tmp_path, PORT + 1, rehearsal=True)
    try:
        page = open_page(browser, viewer)
        s = viewer.session
        truth = s.case.ground_truth
        calibrate_and_proceed(page, s)
        auto_label(page, s)
        true_px = {n: {k: getattr(truth.views[n], f"{k}_px") for k in ("entry", "target")} for n in s.names}
        pick_entry_and_target(page, tab := next(iter(viewer.tabs.values())), true_px)
        press(page, "Score attempt")
        wait_until(lambda: s.last_attempt is not None, STEP_S, "the score")
        own = page.get_by_text("your picks' own part", exact=False).first
        own.wait_for(timeout=STEP_S * 1000)
        own.scroll_into_view_if_needed()
        panel = tab.gui_score.content
        assert panel.index("your picks' own part") < panel.index("system's floor") < panel.index("target miss")
        assert "need not add up" in panel
        why = page.get_by_text("need not add up", exact=False).first
        why.wait_for(timeout=STEP_S * 1000)
        why.scroll_into_view_if_needed()
        shot(page, "3_score_own_part_first")
        # Second attempt: the target picked where a point 8 mm off it images (in both views, so no
        # curve snap moves it): the needle would need theta5 beyond its range.
        press(page, "Start attempt")
        wait_until(lambda: s.last_attempt is None, STEP_S, "the next attempt")
        auto_label(page, s)
        X = truth.target_world_mm + [0.0, 8.0, 0.0]
        off = {
            n: {"entry": true_px[n]["entry"], "target": s.calibration.views[n].project_raw(X[None])[0]} for n in s.names
        }
        pick_entry_and_target(page, tab, off)
        assert not s.plan.reachable, s.plan.reasons
        press(page, "Score attempt")
        wait_until(lambda: s.last_attempt is not None, STEP_S, "the second score")
        settable = page.get_by_text("not settable:", exact=False).first
        settable.wait_for(timeout=STEP_S * 1000)
        settable.scroll_into_view_if_needed()
        panel = tab.gui_score.content
        assert "not settable:" in panel and s.plan.reasons[0] in panel and "target miss" not in panel
        shot(page, "3_score_not_settable")
        data = tab.gui_history.data  # the attempt plot: the unsettable attempt has no point
        assert len(data) == 4 and np.isfinite(data[1][0]) and np.isnan(data[1][1]) and np.isnan(data[3][1])
        no_traceback(log)
    finally:
        close_pages(browser)
        viewer.stop()


def test_the_plan_shows_the_picks_predicted_miss_and_flags_one_past_the_target_radius(browser, log, tmp_path):
    """Issue 19.4: the plan shows the miss the picks' uncertainty predicts; on a case whose target is
    1 mm in radius, the expert's plan (about 2 mm at 95 %) is flagged "check picks" with the reason.
    (Before: only the read-out's miss was shown, and nothing was flagged.)"""
    from dataclasses import replace

    from planner3d.io.case import case_files, write_case

    source = load_case(CASES / "rep1-run1")
    small = write_case(
        replace(source, extra={**source.extra, "target_radius_mm": 1.0}, folder=None),
        tmp_path / "c",
        case_files(source),
    )
    viewer = PlannerViewer(small, port=PORT + 2, history_path=tmp_path / "r.sqlite")
    try:
        page = open_page(browser, viewer)
        s = viewer.session
        calibrate_and_proceed(page, s)
        wait_until(lambda: s.plan is not None, STEP_S, "the plan from the recorded picks")
        line = page.get_by_text("Predicted miss at the target (the picks' uncertainty", exact=False).first
        line.wait_for(timeout=STEP_S * 1000)
        line.scroll_into_view_if_needed()
        predicted = s.plan.predicted_miss
        assert predicted.exceeds_target and predicted.target_p95_mm > 1.0
        page.get_by_text("CHECK PICKS").first.wait_for(timeout=STEP_S * 1000)
        page.get_by_text("exceeds the target's radius of 1.0 mm", exact=False).first.wait_for(timeout=STEP_S * 1000)
        assert f"95 % under {predicted.target_p95_mm:.1f} mm" in line.inner_text()
        shot(page, "4_predicted_miss_flagged")
        no_traceback(log)
    finally:
        close_pages(browser)
        viewer.stop()


def canvas_xy(tab, points_mm) -> np.ndarray:
    """Where world points (N, 3) appear on this tab's canvas, fractions of its width and height (N, 2)."""
    c = tab.client.camera
    return screen_from_world(c.position, c.wxyz, c.fov, c.aspect, np.atleast_2d(points_mm))


def open_3d(page, tab) -> None:
    """Press 3D; wait until the tab's echoed camera looks at the world's centre from the overview."""
    press(page, "3D")

    def at_overview() -> bool:
        try:
            c = tab.client.camera
            look = np.linalg.norm(c.look_at - tab.world.centre()) < 1.0
            view = (c.look_at - c.position) / np.linalg.norm(c.look_at - c.position)
            facing = matrix_from_wxyz(c.wxyz)[:, 2] @ view > 0.999  # the orientation's echo too
            return look and facing and np.linalg.norm(c.position - c.look_at) < 20000.0
        except AssertionError:
            return False

    wait_until(at_overview, 30.0, "the 3D overview camera")
    time.sleep(1.0)
    press(page, "overview")  # as a person would: the preset again, once the layout has settled
    time.sleep(1.0)
    wait_until(at_overview, 30.0, "the 3D overview camera, again")


def test_the_3d_overview_is_right_way_up_with_every_source_in_frame_and_legible_marks(browser, log, tmp_path):
    """Issue 19.9: sources below the detectors (the tube under the table), every source in frame,
    the needle and its ticks in the legend's colour, the target vector in a colour of its own, the
    volume's caption off the needle and target, a residual plot whose captions are set, not shrunk.
    (Before: the theatre upside down, a near-black needle, an orange (M2's) target vector, the
    caption on the plan, captions at a third of their size.)"""
    from planner3d.viewer.world import KIND_COLOURS, NEEDLE_COLOUR, needle_world

    viewer = open_viewer("rep1-run1", tmp_path, PORT + 3)
    try:
        page = open_page(browser, viewer)
        s, tab = viewer.session, next(iter(viewer.tabs.values()))
        calibrate_and_proceed(page, s)
        wait_until(lambda: s.plan is not None, STEP_S, "the plan from the recorded picks")
        residuals = tab.gui_residuals.image
        assert residuals.shape[0] > residuals.shape[1]  # the views one above the other, full width each
        box = page.locator("canvas").first.bounding_box()
        open_3d(page, tab)
        sources = np.array([p.source_mm for p in viewer.world.placements.values()])
        detectors = np.array([p.centre_mm for p in viewer.world.placements.values()])
        xy_s, xy_d = canvas_xy(tab, sources), canvas_xy(tab, detectors)
        assert np.all((xy_s > 0.0) & (xy_s < 1.0)), xy_s
        assert np.ptp(np.vstack([xy_s, xy_d])[:, 1]) > 0.3, (xy_s, xy_d)  # framed, not a speck at the centre
        assert np.all(xy_s[:, 1] > xy_d[:, 1]), (xy_s, xy_d)  # screen y down: the sources lower
        scene = viewer.server.scene
        needle, ticks = (scene.get_handle_by_name(f"/plan/{k}") for k in ("needle", "ticks"))
        assert tuple(needle.colors.reshape(-1, 3)[0]) == NEEDLE_COLOUR == tuple(ticks.colors.reshape(-1, 3)[0])
        vector = tuple(scene.get_handle_by_name("/plan/target_vector").colors.reshape(-1, 3)[0])
        assert vector not in KIND_COLOURS.values() and vector != NEEDLE_COLOUR
        caption = scene.get_handle_by_name("/calibration/label").position
        plan_xy = canvas_xy(tab, np.vstack([s.plan.entry_world_mm, s.plan.target_world_mm, *needle_world(s)]))
        gap_px = np.min(np.linalg.norm((plan_xy - canvas_xy(tab, caption)) * [box["width"], box["height"]], axis=1))
        assert gap_px > 60.0, (gap_px, caption)
        # The caption (drawn in screen pixels, about CAPTION_CHAR_PX a character) stays on the canvas,
        # never under the control panel at its right.
        label = scene.get_handle_by_name("/calibration/label")
        x = canvas_xy(tab, caption)[0, 0] * box["width"]
        extent = CAPTION_CHAR_PX * len(label.text)
        left, right = (x - extent, x) if label.anchor.endswith("right") else (x, x + extent)
        assert 0.0 < left and right < box["width"], (left, right, box["width"], label.anchor)
        shot(page, "9_overview")
        no_traceback(log)
    finally:
        close_pages(browser)
        viewer.stop()


def test_the_real_wrist_overview_has_every_source_in_frame(browser, log, tmp_path):
    """Issue 19.9 on real-wrist-0002 (a biplane recording): both sources and detectors in frame,
    and every image whole. (Before: cam01's source out of frame.)"""
    viewer = open_viewer("real-wrist-0002", tmp_path, PORT + 4)
    try:
        page = open_page(browser, viewer)
        tab = next(iter(viewer.tabs.values()))
        wait_until(lambda: camera_settled(tab), 30.0, "the picking camera")
        open_3d(page, tab)
        places = list(viewer.world.placements.values())
        sources = np.array([p.source_mm for p in places])
        corners = np.vstack([image_corners(p) for p in places])  # as a person sees each whole X-ray
        for xy in (canvas_xy(tab, sources), canvas_xy(tab, corners)):
            assert np.all((xy > 0.0) & (xy < 1.0)), xy
        shot(page, "9_real_wrist_overview")
        no_traceback(log)
    finally:
        close_pages(browser)
        viewer.stop()


def label_boxes(tab, n: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The labels on view ``n``'s picking plane as drawn: (text, box centre, box size), plane units."""
    from planner3d.viewer.placement import label_size
    from planner3d.viewer.tab import PICK_LABEL_HEIGHT

    out = []
    v = tab.viewports[n]
    kinds = [f"{k}/label" for k in tab.session.kinds] + ["truth_label_entry", "truth_label_target"]
    for key in kinds:
        handle = tab.client.scene.get_handle_by_name(f"/picking/{n}/marks/{key}")
        if handle is None or not handle.visible:
            continue
        text, anchor = handle.text, getattr(handle, "anchor", "center-center")
        size = np.array(label_size(text, PICK_LABEL_HEIGHT))
        centre = np.array(handle.position[:2], dtype=np.float64)
        vertical, horizontal = anchor.split("-")
        centre += [{"left": 0.5, "center": 0.0, "right": -0.5}[horizontal] * size[0], 0.0]
        centre += [0.0, {"top": 0.5, "center": 0.0, "bottom": -0.5}[vertical] * size[1]]
        if np.all(np.abs(centre) < np.array(v.plane_size) / 2):
            out.append((text, centre, size))
    return out


def assert_no_overlap(boxes) -> None:
    from itertools import combinations

    from planner3d.viewer.placement import boxes_overlap

    for (ta, ca, sa), (tb, cb, sb) in combinations(boxes, 2):
        assert not boxes_overlap(ca, sa, cb, sb), (ta, tb, ca, cb)


def test_labels_never_overlap_after_a_score_at_fit_zoom_and_at_x4(browser, log, tmp_path):
    """Issue 19.5: entry, target, the markers and, after scoring, 'true entry' / 'true target': no
    two labels overlap, at fit zoom and zoomed x4 (leader lines where a label had to move away).
    (Before: each label at a fixed corner of its ring: 'entry', 'M4', 'M2', 'target' collided.)"""
    viewer = open_viewer("rep1-run2-trainee", tmp_path, PORT + 5, rehearsal=True)
    try:
        page = open_page(browser, viewer)
        s, tab = viewer.session, next(iter(viewer.tabs.values()))
        truth = s.case.ground_truth
        calibrate_and_proceed(page, s)
        auto_label(page, s)
        true_px = {n: {k: getattr(truth.views[n], f"{k}_px") for k in ("entry", "target")} for n in s.names}
        pick_entry_and_target(page, tab, true_px)
        press(page, "Score attempt")
        wait_until(lambda: s.revealed, STEP_S, "the score and the truth")
        n = s.names[0]
        wait_until(lambda: len(label_boxes(tab, n)) == 8, STEP_S, "eight labels on the first image")
        assert_no_overlap(label_boxes(tab, n))
        assert_no_overlap(label_boxes(tab, s.names[1]))
        shot(page, "5_labels_fit")
        for _ in range(2):
            zoom = tab.viewports[n].zoom
            page.get_by_role("button", name="+", exact=True).first.click(no_wait_after=True)
            wait_until(lambda z=zoom: tab.viewports[n].zoom > z, STEP_S, "the zoom")
        time.sleep(1.0)
        assert tab.viewports[n].zoom == 4.0
        boxes = label_boxes(tab, n)
        assert len(boxes) >= 4 and any(t == "true target" for t, _, _ in boxes)
        assert_no_overlap(boxes)
        shot(page, "5_labels_x4")
        no_traceback(log)
    finally:
        close_pages(browser)
        viewer.stop()


@pytest.mark.parametrize("size", [(1600, 1000), (1280, 720)])
def test_each_xray_is_as_large_as_the_canvas_lets_two_whole_images_be(browser, log, tmp_path, size):
    """Issue 19.9: at fit zoom the two X-rays side by side fill the canvas's binding dimension, less
    their gap (before: 560 px of a possible 578 at 1600 x 1000, the fit's margins 2-3 %)."""
    from planner3d.viewer.tab import PLANE_GAP

    viewer = open_viewer("rep1-run1", tmp_path, PORT + 6)
    try:
        page = open_page(browser, viewer, size)
        tab = next(iter(viewer.tabs.values()))
        wait_until(lambda: camera_settled(tab), STEP_S, "the picking camera")
        box = page.locator("canvas").first.bounding_box()
        for n in viewer.session.names:
            v = tab.viewports[n]
            w, h = v.image_size
            ends = np.array([canvas_from_pixel(page, tab, n, (x, (h - 1) / 2)) for x in (-0.5, w - 0.5)])
            shown = float(np.linalg.norm(ends[1] - ends[0]))
            plane_w, plane_h = v.plane_size
            largest = min(box["width"] / (2.0 + PLANE_GAP / plane_w), box["height"] * plane_w / plane_h)
            assert shown > 0.985 * largest, (n, shown, largest, box)
        shot(page, f"9_xrays_fit_{size[0]}x{size[1]}")
        no_traceback(log)
    finally:
        close_pages(browser)
        viewer.stop()


def test_set_the_arm_opens_when_the_step_strip_highlights_it(browser, log, tmp_path):
    """Issue 19.9: once planned, the step strip highlights "4 set the arm" and its section is open,
    the dial table visible without a click (before: the section stayed collapsed)."""
    viewer = open_viewer("rep1-run1", tmp_path, PORT + 7)
    try:
        page = open_page(browser, viewer)
        s = viewer.session
        calibrate_and_proceed(page, s)
        wait_until(lambda: s.plan is not None and s.step() == 3, STEP_S, "the plan, step 4 highlighted")
        dial = page.get_by_text("Dial each joint", exact=False).first
        dial.wait_for(state="visible")
        dial.scroll_into_view_if_needed()
        assert dial.is_visible()
        shot(page, "9_set_the_arm_open")
        no_traceback(log)
    finally:
        close_pages(browser)
        viewer.stop()
