"""Issue 19 in a real browser: what the surgeon reads is safe (items 1, 2, 6, 7, 10).

Driven as a person would (buttons by their labels, clicks on the images where a pixel shows, text
typed into the fields); each step's screenshot goes to tests/artifacts/safety_*.png. Each test
fails on the viewer before its fix: the texts it waits for were not on the screen then.
The browser helpers are conftest.py's.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from planner3d.io.case import load_case
from planner3d.viewer.app import PlannerViewer

from .conftest import camera_settled, click_pixel, new_page, press, wait_until
from .conftest import shot as conftest_shot


def shot(page, name: str) -> None:
    conftest_shot(page, name, prefix="safety")


@pytest.fixture(scope="module")
def viewer(case_folder, tmp_path_factory, log):
    """rep1-run1 with its expert's picks."""
    v = PlannerViewer(load_case(case_folder), port=8670, history_path=tmp_path_factory.mktemp("db") / "r.sqlite")
    yield v
    v.stop()


@pytest.fixture(scope="module")
def first(browser, viewer):
    """One tab kept for the tests (a new tab under load takes half a minute)."""
    known: set[int] = set()
    page, tab = open_patiently(browser, viewer, known)
    yield page, tab, known
    page.close()


def open_patiently(browser, viewer, known: set[int]):
    """``open_tab`` with two minutes for the page (the machine is shared)."""
    page = new_page(browser)
    page.goto(viewer.url)
    tab = wait_until(lambda: next((t for i, t in viewer.tabs.items() if i not in known), None), 120.0, "the tab")
    known.add(tab.client.client_id)
    page.get_by_text("1 · Calibrate").first.wait_for(timeout=120000)
    return page, tab


def visible(page, text: str, timeout_s: float = 30.0) -> bool:
    try:
        page.get_by_text(text).first.wait_for(state="visible", timeout=1000 * timeout_s)
        return True
    except Exception:  # noqa: BLE001 - playwright's timeout: the text is not there
        return False


def test_disabled_controls_say_why_and_a_stale_refusal_goes(first, viewer, log):
    """Items 6 and 7: before calibrating, Proceed says "calibrate first" without hovering; a click
    on the image is refused with a reason, which is gone once targeting."""
    page, tab, _ = first
    s = viewer.session
    assert visible(page, "calibrate first")  # under "Proceed to targeting"
    assert page.get_by_role("button", name="Proceed to targeting").first.is_disabled()
    s.run("pick", lambda: s.pick(s.names[0], "entry", (300.0, 300.0), by=tab.id), by=tab.id)
    assert visible(page, "calibrate and proceed to targeting before picking")
    shot(page, "1_before_calibrating")
    press(page, "Calibrate")
    wait_until(lambda: s.calibration is not None, 180.0, "the calibration")
    press(page, "Proceed to targeting")
    wait_until(lambda: s.plan is not None, 120.0, "the plan")
    assert visible(page, "Set the arm:")
    time.sleep(2.0)
    assert page.get_by_text("before picking").count() == 0 or not page.get_by_text("before picking").first.is_visible()
    shot(page, "2_targeting_no_stale_message")
    assert "Traceback" not in log.text.getvalue()


def test_a_flagged_plan_gives_no_angles_to_dial(first, viewer, log):
    """Item 1: a target click far from any feature ("check picks"): the arm section says the plan
    is not settable and shows no target angles; the 3D planned arm is hidden; undone, all is back."""
    page, tab, _ = first
    s = viewer.session
    wait_until(lambda: s.plan is not None, 120.0, "the plan")
    wait_until(lambda: camera_settled(tab), 60.0, "the picking camera")
    assert visible(page, "Dial each joint")  # the section opened itself when planned
    tab.set_kind("target")
    far = np.asarray(s.case.selections[s.names[0]].target) + [150.0, 120.0]
    count = s.pick_count
    click_pixel(page, tab, s.names[0], far)
    wait_until(lambda: s.pick_count > count and s.plan is not None and s.result.stage == "plan", 120.0, "re-plan")
    assert s.verdict().status != "reachable"
    assert visible(page, "NOT SETTABLE")
    assert not viewer.world.arm_plan[0].visible
    dial = tab.gui_dial.content
    assert "θ1</td><td style='padding:0 8px'>–" in dial  # no target angle
    shot(page, "3_flagged_plan_not_settable")
    press(page, "Undo")
    wait_until(lambda: s.verdict().status == "reachable", 120.0, "the plan back")
    assert visible(page, "Dial each joint")


def test_a_mistyped_imaging_angle_asks_for_confirmation(first, viewer, log):
    """Item 2: θ1 typed as "-0": refused with the old and the new value, the plan unchanged; after
    "Confirm new angles" the plan shows the angles it used."""
    page, tab, _ = first
    s = viewer.session
    wait_until(lambda: s.plan is not None and s.verdict().status == "reachable", 120.0, "the plan")
    before = s.theta_imaging.copy()
    boxes = page.get_by_role("textbox")
    field = next(boxes.nth(i) for i in range(boxes.count()) if boxes.nth(i).input_value() == f"{before[0]:g}")
    field.fill("-0")
    field.press("Enter")
    press(page, "Submit angles")
    assert visible(page, f"θ1 {before[0]:.1f}° -> -0.0°")
    assert s.theta_imaging[0] == before[0]
    shot(page, "4_angle_change_asks")
    press(page, "Confirm new angles")
    wait_until(lambda: s.theta_imaging[0] == 0.0 and s.result.stage == "plan", 120.0, "the new angles planned")
    assert visible(page, "Planned with the imaging angles θ1 -0.0°") or visible(page, "θ1 0.0°", 5.0)
    shot(page, "5_angle_confirmed_plan_shows_it")
    s.set_joint_angles(list(before), confirmed=True)


def test_a_change_in_another_tab_is_announced(browser, first, viewer, log):
    """Item 10: a pick made in tab B tells tab A at once that the shared session changed."""
    page_a, tab_a, known = first
    page_b, tab_b = open_patiently(browser, viewer, known)
    s = viewer.session
    wait_until(lambda: camera_settled(tab_b), 60.0, "tab B's picking camera")
    tab_b.set_kind("entry")
    count = s.pick_count
    click_pixel(page_b, tab_b, s.names[1], np.asarray(s.case.selections[s.names[1]].entry) + [0.4, 0.0])
    wait_until(lambda: s.pick_count > count, 30.0, "tab B's click")
    assert visible(page_a, "another tab changed the shared session: entry picked")
    assert page_b.get_by_text("another tab changed").count() == 0
    shot(page_a, "6_tab_a_told_of_tab_b")
    assert "Traceback" not in log.text.getvalue()
    page_b.close()
