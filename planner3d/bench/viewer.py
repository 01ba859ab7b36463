"""``planner3d bench viewer``: the viewer's speed on the bundled default case, next to issue 13's targets.

- *Proceed* (server side): marker candidates, the recorded picks with their feature snaps, the
  plan, every tab redrawn. Target ≤ 1 s.
- *first X-ray visible* (in Debian's chromium, headless, if installed): from page load until the
  left picking image shows on the canvas. Target ≤ 3 s.
- *pick → curve* (server side): a click's pixel -> the pick with its curve snap, and its epipolar
  curve drawn in the other image of a connected tab (the feature snap and the re-plan follow).
  Target ≤ 50 ms. Also shown: the whole pick (feature snap, re-plan, redraw).

The picks are the case's expert picks moved by up to 2 px, alternating between views and kinds.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from planner3d.io.case import load_case

TARGETS_S = {"Proceed": 1.0, "first X-ray visible": 3.0, "pick -> curve": 0.050}
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--enable-unsafe-swiftshader"]


def _line(name: str, times_s: list[float]) -> str:
    ms = 1e3 * np.asarray(times_s)
    target = TARGETS_S.get(name)
    verdict = (
        ""
        if target is None
        else f"  target ≤ {1e3 * target:.0f} ms: {'met' if np.percentile(ms, 95) <= 1e3 * target else 'MISSED'}"
    )
    return f"  {name:<28} median {np.median(ms):7.1f}  p95 {np.percentile(ms, 95):7.1f}  max {ms.max():7.1f} ms (n={len(ms)}){verdict}"


def run(quick: bool = False) -> int:
    from planner3d.viewer.app import PlannerViewer
    from planner3d.viewer.default_case import default_case_folder

    case = load_case(default_case_folder())
    figures: dict[str, list[float]] = {
        "Proceed": [],
        "first X-ray visible": [],
        "pick -> curve": [],
        "whole pick (snap, plan, draw)": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        viewer = PlannerViewer(case, port=8790, history_path=Path(tmp) / "bench.sqlite")
        try:
            session = viewer.session
            with _browser(viewer) as page:
                if page is not None:  # the case just opened, as a surgeon loads the page
                    figures["first X-ray visible"] = [first_xray_s(viewer, page) for _ in range(1 if quick else 3)]
                session.calibrate()  # Proceed then waits for what is still being prepared, if anything
                for _ in range(1 if quick else 3):
                    session.picks = None
                    start = time.perf_counter()
                    session.proceed()
                    figures["Proceed"].append(time.perf_counter() - start)
                figures["pick -> curve"], figures["whole pick (snap, plan, draw)"] = measure_picks(
                    viewer, 10 if quick else 40
                )
        finally:
            viewer.stop()
    print(f"planner3d bench viewer: {case.name} ({case.title}), server side unless said")
    for name, times in figures.items():
        print(_line(name, times) if times else f"  {name:<28} not measured (no {CHROMIUM})")
    return 0


class _browser:
    """A headless chromium page on the viewer (None if chromium or playwright is missing)."""

    def __init__(self, viewer) -> None:
        self.viewer = viewer

    def __enter__(self):
        try:
            from playwright import sync_api
        except ImportError:
            return None
        if not Path(CHROMIUM).exists():
            return None
        self._playwright = sync_api.sync_playwright().start()
        self._browser = self._playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        self.page = self._browser.new_page(viewport={"width": 1600, "height": 1000})
        return self.page

    def __exit__(self, *exc) -> None:
        if getattr(self, "_browser", None) is not None:
            self._browser.close()
            self._playwright.stop()


def first_xray_s(viewer, page) -> float:
    """Seconds from page load until the left picking image's centre is drawn on the canvas."""
    start = time.monotonic()
    page.goto(viewer.url)
    while time.monotonic() - start < 30.0:
        canvas = page.locator("canvas").first
        box = canvas.bounding_box() if canvas.count() else None
        if box is not None:
            # the left image's centre: a quarter of the canvas across, half down (the picking layout)
            import cv2

            shot = page.screenshot(
                clip={
                    "x": box["x"] + 0.25 * box["width"] - 20,
                    "y": box["y"] + 0.5 * box["height"] - 20,
                    "width": 40,
                    "height": 40,
                }
            )
            pixels = cv2.imdecode(np.frombuffer(shot, np.uint8), cv2.IMREAD_GRAYSCALE)
            if pixels is not None and pixels.mean() > 60:  # the X-ray's bright field, not the dark background
                return time.monotonic() - start
        time.sleep(0.05)
    return float("nan")


def measure_picks(viewer, repeats: int) -> tuple[list[float], list[float]]:
    """Time each pick until its curve is drawn (the first announcement), and until everything is done."""
    session = viewer.session
    rng = np.random.default_rng(0)
    expert = {(p.view, p.kind): np.array(p.clicked_px) for p in session.picks.picks()}
    keys = [k for k in expert if k[1] in ("entry", "target", "M1")]
    marks: dict[str, float] = {}

    def listener(changed: frozenset[str]) -> None:
        if any(c.startswith("kind:") for c in changed) and "first" not in marks:
            marks["first"] = time.perf_counter()

    session.subscribe(listener)
    curve, whole = [], []
    for i in range(repeats):
        view, kind = keys[i % len(keys)]
        marks.clear()
        start = time.perf_counter()
        session.pick(view, kind, expert[(view, kind)] + rng.uniform(-2.0, 2.0, 2))
        end = time.perf_counter()
        curve.append(marks["first"] - start)  # the viewer's listener (subscribed first) has drawn the curve by then
        whole.append(end - start)
    return curve, whole
