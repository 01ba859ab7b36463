"""The viewer's fixtures: a synthetic calibrated stereo pair, and the browser tests' helpers.

The stereo pair: two C-arm views from the simulator's nominal C-arm model (2 x 2 binned images),
each with an image-intensifier distortion, and target images with dark blobs where the entry,
target and wrist markers project, so that feature snapping and patch matching have something to find.

The browser (test_browser*.py): Debian's chromium through Playwright, the server's log kept
(``log``), and one budget for every wait, measured on a loaded 2-core machine: a wait ends as soon
as its condition holds, the budget only bounds a failure. Each wait's time is kept in ``WAITED``.
"""

from __future__ import annotations

import io
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_projection
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.viewer.tab import PICKING_FOV_RAD, PICKING_ORIGIN

WIDTH, HEIGHT = 640, 512
PIXEL_MM = 0.61  # 1280 x 1024 at 0.305 mm, binned 2 x 2


def nominal_projection(orbital_deg: float, lateral_mm: float) -> np.ndarray:
    """The simulator's nominal C-arm camera, for a 2 x 2 binned image."""
    geometry = CArmGeometry(pixel_mm=PIXEL_MM, width_px=WIDTH, height_px=HEIGHT)
    return carm_projection(geometry, CArmPose(orbital_deg, lateral_mm))


def project_opencv(P: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Corrected pixels (N, 2) of world points through OpenCV's projectPoints (an independent oracle)."""
    K, R, C = decompose_projection(P)
    rvec = cv2.Rodrigues(R)[0]
    image_points, _ = cv2.projectPoints(np.asarray(X, np.float64).reshape(-1, 1, 3), rvec, -R @ C, K, None)
    return image_points.reshape(-1, 2)


@dataclass(frozen=True, eq=False)
class StereoScene:
    views: dict[str, ViewCalibration]
    images: dict[str, np.ndarray]
    points_world: dict[str, np.ndarray]  # kind -> (3,) mm
    raw_px: dict[str, dict[str, np.ndarray]]  # view -> kind -> (2,) raw px (through OpenCV + distortion)
    marker_ids: tuple[str, ...]


def blob_image(centres: list[np.ndarray], radii: list[float], seed: int) -> np.ndarray:
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH].astype(np.float64)
    image = np.full((HEIGHT, WIDTH), 190.0) - 20.0 * (x / WIDTH)
    for (cx, cy), r in zip(centres, radii):
        image -= 130.0 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * r**2))
    image += np.random.default_rng(seed).normal(0.0, 1.5, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


@pytest.fixture(scope="session")
def stereo() -> StereoScene:
    P = {"0deg": nominal_projection(0.0, 0.0), "20deg": nominal_projection(20.0, 40.0)}
    distortion = {
        "0deg": IntensifierDistortion((322.0, 250.0), 250.0, (0.04, 0.01, 0.0), (0.01, 0.0), (0.3, -0.2)),
        "20deg": IntensifierDistortion((317.0, 258.0), 250.0, (0.05, 0.0, 0.0), (-0.008, 0.0), (-0.2, 0.1)),
    }
    views = {name: ViewCalibration(P[name], distortion[name], np.zeros((0, 2)), "ground truth") for name in P}
    points = {
        "entry": np.array([-12.0, 8.0, -150.0]),
        "target": np.array([-4.0, 14.0, -185.0]),
        "M1": np.array([30.0, -40.0, -60.0]),
        "M2": np.array([55.0, -35.0, -75.0]),
        "M3": np.array([42.0, -20.0, -65.0]),
        "M4": np.array([40.0, -52.0, -70.0]),
    }
    raw = {name: {k: distortion[name].to_raw(project_opencv(P[name], X))[0] for k, X in points.items()} for name in P}
    radii = {"entry": 3.0, "target": 4.5, "M1": 2.0, "M2": 2.0, "M3": 2.0, "M4": 2.0}
    images = {
        name: blob_image(list(raw[name].values()), [radii[k] for k in raw[name]], seed=i) for i, name in enumerate(P)
    }
    return StereoScene(views, images, points, raw, ("M1", "M2", "M3", "M4"))


@pytest.fixture(scope="session")
def case_folder():
    """The bundled repeatability-1 case (simulated theatre, seed 2026): ground truth and expert picks."""
    from planner3d.paths import assets_dir

    folder = assets_dir() / "cases" / "rep1-run1"
    if not (folder / "case.json").is_file():
        pytest.fail(f"{folder} is missing: the bundled case library (planner3d cases --rebuild) is needed")
    return folder


CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--enable-unsafe-swiftshader",
]
ARTIFACTS = Path(__file__).resolve().parents[1] / "artifacts"

# Budgets, measured with the browser tests on this 2-core machine at load 15-25 (seven developers
# running tests at once; `-s` prints every wait). Each is about three times the slowest wait it
# covers there, so a wait that runs out means something is wrong, not slow.
#: One UI step: a click or key sent, the server answering, the browser showing it; Playwright's
#: default for every wait and action of a page. Slowest measured: a frame of the 3D view 26-33 s
#: (SwiftShader), a click on a page drawing it > 30 s (it ran out at Playwright's 30 s).
STEP_S = 100.0
#: A tab built: page load, websocket, the panel drawn (measured: websocket 22 s, panel 17 s).
TAB_S = 100.0
#: A computation behind a button: calibrating both views, proceeding, scoring, the real case's
#: bead detection (slowest measured: the score, 27 s; the calibration 9 s).
COMPUTE_S = 120.0
#: Polling interval of the server-side waits.
POLL_S = 0.05
#: Every wait's time: what -> seconds (test_browser.py prints them at the end).
WAITED: dict[str, float] = {}


class Tee(io.TextIOBase):
    """stderr kept as well as shown: the server's log."""

    def __init__(self, stream) -> None:
        self.stream, self.text = stream, io.StringIO()

    def write(self, s: str) -> int:
        self.text.write(s)
        return self.stream.write(s)

    def flush(self) -> None:
        self.stream.flush()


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


def wait_until(condition, timeout_s: float, what: str):
    """The condition's first truthy value, polled within ``timeout_s`` (a budget above)."""
    start = time.monotonic()
    while time.monotonic() < start + timeout_s:
        value = condition()
        if value:
            WAITED[what] = max(WAITED.get(what, 0.0), time.monotonic() - start)
            return value
        time.sleep(POLL_S)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def new_page(browser, size=(1600, 1000)):
    """A page in its own context whose waits and actions default to ``STEP_S`` (page loads ``TAB_S``)."""
    context = browser.new_context(viewport={"width": size[0], "height": size[1]})
    context.set_default_timeout(STEP_S * 1000)
    context.set_default_navigation_timeout(TAB_S * 1000)
    return context.new_page()


def press(page, label: str) -> None:
    page.get_by_role("button", name=label, exact=True).first.click(no_wait_after=True)


def drawn(page) -> None:
    """Until the browser's next frame: the messages the server sent before are handled (the
    screenshot then draws them)."""
    start = time.monotonic()
    page.evaluate("() => new Promise(done => requestAnimationFrame(() => done()))")
    WAITED["the next frame"] = max(WAITED.get("the next frame", 0.0), time.monotonic() - start)


def shot(page, name: str, prefix: str = "viewer") -> str:
    """A screenshot of the next frame, tests/artifacts/PREFIX_NAME.png (its path)."""
    drawn(page)
    path = str(ARTIFACTS / f"{prefix}_{name}.png")
    page.screenshot(path=path)
    return path


def camera_settled(tab) -> bool:
    """The tab's echoed camera looks at the picking planes with the picking field of view (the
    layout reached the browser: a 3D layout's wider view echoed late would put a click elsewhere)."""
    try:
        camera = tab.client.camera
        return (
            np.linalg.norm(camera.look_at - PICKING_ORIGIN) < 1.0
            and abs(camera.position[2] - PICKING_ORIGIN[2]) > 100
            and abs(camera.fov - PICKING_FOV_RAD) < 1e-3
        )
    except AssertionError:
        return False


def canvas_from_pixel(page, tab, view: str, pixel) -> tuple[float, float]:
    """Where raw pixel ``pixel`` of ``view`` shows on this tab's canvas: page px (from the tab's camera)."""
    sx, sy = tab.canvas_fraction(view, pixel)
    box = page.locator("canvas").first.bounding_box()
    assert 0.0 < sx < 1.0 and 0.0 < sy < 1.0, (sx, sy)
    return box["x"] + sx * box["width"], box["y"] + sy * box["height"]


def click_pixel(page, tab, view: str, pixel) -> None:
    """Click where raw pixel ``pixel`` of ``view`` shows on this tab's canvas."""
    page.mouse.click(*canvas_from_pixel(page, tab, view, pixel))


def pick_at(page, tab, view: str, kind: str, pixel, timeout_s: float):
    """Pick ``kind`` at raw ``pixel`` of ``view`` by a click; returns the pick once it is in the published
    result (the input's pick count moves at once, the result follows)."""
    s = tab.session
    tab.set_kind(kind)
    count = s.picks.pick_count
    click_pixel(page, tab, view, pixel)
    wait_until(
        lambda: s.picks.pick_count > count and s.picks.get(view, kind) is not None,
        timeout_s,
        f"the {kind} click in {view}",
    )
    return s.picks.get(view, kind)


def wait_planned(session, view: str, kind: str, timeout_s: float) -> None:
    """Wait for the plan of the last click (``kind`` in ``view``), not a provisional result's."""
    last = session.picks.get(view, kind).clicked_px
    wait_until(
        lambda: session.result.stage == "plan" and session.result.picks[(view, kind)].clicked_px == last,
        timeout_s,
        "the last click planned",
    )
