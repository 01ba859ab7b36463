"""Issue 19 in a real browser: what the surgeon and the trainee read is safe, fair and legible.

Each test drives the viewer as a person would (Debian's chromium through Playwright; the panel's
buttons by their labels) and checks what the page shows, with a screenshot of each step in
tests/artifacts/ (``legible_*.png``). Waits are on conditions (what the page or the session
shows), each with its budget. The server's log must stay free of tracebacks.
"""

from __future__ import annotations

import io
import sys
import time
from pathlib import Path

import pytest

from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.simulate.library import VERIFIED_CASE
from planner3d.viewer.app import PlannerViewer

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run"]
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"
CASES = assets_dir() / "cases"
#: Ports of this file's viewers (viser moves on to the next free one when taken).
PORT = 8730


class Tee(io.TextIOBase):
    """stderr kept as well as shown: the server's log."""

    def __init__(self, stream) -> None:
        self.stream, self.text = stream, io.StringIO()

    def write(self, s: str) -> int:
        self.text.write(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()


def wait_until(condition, timeout_s: float, what: str):
    """The condition's first truthy value, polled every 50 ms, within ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def log():
    tee = Tee(sys.stderr)
    sys.stderr = tee
    yield tee
    sys.stderr = tee.stream


@pytest.fixture(scope="module")
def browser():
    from playwright import sync_api

    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: .ci/install installs Debian's chromium for this test")
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_api.sync_playwright() as playwright:
        b = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def open_viewer(name: str, tmp_path, port: int, **options) -> PlannerViewer:
    return PlannerViewer(load_case(CASES / name), port=port, history_path=tmp_path / "r.sqlite", **options)


def open_page(browser, viewer, size=(1600, 1000)):
    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
    page.goto(viewer.url)
    wait_until(lambda: viewer.tabs, 30.0, "the tab's websocket connection")
    page.get_by_text("1 · Calibrate").first.wait_for(timeout=30000)
    return page


def button(page, label: str):
    return page.get_by_role("button", name=label, exact=True).first


def press(page, label: str) -> None:
    button(page, label).click(timeout=20000, no_wait_after=True)


def shot(page, name: str) -> str:
    time.sleep(1.0)  # labels and textures reach the canvas a moment after the server sent them
    path = str(ARTIFACTS / f"legible_{name}.png")
    page.screenshot(path=path)
    return path


def calibrate_and_proceed(page, session) -> None:
    press(page, "Calibrate")
    wait_until(lambda: session.calibration is not None, 180.0, "the calibration")
    page.get_by_text("PASS").first.wait_for(timeout=30000)
    press(page, "Proceed to targeting")
    wait_until(lambda: session.picks is not None, 60.0, "targeting")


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
        wait_until(lambda: s.plan is not None, 60.0, "the plan from the recorded picks")
        page.get_by_text("Insertion depth").first.wait_for(timeout=30000)
        page.get_by_text("5 · Verify").first.click()
        verify = button(page, "Verify (verify images)")
        wait_until(verify.is_enabled, 20.0, "the Verify button enabled")
        shot(page, "11_verify_enabled")
        verify.click(no_wait_after=True)
        wait_until(lambda: s.verification is not None, 120.0, "the verification")
        result = page.get_by_text("predicted miss at the target").first
        result.wait_for(timeout=30000)
        result.scroll_into_view_if_needed()
        shot(page, "11_verified")
        no_traceback(log)
    finally:
        viewer.stop()
