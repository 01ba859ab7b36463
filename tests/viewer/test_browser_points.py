"""The viewer on a real pre-calibrated case in a real browser (Debian's chromium driven by Playwright).

real-wrist-0002: two real 1760 x 1760 biplane X-rays, XMALab's calibration, no arm. By clicks
in the 2D picking layout: one bead a few pixels off in each image (snapped onto the detector's
centre), the point in the points panel, the CSV exported. The oracle for the clicks is
``planner3d markers``'s matched bead (the detector and the epipolar match, not the viewer); the
server's log must stay free of tracebacks. Screenshots go to tests/artifacts/ (look at them).
"""

from __future__ import annotations

import csv
import io
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from playwright import sync_api

from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.viewer.app import PlannerViewer
from planner3d.viewer.placement import screen_from_world
from planner3d.viewer.tab import PICKING_ORIGIN, plane_centre

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run", "--enable-unsafe-swiftshader"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"


class Tee(io.TextIOBase):
    def __init__(self, stream) -> None:
        self.stream, self.text = stream, io.StringIO()

    def write(self, s: str) -> int:
        self.text.write(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()


def wait_until(condition, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def click_pixel(page, tab, view: str, pixel) -> None:
    """Click where raw pixel ``pixel`` of ``view`` shows on this tab's canvas."""
    camera = tab.client.camera
    v = tab.viewports[view]
    local = v.local_from_pixel(np.asarray(pixel, dtype=np.float64)[np.newaxis])[0]
    X = plane_centre(tab.session.names.index(view), v.plane_size) + [local[0], local[1], 0.0]
    sx, sy = screen_from_world(camera.position, camera.wxyz, camera.fov, camera.aspect, X[np.newaxis])[0]
    box = page.locator("canvas").first.bounding_box()
    assert 0.0 < sx < 1.0 and 0.0 < sy < 1.0, (sx, sy)
    page.mouse.click(box["x"] + sx * box["width"], box["y"] + sy * box["height"])


def camera_settled(tab) -> bool:
    try:
        return np.linalg.norm(tab.client.camera.look_at - PICKING_ORIGIN) < 1.0 and abs(tab.client.camera.position[2] - PICKING_ORIGIN[2]) > 100
    except AssertionError:
        return False


def shot(page, name: str) -> None:
    time.sleep(1.5)  # labels and textures reach the canvas a moment after the server sent them
    page.screenshot(path=str(ARTIFACTS / f"realview_{name}.png"))


def distance_to_polyline(point, polyline) -> float:
    a, b = polyline[:-1], polyline[1:]
    t = np.clip(np.einsum("ij,ij->i", point - a, b - a) / np.maximum(np.einsum("ij,ij->i", b - a, b - a), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * (b - a) - point, axis=1)))


@pytest.fixture(scope="module")
def log():
    tee = Tee(sys.stderr)
    sys.stderr = tee
    yield tee
    sys.stderr = tee.stream


def test_pick_one_bead_in_each_real_image_see_it_triangulated_and_export_csv(log, tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: .ci/install installs Debian's chromium for this test")
    ARTIFACTS.mkdir(exist_ok=True)
    viewer = PlannerViewer(load_case(assets_dir() / "cases" / "real-wrist-0002"), port=8690)
    s = viewer.session
    try:
        with sync_api.sync_playwright() as playwright:
            browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            start = time.monotonic()
            page.goto(viewer.url)
            tab = wait_until(lambda: next(iter(viewer.tabs.values()), None), 30.0, "the tab's websocket connection")
            page.get_by_text("2 · Pick").first.wait_for(timeout=30000)
            print(f"\nreal 1760 x 1760 case: tab built {time.monotonic() - start:.2f} s after page load")
            wait_until(lambda: camera_settled(tab), 20.0, "the picking camera")
            shot(page, "1_opened")
            beads = s.beads(timeout_s=60.0)
            a, b = s.names
            # A bead well inside both images, matched by ``planner3d markers`` (the detector, the epipolar match).
            match = next(m for m in beads.matched if all(200 < v < 1560 for n in (a, b) for v in m.px[n]))
            click_pixel(page, tab, a, match.px[a] + [2.5, -2.0])
            wait_until(lambda: s.picks.get(a, "P1") is not None and s.picks.get(a, "P1").feature == "bead", 30.0, "the first pick snapped to its bead")
            assert np.linalg.norm(s.picks.get(a, "P1").point_px - match.px[a]) < 0.5
            curve = s.picks.curve(b, "P1")
            assert distance_to_polyline(match.px[b], curve) < 1.5  # the curve passes through the bead in the other image
            wait_until(lambda: tab.client.scene.get_handle_by_name(f"/picking/{b}/marks/P1/curve") is not None, 10.0, "the curve drawn")
            shot(page, "2_bead_in_one_view_curve_in_the_other")
            for _ in range(2):  # shift+click zooms the other image in about its bead (x4): the curve through it, magnified
                page.keyboard.down("Shift")
                click_pixel(page, tab, b, match.px[b])
                page.keyboard.up("Shift")
            wait_until(lambda: tab.viewports[b].zoom == 4.0, 10.0, "the zoom about the bead")
            assert tab.viewports[a].zoom == 1.0 and s.picks.get(b, "P1") is None  # a zoom is no pick, and only its image zooms
            shot(page, "2b_other_view_zoomed_about_its_bead")
            click_pixel(page, tab, b, match.px[b] + [-2.0, 2.5])
            wait_until(lambda: s.points()[0].world_mm is not None, 30.0, "the point triangulated")
            point = s.points()[0]
            np.testing.assert_allclose(point.world_mm, match.world_mm, atol=1e-6)
            page.get_by_text(", ".join(f"{v:.2f}" for v in point.world_mm)).first.wait_for(timeout=15000)  # in the points panel
            shot(page, "3_point_in_the_panel")
            folder = page.get_by_role("textbox").nth(1)  # the panel's text fields: Name, Folder
            folder.fill(str(tmp_path))
            folder.press("Enter")
            page.get_by_role("button", name="Export CSV", exact=True).click(timeout=10000)
            page.get_by_text("Wrote 1 point").first.wait_for(timeout=15000)
            written = list(tmp_path.glob("real-wrist-0002-points-*.csv"))
            assert len(written) == 1
            rows = list(csv.DictReader(written[0].open()))
            assert [r["name"] for r in rows] == ["P1"]
            np.testing.assert_allclose([float(rows[0][k]) for k in ("x_mm", "y_mm", "z_mm")], match.world_mm, atol=1e-3)
            shot(page, "4_exported")
            with page.expect_download(timeout=15000) as download:  # viser's send_file_download
                page.get_by_role("button", name="Download CSV", exact=True).click(timeout=10000)
            assert Path(download.value.path()).read_text() == written[0].read_text()
            page.get_by_role("button", name="3D", exact=True).click()
            wait_until(lambda: not camera_settled(tab), 15.0, "the 3D camera")
            shot(page, "5_3d_sources_frusta_point")
            browser.close()
    finally:
        viewer.stop()
    assert "Traceback" not in log.text.getvalue()
