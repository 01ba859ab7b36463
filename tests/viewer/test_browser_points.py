"""Issue 19.8 in a real browser: the points mode on the real case real-wrist-0002 (1760 x 1760
biplane X-rays), driven as a person would (clicks on the images where a pixel shows, buttons by
their labels); screenshots in tests/artifacts/points_*.png. The oracle for the beads is
``planner3d markers`` (its matched beads), for the curve the session's own epipolar curve.

Each test failed on the viewer before its fix: a click 5 image px off a bead (under two screen px
at fit zoom) asked for "Confirm moved picks"; a point forced onto the curve read 0.00 / 0.00;
the table's cells wrapped to four lines; "New point" made P3 while P2 was empty.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.viewer.app import PlannerViewer
from planner3d.viewer.points import BEAD_SNAP_RADIUS_PX

from .conftest import (
    ARTIFACTS,
    COMPUTE_S,
    STEP_S,
    TAB_S,
    camera_settled,
    canvas_from_pixel,
    click_pixel,
    new_page,
    press,
    shot,
    wait_until,
)

CASE = assets_dir() / "cases" / "real-wrist-0002"


@pytest.fixture(autouse=True)
def pages_closed(browser):
    """Every page a test opened is closed after it (a page left open would reconnect to the next
    test's viewer on the same port, as a second tab)."""
    yield
    for context in browser.contexts:
        context.close()


@pytest.fixture
def viewer(log):
    v = PlannerViewer(load_case(CASE), port=8750)
    yield v
    v.stop()


def open_points(browser, viewer, size):
    page = new_page(browser, size)
    page.goto(viewer.url)
    tab = wait_until(lambda: next(iter(viewer.tabs.values()), None), TAB_S, "the tab")
    page.get_by_text("2 · Pick").first.wait_for()
    wait_until(lambda: camera_settled(tab), STEP_S, "the picking camera")
    return page, tab


def off_curve_click(session, view: str, near_px, offset_px: float) -> np.ndarray:
    """A pixel ``offset_px`` across the other view's curve of P1, near ``near_px``, far from every bead."""
    curve = session.picks.curve(view, "P1")
    i = int(np.argmin(np.linalg.norm(curve - near_px, axis=1)))
    tangent = curve[min(i + 1, len(curve) - 1)] - curve[max(i - 1, 0)]
    normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
    centres = session.beads().detections[view].centres_px
    for shift in np.arange(0.0, 200.0, 10.0):  # along the curve until no bead is near
        along = tangent / np.linalg.norm(tangent) * shift
        for side in (1.0, -1.0):
            click = curve[i] + along + side * offset_px * normal
            if np.min(np.linalg.norm(centres - click, axis=1)) > 3 * BEAD_SNAP_RADIUS_PX:
                return click
    raise AssertionError("no pixel off the curve far from every bead")


def cell_lines(page) -> list[tuple[str, float]]:
    """Each cell of the points table but the names': (its text, its height in lines of its font)."""
    table = page.locator("table").filter(has_text="P1").first
    table.scroll_into_view_if_needed()
    return table.evaluate(
        """t => [...t.querySelectorAll('td')].filter(td => td.colSpan < 3).map(td => {
            const s = getComputedStyle(td);
            const line = parseFloat(s.lineHeight) || 1.2 * parseFloat(s.fontSize);
            return [td.innerText, td.getBoundingClientRect().height / line];
        })"""
    )


def test_a_bead_a_few_pixels_off_needs_no_confirmation_and_a_point_forced_onto_the_curve_says_so(browser, viewer, log):
    """Item 8, a and b, at 1600 x 1000: the move is judged in screen pixels (a click 5 image px off a
    bead is under two screen px at fit zoom: no confirmation), while a point the curve snap moves
    far still asks; its residuals read "on the curve by construction", not 0.00 / 0.00."""
    page, tab = open_points(browser, viewer, (1600, 1000))
    s = viewer.session
    a, b = s.names
    beads = s.beads(timeout_s=COMPUTE_S)
    match = next(m for m in beads.matched if all(300 < v < 1460 for n in (a, b) for v in m.px[n]))
    ends = np.array([canvas_from_pixel(page, tab, a, (x, 880.0)) for x in (380.0, 1380.0)])
    scale = 1000.0 / np.linalg.norm(ends[1] - ends[0])  # image px per screen px, from where they show
    assert 2.0 < scale < 5.0, scale  # 1760 px on a canvas about 560 px wide
    click_pixel(page, tab, a, match.px[a] + [4.0, -3.0])
    wait_until(lambda: getattr(s.picks.get(a, "P1"), "feature", None) == "bead", STEP_S, "the pick on its bead")
    assert s.picks.get(a, "P1").moved_px > 4.5
    assert s.unconfirmed == {}, s.unconfirmed
    assert s.why_not("confirm") is not None
    shot(page, "1_bead_a_few_px_off_no_confirmation", "points")
    # In the other image, a click 60 px across the curve, far from every bead: put on the curve.
    click = off_curve_click(s, b, match.px[b], 60.0)
    click_pixel(page, tab, b, click)
    wait_until(lambda: s.points()[0].world_mm is not None, STEP_S, "the point triangulated")
    pick = s.picks.get(b, "P1")
    assert pick.curve_px is not None and pick.moved_px > 50.0
    assert (b, "P1") in s.unconfirmed  # far on the screen too: asked
    page.get_by_text("on the curve by construction").first.wait_for()
    assert "0.00 · reproj" not in tab.gui_points.content
    page.locator("table").filter(has_text="P1").first.scroll_into_view_if_needed()
    shot(page, "2_forced_onto_the_curve_says_so", "points")
    assert tab.image_px_per_screen_px(a) == pytest.approx(scale, rel=0.02)  # what the tab tells the session
    assert "Traceback" not in log.text.getvalue()


@pytest.mark.parametrize("size", [(1600, 1000), (1280, 720)])
def test_the_points_table_is_legible_and_new_point_reuses_the_empty_one(browser, viewer, log, size):
    """Item 8, c and d: every cell of the points table on one line at 1600 x 1000 and 1280 x 720, and
    none cut off; "New point" while the next point (P2) is still empty selects it, no P3."""
    page, tab = open_points(browser, viewer, size)
    s = viewer.session
    a, b = s.names
    beads = s.beads(timeout_s=COMPUTE_S)
    match = next(m for m in beads.matched if all(300 < v < 1460 for n in (a, b) for v in m.px[n]))
    for n in (a, b):
        click_pixel(page, tab, n, match.px[n] + [2.0, 1.0])
        wait_until(lambda n=n: s.picks.get(n, "P1") is not None, STEP_S, f"the pick in {n}")
    wait_until(lambda: tab.kind == "P2", STEP_S, "the next point selected")
    version = s.version
    press(page, "New point")
    wait_until(lambda: s.version > version, STEP_S, "New point handled")
    wait_until(lambda: tab.kind == "P2", STEP_S, "P2 still selected")
    assert s.kinds == ("P1", "P2"), s.kinds
    page.get_by_text(f"{s.points()[0].world_mm[0]:.2f}", exact=False).first.wait_for()
    lines = cell_lines(page)
    assert len(lines) >= 6, lines
    wrapped = [(text, n) for text, n in lines if n > 1.5]
    assert not wrapped, wrapped
    table = page.locator("table").filter(has_text="P1").first
    fits = table.evaluate("t => t.getBoundingClientRect().right <= t.parentElement.getBoundingClientRect().right + 1")
    assert fits, "the table runs past the panel"
    shot(page, f"3_table_{size[0]}x{size[1]}", "points")
    table.screenshot(path=str(ARTIFACTS / f"points_3_table_only_{size[0]}x{size[1]}.png"))
    assert "Traceback" not in log.text.getvalue()
