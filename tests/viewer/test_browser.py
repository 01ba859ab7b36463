"""End to end in a real browser: Debian's chromium driven by Playwright, against a live viewer.

The test loads the page, waits for the websocket connection, checks the workflow panel, points the
client's camera down the 0deg C-arm source, computes where a chosen image pixel appears on the
canvas from ``client.camera`` (position, orientation, field of view, aspect), clicks there and
checks that the server registered a pick at that pixel. A screenshot goes to tests/artifacts/.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
from playwright import sync_api

from planner3d.io.case import load_case
from planner3d.viewer.app import PlannerViewer
from planner3d.viewer.placement import look_from, screen_from_world, world_from_pixel

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run", "--enable-unsafe-swiftshader",
]  # fmt: skip
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


def wait_until(condition, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def viewer(case_folder, tmp_path_factory):
    v = PlannerViewer(load_case(case_folder), port=8660, history_path=tmp_path_factory.mktemp("db") / "r.sqlite")
    v.calibrate()
    v.proceed()
    yield v
    v.stop()


@pytest.fixture(scope="module")
def page(viewer):
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: .ci/install installs Debian's chromium for this test")
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1100, "height": 750})
        page.goto(viewer.url)
        yield page
        browser.close()


def test_click_on_the_canvas_picks_the_pixel_under_it(viewer, page):
    client = wait_until(lambda: next(iter(viewer.server.get_clients().values()), None), 30.0, "the browser's websocket connection")
    for heading in ("1 · Calibration", "2 · Targeting", "3 · Plan"):
        page.get_by_text(heading).first.wait_for(timeout=30000)
    # After Proceed: the targeting tools, and the plan made from the case's recorded picks.
    page.get_by_text("Snap to epipolar curve").first.wait_for(timeout=30000)
    page.get_by_text("Insertion depth").first.wait_for(timeout=30000)

    viewer.camera_preset(client, "source 0deg")
    placement = viewer.placements["0deg"]
    _, wxyz = look_from(placement.source_mm, placement.centre_mm, placement.R_world_image[:, 1])

    def settled() -> bool:
        """The client's echoed camera is at the preset, and has stayed there for 0.5 s."""
        for _ in range(10):
            camera = client.camera
            if np.linalg.norm(camera.position - placement.source_mm) > 1.0 or abs(abs(camera.wxyz @ wxyz) - 1.0) > 1e-6:
                return False
            time.sleep(0.05)
        return True

    wait_until(settled, 15.0, "the camera preset to reach the browser")
    camera = client.camera
    pixel = np.array([560.0, 470.0])
    X = world_from_pixel(placement, pixel[np.newaxis])[0]
    sx, sy = screen_from_world(camera.position, camera.wxyz, camera.fov, camera.aspect, X[np.newaxis])[0]
    box = page.locator("canvas").first.bounding_box()
    assert 0.05 < sx < 0.6 and 0.05 < sy < 0.95  # left of the panel
    viewer.last_pick = None
    page.mouse.click(box["x"] + sx * box["width"], box["y"] + sy * box["height"])
    view, kind, picked = wait_until(lambda: viewer.last_pick, 20.0, "the server to register the click")
    assert view == "0deg" and kind in viewer.session.kinds
    assert np.linalg.norm(picked - pixel) < 1.5, (picked, pixel)

    ARTIFACTS.mkdir(exist_ok=True)
    time.sleep(1.0)
    page.screenshot(path=str(ARTIFACTS / "viewer_pick.png"))
