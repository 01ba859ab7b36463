"""``planner3d bench viewer``: the viewer's answers on the bundled default case, next to a bare viser
server showing one image of the same size, in the same run and the same browser (issue 18.3).

Server side (in this process):

- *click -> curve sent*: from the click's arrival (the picking plane's click callback) until the
  websocket frame carrying the epipolar curve has been handed to the socket. Target <= 50 ms.
- *click -> plan sent*: the pair's second click until the frame with the re-planned needle (after
  the snap and the plan) has gone.
- *Proceed*: the session's Proceed (the background preparation finished). Target <= 1.5 s.

In headless Chromium (Debian's, if installed; SwiftShader on 2 cores: 1-2 frames a second under
load, so these come in frame steps):

- *first X-ray*: page load -> the left image's bright field on the canvas; the bare server's the same.
  Target: <= 1 s more than the bare server.
- *press -> curve on screen*: pointer press on the image -> the first screenshot whose other image
  shows the curve; the bare server's: press -> its marker drawn.
- *second tab -> plan shown*: a new tab opened on the planned session -> the plan's next step
  ("Set the arm") and the X-ray shown. Target: <= 1 s more than the bare server's first image.

The machine's load (``os.getloadavg``) is printed before and after: the machine is shared.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from planner3d.io.case import load_case

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--enable-unsafe-swiftshader"]
TARGETS_MS = {"click -> curve sent": 50.0, "Proceed": 1500.0}


def load_text() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def line(name: str, times_s: list[float], reference_s: list[float] | None = None) -> str:
    """One figure: median, p95, max in ms; the target or the bare server's median beside it."""
    missed = int(np.sum(~np.isfinite(times_s))) if times_s else 0
    times_s = [t for t in times_s if np.isfinite(t)]
    if not times_s:
        return f"  {name:<30} not measured" + (f" ({missed} timed out)" if missed else "")
    ms = 1e3 * np.asarray(times_s)
    text = (
        f"  {name:<30} median {np.median(ms):7.1f}  p95 {np.percentile(ms, 95):7.1f}  max {ms.max():7.1f} ms "
        f"(n={len(ms)})"
    )
    if name in TARGETS_MS:
        verdict = "met" if np.percentile(ms, 95) <= TARGETS_MS[name] else "MISSED"
        text += f"  target <= {TARGETS_MS[name]:.0f} ms: {verdict}"
    if missed:
        text += f"  {missed} timed out"
    reference_s = [t for t in reference_s or [] if np.isfinite(t)]
    if reference_s:
        text += f"  (bare viser: median {1e3 * np.median(reference_s):.1f} ms)"
    return text


class SocketLog:
    """Every websocket frame the servers of this process hand to their sockets: (time, payload).

    viser batches each client's messages into windows (``infra._async_message_buffer``: 1/60 s,
    or at once on ``flush()``) and sends each window as one zstd-compressed msgpack frame
    (``infra._infra._message_producer``); a node's name is in that frame's text once decompressed.
    """

    def __init__(self) -> None:
        self.frames: list[tuple[float, bytes]] = []

    def __enter__(self) -> SocketLog:
        from websockets.asyncio.server import ServerConnection

        self._class, self._send = ServerConnection, ServerConnection.send
        log, send = self, ServerConnection.send

        async def logged(connection, message, *args, **kwargs):
            result = await send(connection, message, *args, **kwargs)
            log.frames.append((time.perf_counter(), bytes(message) if isinstance(message, bytes | bytearray) else b""))
            return result

        ServerConnection.send = logged
        return self

    def __exit__(self, *exc) -> None:
        self._class.send = self._send

    def first_after(self, start: float, needle: bytes, timeout_s: float = 30.0) -> float:
        """Seconds from ``start`` until a frame sent after it contains ``needle`` (nan: none in time)."""
        import zstandard

        deadline = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < deadline:
            frames = self.frames[seen:]
            seen += len(frames)
            for t, payload in frames:
                if t < start or len(payload) < 16:
                    continue
                size = int.from_bytes(payload[8:16], "little")
                try:
                    text = zstandard.ZstdDecompressor().decompress(payload[16 : 16 + size])
                except zstandard.ZstdError:
                    continue
                if needle in text:
                    return t - start
            time.sleep(0.002)
        return float("nan")


def run(quick: bool = False) -> int:
    from planner3d.viewer.default_case import default_case_folder

    case = load_case(default_case_folder())
    repeats = 3 if quick else 8
    print(f"planner3d bench viewer: {case.name} ({case.title})")
    print(f"  before: {load_text()}")
    figures: dict[str, list[float]] = {}
    bare: dict[str, list[float]] = {}
    with SocketLog() as sockets, tempfile.TemporaryDirectory() as tmp, _browser() as browser:
        image = case.load_image(case.views[0].name, "target")
        if browser is not None:
            bare = bare_viser(browser, image, sockets, repeats)
        figures = planner_viewer(case, Path(tmp), browser, sockets, repeats)
    print(f"  after:  {load_text()}")
    print("  server side (this process)")
    for name in ("click -> curve sent", "click -> plan sent", "Proceed"):
        print(line(name, figures.get(name, []), bare.get(name)))
    print("  in headless Chromium" + ("" if browser is not None else f": not measured (no {CHROMIUM} or playwright)"))
    for name in ("first X-ray", "press -> curve on screen", "second tab -> plan shown"):
        if name in figures:
            print(line(name, figures[name], bare.get(name)))
    return 0


@contextlib.contextmanager
def _browser():
    """A headless Chromium (None if it or playwright is missing)."""
    try:
        from playwright import sync_api
    except ImportError:
        yield None
        return
    if not Path(CHROMIUM).exists():
        yield None
        return
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield browser
        finally:
            browser.close()


def bright_at(page, fx: float, fy: float, threshold: float = 60.0) -> bool:
    """Whether the canvas is bright (an X-ray's field, not the dark background) at fraction (fx, fy)."""
    import cv2

    box = page.locator("canvas").first.bounding_box()
    if box is None:
        return False
    clip = {"x": box["x"] + fx * box["width"] - 20, "y": box["y"] + fy * box["height"] - 20, "width": 40, "height": 40}
    pixels = cv2.imdecode(np.frombuffer(page.screenshot(clip=clip), np.uint8), cv2.IMREAD_GRAYSCALE)
    return pixels is not None and pixels.mean() > threshold


def first_image_s(page, url: str, fx: float, timeout_s: float = 60.0) -> float:
    """Seconds from loading ``url`` until the canvas shows an image's bright field at (fx, 0.5)."""
    start = time.monotonic()
    page.goto(url)
    while time.monotonic() - start < timeout_s:
        if page.locator("canvas").count() and bright_at(page, fx, 0.5):
            return time.monotonic() - start
        time.sleep(0.05)
    return float("nan")


def region(page, clip: dict) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(page.screenshot(clip=clip), np.uint8), cv2.IMREAD_COLOR).astype(np.int16)


def press_until_changed(page, at: tuple[float, float], clip: dict, timeout_s: float = 30.0) -> float:
    """Seconds from a pointer press at page point ``at`` until the screenshot of ``clip`` changes
    (more than 30 pixels by more than 60 levels)."""
    before = region(page, clip)
    page.mouse.move(*at)
    start = time.monotonic()
    page.mouse.down()
    page.mouse.up()
    while time.monotonic() - start < timeout_s:
        if np.count_nonzero(np.abs(region(page, clip) - before).max(axis=2) > 60) > 30:
            return time.monotonic() - start
    return float("nan")


def bare_viser(browser, image: np.ndarray, sockets: SocketLog, repeats: int) -> dict[str, list[float]]:
    """The reference: a bare viser server showing ``image`` on a plane; a click draws a mark at once."""
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=8795, verbose=False)
    h, w = image.shape[:2]
    clicks: list[float] = []

    def connect(client) -> None:
        client.camera.position, client.camera.look_at = (0.0, 0.0, -1.3 * max(w, h)), (0.0, 0.0, 0.0)
        client.camera.up_direction = (0.0, -1.0, 0.0)
        plane = client.scene.add_image("/image", image, w, h, format="jpeg", jpeg_quality=88)

        @plane.on_click
        def _(event) -> None:
            clicks.append(time.perf_counter())
            r = 0.1 * w
            segments = np.array([[[-r, 0.0, -1.0], [r, 0.0, -1.0]], [[0.0, -r, -1.0], [0.0, r, -1.0]]])
            colour = ((255, 0, 0), (0, 255, 0))[len(clicks) % 2]  # each click changes what is drawn
            client.scene.add_line_segments(f"/mark{len(clicks)}", segments, colour, thickness=8.0)
            client.flush()

    server.on_client_connect(connect)
    out: dict[str, list[float]] = {"first X-ray": [], "press -> curve on screen": [], "click -> curve sent": []}
    try:
        for _ in range(2):
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            out["first X-ray"].append(first_image_s(page, f"http://127.0.0.1:{server.get_port()}", 0.5))
            page.close()
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        first_image_s(page, f"http://127.0.0.1:{server.get_port()}", 0.5)
        time.sleep(1.0)
        box = page.locator("canvas").first.bounding_box()
        centre = (box["x"] + 0.5 * box["width"], box["y"] + 0.5 * box["height"])
        clip = {"x": centre[0] - 150, "y": centre[1] - 150, "width": 300, "height": 300}
        for _ in range(repeats):
            out["press -> curve on screen"].append(press_until_changed(page, centre, clip))
            out["click -> curve sent"].append(sockets.first_after(clicks[-1], f"/mark{len(clicks)}".encode()))
        page.close()
    finally:
        server.stop()
    return out


def planner_viewer(case, tmp: Path, browser, sockets: SocketLog, repeats: int) -> dict[str, list[float]]:
    """The planning viewer on ``case``: first X-ray, Proceed, clicks (server and browser), a second tab."""
    from planner3d.viewer import tab as tab_module
    from planner3d.viewer.app import PlannerViewer

    received: list[float] = []
    original = tab_module.Tab._on_plane_click

    def timed(self, n, event, zoom):  # the click's arrival, as the plane's callback gets it
        received.append(time.perf_counter())
        return original(self, n, event, zoom)

    tab_module.Tab._on_plane_click = timed
    out: dict[str, list[float]] = {
        k: [] for k in ("first X-ray", "Proceed", "click -> curve sent", "click -> plan sent")
    }
    viewer = PlannerViewer(case, port=8790, history_path=tmp / "bench.sqlite")
    try:
        s = viewer.session
        page = None
        if browser is not None:
            for _ in range(2):
                page = browser.new_page(viewport={"width": 1600, "height": 1000})
                out["first X-ray"].append(first_image_s(page, viewer.url, 0.25))
                page.close()
        s.calibrate()
        s.prepare_in_background()
        s._prepared.join()
        start = time.perf_counter()
        s.proceed()
        out["Proceed"].append(time.perf_counter() - start)
        if browser is None:
            return out
        page = browser.new_page(viewport={"width": 1600, "height": 1000})
        first_image_s(page, viewer.url, 0.25)
        tab = next(iter(viewer.tabs.values())) if len(viewer.tabs) == 1 else list(viewer.tabs.values())[-1]
        time.sleep(2.0)
        first, second = s.names
        clicks = [np.asarray(case.selections[first].target, dtype=np.float64)]
        out["press -> curve on screen"] = []
        for i in range(repeats):
            s.remove("target")
            tab.set_kind("target")
            time.sleep(1.5)  # the removal drawn
            at = page_point(page, tab, first, clicks[0] + (i % 3 - 1) * 0.5)
            box = page.locator("canvas").first.bounding_box()
            clip = {"x": box["x"] + 0.5 * box["width"] + 10, "y": box["y"] + 10, "width": 0.5 * box["width"] - 20}
            clip["height"] = box["height"] - 20
            out["press -> curve on screen"].append(press_until_changed(page, at, clip))
            out["click -> curve sent"].append(sockets.first_after(received[-1], b"target/curve"))
            # the target in the other view too: the plan follows (its needle drawn on the images)
            count = len(received)
            page.mouse.click(*page_point(page, tab, second, case.selections[second].target))
            wait_for(lambda c=count: len(received) > c)
            out["click -> plan sent"].append(sockets.first_after(received[-1], b"/marks/needle", 60.0))
            time.sleep(0.5)
        page.close()
        out["second tab -> plan shown"] = [second_tab_s(browser, viewer) for _ in range(2)]
    finally:
        tab_module.Tab._on_plane_click = original
        viewer.stop()
    return out


def wait_for(condition, timeout_s: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not condition():
        time.sleep(0.01)
    return condition()


def page_point(page, tab, view: str, pixel) -> tuple[float, float]:
    """Where raw pixel ``pixel`` of ``view`` shows on the page (the tab's own camera)."""
    sx, sy = tab.canvas_fraction(view, pixel)
    box = page.locator("canvas").first.bounding_box()
    return box["x"] + sx * box["width"], box["y"] + sy * box["height"]


def second_tab_s(browser, viewer) -> float:
    """Seconds from opening another tab on the planned session until it shows the X-ray and the plan."""
    page = browser.new_page(viewport={"width": 1600, "height": 1000})
    start = time.monotonic()
    page.goto(viewer.url)
    try:
        page.get_by_text("Set the arm:").first.wait_for(timeout=60000)
        while time.monotonic() - start < 60.0 and not bright_at(page, 0.25, 0.5):
            time.sleep(0.05)
        return time.monotonic() - start
    except Exception:  # noqa: BLE001 - a timeout is a figure not measured, not a crash of the bench
        return float("nan")
    finally:
        page.close()
