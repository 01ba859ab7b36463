"""One browser tab: its own panel, layout, camera, pick selector and image zoom (viser's per-client handles).

**2D picking layout** (the default): both images side by side, en face, large, each on a flat
plane the tab's camera looks straight at (the planes sit far from the 3D world, so nothing else
is in view). Each image zooms and pans on its own: the server cuts the shown part from the
full-resolution image (``viewport``); viser forwards no mouse wheel to the server, so zoom is
shift+click (in, about the point) and alt+click (out) on the image, or the −/fit/+ buttons; a
drag on an image pans it. A click picks the selected kind there. Drawn on the images: every pick
with its label in its kind's colour (legend in the panel), the active kind's epipolar curve in
the other image (finished picks' curves faintly), a pick the snaps moved (line to the click, the
distance), the patch-match suggestion, the planned needle, and after a rehearsal score the truth.
viser reports no pointer motion, so there is no crosshair at the cursor: a loupe in the panel
shows the active pick magnified in both images instead.

**3D layout**: the shared world (``world``), one click away; camera presets overview and needle.

The panel follows the workflow (``session.STEPS``): a step strip with what to do next, each
step's controls enabled only when ``session.why_not`` allows them (the reason as the hint), each
control's error written under it.
"""

from __future__ import annotations

import threading

import numpy as np
import numpy.typing as npt
import viser
import viser.uplot

from planner3d.viewer.live_arm import joint_table_html
from planner3d.viewer.placement import label_size, place_labels, screen_from_world
from planner3d.viewer.session import ACTION_BY_NAME, STEPS, Change, Event, PlanningSession, dial_angles_deg
from planner3d.viewer.text import (
    HISTORY_SERIES,
    history_plot_data,
    plan_markdown,
    report_markdown,
    residual_picture,
    score_markdown,
)
from planner3d.viewer.viewport import Viewport, fitted_viewport
from planner3d.viewer.world import NEEDLE_COLOUR, TRUTH_COLOUR, World, kind_colour, needle_world, overview_camera

Array = npt.NDArray[np.float64]

#: Where the picking planes sit, far from the world (mm), and their size (scene units).
PICKING_ORIGIN = np.array([0.0, 0.0, 80000.0])
PLANE_WIDTH = 1000.0
PLANE_GAP = 24.0
TEXTURE_WIDTH = 1024
PREVIEW_WIDTH = 256
PICKING_FOV_RAD = np.radians(30.0)
#: The fitted planes' margin on the canvas (a fraction over their size).
FIT_MARGIN = 1.005
#: A pick's ring on the picking planes, in screen-ish units (plane units at zoom 1).
RING_RADIUS = 13.0
#: The picking planes' label font height and the square kept free about each mark, plane units
#: (a plane is PLANE_WIDTH wide: at 1600 x 1000 about 11 screen px); labels never overlap
#: (``placement.place_labels``).
PICK_LABEL_HEIGHT = 20.0
LABEL_CLEARANCE = 1.4 * RING_RADIUS
LOUPE_HALF_PX = 24
LOUPE_SCALE = 4
#: The step whose section opens itself when the step strip reaches it.
ARM_FOLDER = "4 · Set the arm"


def plane_centre(index: int, plane_size: tuple[float, float]) -> Array:
    """World centre (3,) of the picking plane of view ``index`` (0 left, 1 right)."""
    side = -1.0 if index == 0 else 1.0
    return PICKING_ORIGIN + [side * (plane_size[0] + PLANE_GAP) / 2.0, 0.0, 0.0]


def circle(centre: Array, radius: float, n: int = 24) -> Array:
    """Segments (n, 2, 2) of a circle in the plane."""
    a = np.linspace(0.0, 2 * np.pi, n + 1)
    pts = centre + radius * np.column_stack([np.cos(a), np.sin(a)])
    return np.stack([pts[:-1], pts[1:]], axis=1)


def faint(colour: tuple[int, int, int]) -> tuple[int, int, int]:
    return tuple(int(0.35 * c + 0.65 * 70) for c in colour)


def legend_html(kinds: tuple[str, ...]) -> str:
    """The colours of the picks and marks, one swatch each."""
    items = [(k, kind_colour(k)) for k in kinds] + [
        ("needle", NEEDLE_COLOUR),
        ("suggestion", (255, 255, 255)),
        ("truth", TRUTH_COLOUR),
    ]
    cells = "".join(
        "<span style='margin-right:9px;white-space:nowrap'><span "
        "style='display:inline-block;width:10px;height:10px;border-radius:5px;"
        f"background:rgb{c};margin-right:3px'></span>{k}</span>"
        for k, c in items
    )
    return f"<div style='font-size:0.8em;line-height:1.6'>{cells}</div>"


def steps_html(current: int, steps: tuple[str, ...] = STEPS) -> str:
    """The step strip: done steps ticked, the current one highlighted."""
    cells = []
    for i, name in enumerate(steps):
        style = (
            "background:#1c7ed6;color:white" if i == current else ("color:#2b8a3e" if i < current else "color:#868e96")
        )
        mark = "✓ " if i < current else f"{i + 1} "
        cells.append(f"<span style='padding:1px 5px;border-radius:4px;{style}'>{mark}{name}</span>")
    return "<div style='font-size:0.82em;line-height:1.8'>" + " → ".join(cells) + "</div>"


class Tab:
    """One client's view of the shared session (module docstring)."""

    def __init__(self, client: viser.ClientHandle, session: PlanningSession, world: World) -> None:
        self.client = client
        self.id = client.client_id
        self.session = session
        self.world = world
        self.layout = "2D picking"
        self.kind = session.kinds[0]
        self.lock = threading.RLock()
        self._shown: dict[tuple[int, str], object] = {}
        self._stage = None
        self._drag_start: dict[str, Viewport] = {}
        self.notice = ""  # what this tab must be told: another tab's change, a drawing failure
        s = session
        self.images = self._stage_images()
        self.viewports = {n: fitted_viewport(self._size(n), PLANE_WIDTH, TEXTURE_WIDTH) for n in s.names}
        client.camera.near, client.camera.far = 5.0, 200000.0
        self._aspect = None
        # The X-rays first (small textures, the camera on them, sent at once), then the panel, then full resolution.
        self._build_planes(preview=True)
        self.fit_camera()
        client.flush()
        self._build_panel()
        self.set_layout("2D picking")
        self._build_planes(preview=False)
        self.refresh(Event(frozenset({Change.ALL})))
        client.camera.on_update(self._on_camera)

    # ---- the picking planes ------------------------------------------------------------------
    def _stage_images(self) -> dict[str, np.ndarray]:
        s = self.session
        self._stage = self._wanted_stage()
        return s.target_images if self._stage == "target" else s.calibration_images

    def _size(self, n: str) -> tuple[int, int]:
        h, w = self.images[n].shape[:2]
        return int(w), int(h)

    def _build_planes(self, preview: bool) -> None:
        """The two picking planes; ``preview``: a small texture first, so the X-rays show at once."""
        self.planes: dict[str, viser.ImageHandle] = getattr(self, "planes", {})
        for i, n in enumerate(self.session.names):
            v = self.viewports[n]
            texture = (
                v.texture(self.images[n])
                if not preview
                else fitted_viewport(self._size(n), PLANE_WIDTH, PREVIEW_WIDTH).texture(self.images[n])
            )
            if n in self.planes:
                self.planes[n].image = texture
                continue
            handle = self.client.scene.add_image(
                f"/picking/{n}",
                texture,
                v.plane_size[0],
                v.plane_size[1],
                format="jpeg",
                jpeg_quality=88,
                position=plane_centre(i, v.plane_size),
                cast_shadow=False,
                receive_shadow=False,
            )
            handle.on_click(lambda event, n=n: self._on_plane_click(n, event, None))
            handle.on_click(modifier="shift")(lambda event, n=n: self._on_plane_click(n, event, 2.0))
            handle.on_click(modifier="alt")(lambda event, n=n: self._on_plane_click(n, event, 0.5))
            handle.on_drag("left")(lambda event, n=n: self._on_drag(n, event))
            self.planes[n] = handle

    def _pixel_of(self, n: str, origin, direction) -> Array | None:
        i = self.session.names.index(n)
        v = self.viewports[n]
        o, d = np.asarray(origin, dtype=np.float64), np.asarray(direction, dtype=np.float64)
        if abs(d[2]) < 1e-12:
            return None
        t = (PICKING_ORIGIN[2] - o[2]) / d[2]
        local = (o + t * d)[:2] - plane_centre(i, v.plane_size)[:2]
        return v.pixel_from_local(local[np.newaxis])[0]

    def _on_plane_click(self, n: str, event, zoom: float | None) -> None:
        px = self._pixel_of(n, event.ray_origin, event.ray_direction)
        if px is None:
            return
        if zoom is not None:
            with self.lock:
                self.viewports[n] = self.viewports[n].zoomed(zoom, px)
                self._draw_plane(n)
            return
        self.click(n, px)

    def click(self, n: str, px: npt.ArrayLike) -> None:
        """A pick at raw pixel ``px`` of view ``n`` with this tab's selected kind; then the next kind."""
        s = self.session
        kind = self.kind
        s.run("pick", lambda: s.pick(n, kind, px, by=self.id), by=self.id)
        picks = s.picks
        if picks is not None and all(picks.get(m, kind) is not None for m in s.names):
            missing = [k for k in s.kinds if any(picks.get(m, k) is None for m in s.names)]
            if missing:
                self.set_kind(missing[0])
        self.refresh(Event(frozenset({Change.PICKS})))

    def canvas_fraction(self, n: str, pixel: npt.ArrayLike) -> Array:
        """shape (2,): where raw pixel ``pixel`` of view ``n`` shows on this tab's canvas now, as
        fractions of its width and height (from the tab's camera; (0, 0) top-left)."""
        camera = self.client.camera
        v = self.viewports[n]
        local = v.local_from_pixel(np.asarray(pixel, dtype=np.float64)[np.newaxis])[0]
        X = plane_centre(self.session.names.index(n), v.plane_size) + [local[0], local[1], 0.0]
        return screen_from_world(camera.position, camera.wxyz, camera.fov, camera.aspect, X[np.newaxis])[0]

    def image_px_per_screen_px(self, n: str) -> float:
        """How many of view ``n``'s image pixels one screen pixel shows now (its zoom, the canvas)."""
        camera = self.client.camera
        try:
            height, distance = camera.image_height, abs(PICKING_ORIGIN[2] - camera.position[2])
        except AssertionError:  # no camera echoed yet
            return 1.0
        if height <= 0:
            return 1.0
        plane_units_per_screen_px = 2.0 * distance * np.tan(camera.fov / 2.0) / height
        return float(plane_units_per_screen_px / self.viewports[n].units_per_px)

    def _on_drag(self, n: str, event) -> None:
        with self.lock:
            if event.phase == "start" or n not in self._drag_start:
                self._drag_start[n] = self.viewports[n]
            shift = np.asarray(event.end_position[:2]) - np.asarray(event.start_position[:2])
            self.viewports[n] = self.viewports[n].panned(shift, start=self._drag_start[n])
            if event.phase == "end":
                self._drag_start.pop(n, None)
            self._draw_plane(n)

    def zoom(self, n: str, action: str) -> None:
        """The −/fit/+ buttons of one image."""
        with self.lock:
            v = self.viewports[n]
            self.viewports[n] = v.fit() if action == "fit" else v.zoomed(2.0 if action == "+" else 0.5)
            self._draw_plane(n)
            if action == "fit":
                self.fit_camera()

    def _draw_plane(self, n: str) -> None:
        with self.client.atomic():
            self.planes[n].image = self.viewports[n].texture(self.images[n])
            self._draw_marks(n)

    # ---- layout and camera -------------------------------------------------------------------
    def set_layout(self, layout: str) -> None:
        self.layout = layout
        for handle in self._layout_only["2D picking"]:
            handle.visible = layout == "2D picking"
        for handle in self._layout_only["3D"]:
            handle.visible = layout == "3D"
        if layout == "2D picking":
            self.fit_camera()
        else:
            self.camera_preset("overview")

    def fit_camera(self) -> None:
        """The tab's camera straight at the two planes, side by side, as large as the canvas lets
        two whole images be (its width or its height, whichever binds, less half a per cent)."""
        camera = self.client.camera
        try:
            aspect = camera.aspect
        except (AssertionError, ZeroDivisionError):
            aspect = 1.5
        v = next(iter(self.viewports.values()))
        width, height = 2 * v.plane_size[0] + PLANE_GAP, v.plane_size[1]
        t = np.tan(PICKING_FOV_RAD / 2.0)
        distance = FIT_MARGIN * max(height / (2 * t), width / (2 * t * aspect))
        self._aspect = aspect
        with self.client.atomic():
            camera.max_orbit_distance = 1e6
            camera.min_orbit_distance = 0.01
            camera.fov = PICKING_FOV_RAD
            camera.up_direction = (0.0, -1.0, 0.0)
            camera.position = PICKING_ORIGIN - [0.0, 0.0, distance]
            camera.look_at = PICKING_ORIGIN
            # The wheel would zoom both images at once: the planes' own zoom replaces it.
            camera.min_orbit_distance = distance * 0.999
            camera.max_orbit_distance = distance * 1.001

    def _on_camera(self, camera) -> None:
        if self.layout != "2D picking":
            return
        try:
            aspect = camera.aspect
        except (AssertionError, ZeroDivisionError):
            return
        if self._aspect is None or abs(aspect - self._aspect) > 0.02 * self._aspect:
            self.fit_camera()  # the window was resized

    def camera_preset(self, preset: str) -> None:
        """The 3D layout's camera: ``overview`` or ``needle`` (down the planned needle)."""
        camera = self.client.camera
        world = self.world
        centre = world.centre()
        needle = needle_world(self.session)
        if preset == "needle" and needle is not None:
            entry, target = self.session.plan.entry_world_mm, self.session.plan.target_world_mm
            axis = (target - entry) / np.linalg.norm(target - entry)
            position, look, fov = entry - 250.0 * axis, target, np.radians(40.0)
            up = -np.cross(axis, [1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else -np.cross(axis, [0.0, 1.0, 0.0])
        else:
            look, fov = centre, np.radians(50.0)
            try:
                aspect = float(np.clip(camera.aspect, 0.3, 4.0))  # the canvas now (a tab's first echo may be 0)
            except (AssertionError, ZeroDivisionError):
                aspect = 1.5
            position, up = overview_camera(world.placements.values(), centre, fov, aspect)
        with self.client.atomic():
            camera.min_orbit_distance = 0.01
            camera.max_orbit_distance = 1e5
            camera.fov = fov
            camera.up_direction = up
            camera.position = position
            camera.look_at = look

    def label(self, kind: str) -> str:
        """A pick's label on the images (a pre-calibrated case's tab shows its points' names)."""
        return kind

    def set_kind(self, kind: str) -> None:
        self.kind = kind
        if self.gui_kind.value != kind:
            self.gui_kind.value = kind

    # ---- the panel ---------------------------------------------------------------------------
    def _button(self, label: str, action: str, callback, **kwargs) -> viser.GuiButtonHandle:
        """A button for a session action, with its error line under it."""
        gui = self.client.gui
        button = gui.add_button(label, **kwargs)
        self._errors[action] = gui.add_markdown("")
        self._actions[action] = button
        button.on_click(lambda _: callback())
        return button

    def _action(self, name: str, **kwargs) -> viser.GuiButtonHandle:
        """The button of a declared action (``session.ACTIONS``: its label, its reason, its handler)."""
        s, action = self.session, ACTION_BY_NAME[name]
        return self._button(
            action.label, name, lambda: s.run(name, lambda: action.handler(s, self), by=self.id), **kwargs
        )

    def text(self, field: str) -> str | list[str]:
        """A text field of this tab (``session.TabInputs``)."""
        if field == "angles":
            return [h.value for h in self.gui_theta]
        if field == "trainee":
            return self.gui_trainee.value
        raise KeyError(field)

    def _build_header(self, steps: tuple[str, ...], presets: tuple[str, ...]) -> viser.GuiButtonGroupHandle:
        """The panel's head: title, step strip, next step, layout, each image's zoom, the 3D camera presets
        (returned)."""
        s, gui = self.session, self.client.gui
        gui.add_markdown(f"**planner3d** · {s.case.title or s.case.name}")
        self.gui_steps = gui.add_html(steps_html(0, steps))
        self.gui_next = gui.add_markdown("")
        self.gui_notice = gui.add_markdown("")
        layout = gui.add_button_group("Layout", ("2D picking", "3D"))
        layout.on_click(lambda _: self._guard(lambda: self.set_layout(layout.value)))
        self._layout_only = {"2D picking": [], "3D": []}
        for n in s.names:
            zoom = gui.add_button_group(
                f"{n} zoom", ("−", "fit", "+"), hint="shift+click zooms in, alt+click out, drag pans"
            )
            zoom.on_click(lambda _, n=n, z=zoom: self._guard(lambda: self.zoom(n, z.value)))
            self._layout_only["2D picking"].append(zoom)
        group = gui.add_button_group("Camera", presets)
        group.on_click(lambda _: self._guard(lambda: self.camera_preset(group.value)))
        return group

    def _build_panel(self) -> None:
        s, gui = self.session, self.client.gui
        self._errors: dict[str, viser.GuiMarkdownHandle] = {}
        self._actions: dict[str, viser.GuiButtonHandle] = {}
        case = s.case
        presets = self._build_header(STEPS, ("overview", "needle"))
        layers = [
            gui.add_checkbox(label, True) for label in ("Show the arm", "Show the calibration volume", "Show rays")
        ]
        for box in layers:
            box.on_update(lambda _: self._guard(lambda: self.world.set_layers(*(b.value for b in layers))))
        self._layout_only["3D"] += [presets, *layers]
        self.gui_legend = gui.add_html(legend_html(s.kinds))

        with gui.add_folder("1 · Calibrate", expand_by_default=True) as self.folder_calibrate:
            gui.add_markdown(
                "Calibration images: "
                + (", ".join(f"`{case.image_path(n, 'calibration').name}`" for n in s.calibration_images) or "none")
            )
            for n in s.names:
                upload = gui.add_upload_button(
                    f"Upload {n} calibration image", hint="a raster image or DICOM file; written as a new case"
                )
                upload.on_upload(lambda _, n=n, b=upload: self._upload(n, b))
            self._errors["upload"] = gui.add_markdown("")
            self._action("calibrate", icon=viser.Icon.TARGET)
            self.gui_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.gui_report = gui.add_markdown("")
            self.gui_residuals = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="residuals (x50)", visible=False)
            self._action("proceed", icon=viser.Icon.ARROW_RIGHT)
        with gui.add_folder("2 · Pick", expand_by_default=True):
            self.gui_kind = gui.add_dropdown("Pick", s.kinds, initial_value=self.kind)
            self.gui_kind.on_update(lambda _: self._guard(lambda: self._kind_chosen()))
            self._errors["pick"] = gui.add_markdown("")
            self.gui_snap_curve = gui.add_checkbox(
                "Snap to the epipolar curve", s.snap_curve, hint="when no image feature is found under the click"
            )
            self.gui_snap_feature = gui.add_checkbox(
                "Snap to the image feature", s.snap_feature, hint="marker blob, washer ring, calyx"
            )
            for box in (self.gui_snap_curve, self.gui_snap_feature):
                box.on_update(
                    lambda _: s.run(
                        "pick",
                        lambda: s.set_snaps(self.gui_snap_curve.value, self.gui_snap_feature.value, by=self.id),
                        by=self.id,
                    )
                )
            self._action("auto_label")
            self._action("accept_suggestion")
            self._action("confirm")
            self._action("undo", icon=viser.Icon.ARROW_BACK_UP)
            self._action("remove")
            self.gui_loupe = gui.add_image(
                np.zeros((8, 16, 3), np.uint8), label="loupe: the selected pick in both images (x4)", visible=False
            )
            self.gui_picks = gui.add_markdown("")
            gui.add_markdown("Joint angles at imaging, as the LCD read them (°)")
            self.gui_theta = [gui.add_text(f"θ{i + 1}", f"{v:g}") for i, v in enumerate(s.theta_imaging)]
            self._action("angles")
            self._action("confirm_angles")
            self._action("capture")
            self._action("save")
            self.gui_saved = gui.add_markdown("")
        with gui.add_folder("3 · Plan", expand_by_default=True):
            self.gui_plan = gui.add_markdown("No plan yet.")
        with gui.add_folder(ARM_FOLDER, expand_by_default=False) as self.folder_arm:
            self.gui_dial = gui.add_html("")
        self._arm_opened = False
        with gui.add_folder("5 · Verify", expand_by_default=False):
            self._action("verify")
            self.gui_verify = gui.add_markdown("")
        with gui.add_folder("Rehearsal", expand_by_default=s.rehearsal):
            self.gui_trainee = gui.add_text("Trainee", s.trainee)
            self._action("start_attempt")
            self._action("score")
            self.gui_score = gui.add_markdown(
                "" if s.history is not None else "This case has no ground truth: no rehearsal."
            )
            self.gui_history = gui.add_uplot(
                (np.array([0.0, 1.0]),) + tuple(np.array([np.nan, np.nan]) for _ in HISTORY_SERIES),
                (viser.uplot.Series(label="attempt"),)
                + tuple(viser.uplot.Series(label=label, stroke=colour, width=2) for label, colour in HISTORY_SERIES),
                title="attempts (mm)",
                aspect=1.6,
                visible=False,
                scales={"x": {"time": False}},
            )

    def _guard(self, action) -> None:
        """A tab-only action (layout, zoom, camera): a failure is written under the pick selector, never raised."""
        try:
            action()
        except Exception as exc:  # noqa: BLE001 - a drawing failure must not kill the callback thread silently
            self.notice = f"{type(exc).__name__}: {exc}"  # this tab's own: the shared session is not touched
            self.refresh(Event(frozenset({Change.ERRORS})))

    def _kind_chosen(self) -> None:
        self.kind = self.gui_kind.value
        self.refresh(Event(frozenset({Change.PICKS})))

    def _upload(self, n: str, button) -> None:
        from planner3d.io.images import read_image_bytes

        s = self.session
        s.run(
            "upload",
            lambda: s.upload_calibration_image(
                n, read_image_bytes(button.value.content, button.value.name)[0], by=self.id
            ),
            by=self.id,
        )

    def _set(self, handle, attribute: str, value) -> None:
        """Set a GUI property only when it changes (every set is a websocket message)."""
        key = (id(handle), attribute)
        if self._shown.get(key, object()) != value:
            self._shown[key] = value
            setattr(handle, attribute, value)

    # ---- redraw ------------------------------------------------------------------------------
    def _wanted_stage(self) -> str:
        s = self.session
        targeting = s.picks is not None or len(s.calibration_images) < len(s.names)  # pre-calibrated: none
        return "target" if targeting else "calibration"

    def refresh(self, event: Event) -> None:
        """Draw the session's state in this tab (panel always; images when they changed); never
        under the session's lock (it reads the session's latest result)."""
        s, changed = self.session, event.changes
        with self.lock, self.client.atomic():
            if event.by == self.id:
                self.notice = ""
            elif event.by is not None and event.summary:
                self.notice = f"another tab changed the shared session: {event.summary}"  # issue 19 item 10
            if self._stage != self._wanted_stage():
                self.images = self._stage_images()
                self.viewports = {n: fitted_viewport(self._size(n), PLANE_WIDTH, TEXTURE_WIDTH) for n in s.names}
                self._build_planes(preview=False)
            if changed == {Change.LIVE}:  # 25 times a second: only the joint table and the capture button
                self._set(self.gui_dial, "content", self._dial_html())
                reason = s.why_not("capture")
                self._set(self._actions["capture"], "disabled", reason is not None)
                return
            if changed == {Change.CLICK}:  # a click's pick and curve, at once; the snap and the plan follow
                for n in s.names:
                    self._draw_marks(n, (event.click[1],))
            else:
                self._refresh_panel()
                if changed & {
                    Change.ALL,
                    Change.PICKS,
                    Change.PLAN,
                    Change.REHEARSAL,
                    Change.IMAGES,
                    Change.CALIBRATION,
                }:
                    for n in s.names:
                        self._draw_marks(n)
                    self._draw_loupe()
        if changed == {Change.CLICK}:
            self.client.flush()  # viser sends in windows of 1/60 s (its message buffer): this one now

    def _refresh_panel(self) -> None:
        s = self.session
        self._refresh_controls(STEPS)
        progress = s.progress
        self._set(self.gui_progress, "visible", progress is not None)
        if progress is not None:
            self._set(self.gui_progress, "value", round(100.0 * progress[1], 1))
        c = s.calibration
        self._set(self.gui_report, "content", report_markdown(c) if c is not None else "")
        if c is not None and not self.gui_residuals.visible:
            self.gui_residuals.image = residual_picture(s.case, c)
            self.gui_residuals.visible = True
        self._set(self.gui_snap_curve, "value", s.snap_curve)
        self._set(self.gui_snap_feature, "value", s.snap_feature)
        for handle, value in zip(self.gui_theta, s.theta_imaging):
            if "angles" not in s.errors:
                self._set(handle, "value", f"{value:g}")
        self._set(self.gui_picks, "content", self._picks_markdown())
        verdict = s.verdict()
        used = ""
        if s.plan is not None and s.result is not None:  # the angles this plan was made with (issue 19 item 2)
            theta = s.result.input.theta_imaging_deg
            used = "\n\nPlanned with the imaging angles " + " · ".join(
                f"θ{i + 1} {v:.{d}f}°" for i, (v, d) in enumerate(zip(theta, s.digits()))
            )
        self._set(self.gui_plan, "content", plan_markdown(s.plan, verdict, s.digits()) + used)
        self._open_arm_folder(s.step() == STEPS.index("set the arm"))
        self._set(self.gui_dial, "content", self._dial_html())
        self._set(self.gui_saved, "content", s.messages.get("save", ""))
        v = s.verification
        from planner3d.workflow.verify import verification_table

        self._set(
            self.gui_verify,
            "content",
            "" if v is None else "```\n" + verification_table(v, s.case.joint_step_deg) + "\n```",
        )
        self._refresh_rehearsal()

    def _open_arm_folder(self, highlighted: bool) -> None:
        """Open the arm's section the first time the step strip highlights it (viser opens a folder
        only as it is made: it is made again, open, in its place); the surgeon may close it again."""
        if highlighted and not self._arm_opened:
            order, old = self.folder_arm.order, self.gui_dial
            self.folder_arm.remove()
            self._shown = {key: v for key, v in self._shown.items() if key[0] != id(old)}
            gui = self.client.gui
            with gui.add_folder(ARM_FOLDER, order=order, expand_by_default=True) as self.folder_arm:
                self.gui_dial = gui.add_html("")
            self._arm_opened = True

    def _refresh_controls(self, steps: tuple[str, ...]) -> None:
        """The step strip, the next step, each button enabled or not (the reason as its hint), each control's error."""
        s = self.session
        self._set(self.gui_steps, "content", steps_html(s.step(), steps))
        self._set(self.gui_next, "content", "**Next:** " + s.next_instruction(self.kind))
        notice = f"<span style='color:#f08c00'>⚠ {self.notice}</span>" if self.notice else ""
        self._set(self.gui_notice, "content", notice)
        reasons = {}
        for action, button in self._actions.items():
            reasons[action] = s.why_not(action, self.kind)
            self._set(button, "disabled", reasons[action] is not None)
            self._set(button, "hint", reasons[action])
        for action, line in self._errors.items():
            # a control's error while it stands (a reason to refuse it now), else why it is disabled
            # (issue 19 items 6 and 7: the reason visible without hovering; no message outliving its cause)
            error = s.errors.get(action, "")
            if error and action in s.stale_errors():
                error = ""
            reason = reasons.get(action)
            if error:
                content = f"<span style='color:#e03131'>⚠ {error}</span>"
            elif reason:
                content = f"<span style='color:#868e96;font-size:0.85em'>{reason}</span>"
            else:
                content = ""
            self._set(line, "content", content)

    def _picks_markdown(self) -> str:
        s = self.session
        picks = s.picks
        if picks is None:
            return ""
        unconfirmed = s.unconfirmed
        lines = []
        for p in picks.picks():
            snaps = ([p.feature] if p.feature else []) + (
                [f"curve {p.curve_distance_px:.1f} px"] if p.source == "curve" else []
            )
            warn = (
                " **⚠ " + unconfirmed[(p.view, p.kind)] + "**"
                if (p.view, p.kind) in unconfirmed
                else (f" · moved {p.moved_px:.1f} px" if p.moved_px > 0.05 else "")
            )
            x, y = p.point_px
            lines.append(f"- {p.view} **{p.kind}** ({x:.1f}, {y:.1f}) {' · '.join(snaps)}{warn}")
        return "\n".join(lines)

    def _dial_html(self) -> str:
        """The arm's table: the angles to dial only for a plan that may be set (issue 19 item 1)."""
        s = self.session
        plan = s.plan
        settable = s.settable()
        target = dial_angles_deg(plan) if plan is not None and settable else None
        reading = s.live_reading
        current = reading.theta_deg if reading is not None and reading.is_live else None
        if plan is not None and not settable:
            verdict = s.verdict()
            status = f"NOT SETTABLE ({verdict.status}): " + "; ".join(verdict.reasons[:2])
        elif reading is None:
            status = "Dial each joint until the LCD shows its number (no live arm connected)."
        else:
            status = f"live · {reading.port}" if reading.is_live else f"{reading.status.value}: {reading.message}"
        step = s.live_step_deg if s.live_step_deg is not None else np.asarray(s.case.joint_step_deg)
        return joint_table_html(target, current, step, status, s.digits())

    def _refresh_rehearsal(self) -> None:
        s = self.session
        attempt = s.last_attempt
        if s.history is None:
            return
        self._set(
            self.gui_score,
            "content",
            score_markdown(attempt.score)
            if attempt is not None
            else ("Attempt running: pick, then **Score attempt**." if s.rehearsal else ""),
        )
        attempts = s.attempts()
        if len(attempts) >= 1:
            data = history_plot_data(attempts)
            key = tuple(a.id for a in attempts)
            if self._shown.get((id(self.gui_history), "data")) != key:
                self._shown[(id(self.gui_history), "data")] = key
                self.gui_history.data = data
            self._set(self.gui_history, "visible", True)

    # ---- marks on the picking planes ---------------------------------------------------------
    def _draw_marks(self, n: str, kinds: tuple[str, ...] | None = None) -> None:
        """What is drawn on view ``n``'s picking plane (module docstring), in its viewport: the
        marks of ``kinds`` only (a pick's first redraw), or everything (None)."""
        s = self.session
        root = f"/picking/{n}/marks"
        sc = self.client.scene
        picks = s.picks
        if kinds is None:
            sc.remove_by_name(root)
        if picks is None:
            return
        v = self.viewports[n]
        other = picks.other(n)
        unconfirmed = s.unconfirmed
        labels = self._placed_labels(n)
        for kind in kinds or s.kinds:
            base = f"{root}/{kind}"
            if kinds is not None:
                sc.remove_by_name(base)
            p = picks.get(n, kind)
            point = None if p is None else np.array([p.point_px], dtype=np.float64)
            if p is not None and v.inside(point)[0]:
                at = v.local_from_pixel(point)[0]
                self._segments(f"{base}/ring", circle(at, RING_RADIUS), kind_colour(kind), 2.5)
                if (n, kind) in unconfirmed:
                    clicked = v.local_from_pixel(np.array([p.clicked_px]))[0]
                    self._segments(f"{base}/moved", np.array([[at, clicked]]), (255, 255, 255), 1.5)
                self._draw_label(f"{base}/label", *labels[kind])
            active = kind == self.kind
            if picks.get(other, kind) is not None and (active or p is not None):
                curve = picks.curve(n, kind)
                if curve is not None and len(curve) > 1:
                    colour = kind_colour(kind) if active else faint(kind_colour(kind))
                    self._polyline(f"{base}/curve", v, curve, colour, 2.5 if active else 1.0)
        if kinds is not None:
            return
        suggestion = s.suggestion_for(self.kind)
        if suggestion is not None and suggestion[0] == n and v.inside(np.array([suggestion[1].point_px]))[0]:
            at = v.local_from_pixel(np.array([suggestion[1].point_px]))[0]
            r = RING_RADIUS
            self._segments(
                f"{root}/suggestion",
                np.array([[at - [r, 0], at + [r, 0]], [at - [0, r], at + [0, r]]]),
                (255, 255, 255),
                1.5,
            )
        needle = needle_world(s)
        if needle is not None:
            line = np.linspace(needle[0], needle[1], 40)
            self._polyline(f"{root}/needle", v, s.calibration.views[n].project_raw(line), NEEDLE_COLOUR, 3.0)
        truth = s.case.ground_truth
        if s.revealed and truth is not None and n in truth.views:
            vt = truth.views[n]
            for k in ("entry", "target"):
                px = np.asarray(getattr(vt, f"{k}_px"), dtype=np.float64)
                if v.inside(px[np.newaxis])[0]:
                    at = v.local_from_pixel(px[np.newaxis])[0]
                    r = RING_RADIUS * 1.4
                    self._segments(
                        f"{root}/truth_{k}",
                        np.array([[at - [r, r], at + [r, r]], [at - [r, -r], at + [r, -r]]]),
                        TRUTH_COLOUR,
                        2.0,
                    )
                    self._draw_label(f"{root}/truth_label_{k}", *labels[f"true {k}"])

    def _placed_labels(self, n: str) -> dict[str, tuple[str, Array, Array]]:
        """Every label on view ``n``'s plane (picks, and the truth once revealed) placed so that none
        overlaps another or a mark (``placement.place_labels``): key -> (text, box centre, anchor), plane-local."""
        s, v = self.session, self.viewports[n]
        items = []
        for kind in s.kinds:
            p = s.picks.get(n, kind)
            px = None if p is None else np.asarray(p.point_px, dtype=np.float64)
            if px is not None and v.inside(px[np.newaxis])[0]:
                text = self.label(kind)
                if (n, kind) in s.unconfirmed:
                    text += f" · moved {np.linalg.norm(px - np.asarray(p.clicked_px, dtype=np.float64)):.0f} px?"
                items.append((kind, text, px))
        truth = s.case.ground_truth
        if s.revealed and truth is not None and n in truth.views:
            for k in ("entry", "target"):
                px = np.asarray(getattr(truth.views[n], f"{k}_px"), dtype=np.float64)
                if v.inside(px[np.newaxis])[0]:
                    items.append((f"true {k}", f"true {k}", px))
        if not items:
            return {}
        anchors = v.local_from_pixel(np.array([px for _, _, px in items]))
        sizes = np.array([label_size(text, PICK_LABEL_HEIGHT) for _, text, _ in items])
        centres = place_labels(anchors, sizes, LABEL_CLEARANCE)
        return {key: (text, c, a) for (key, text, _), c, a in zip(items, centres, anchors)}

    def _draw_label(self, name: str, text: str, centre: Array, anchor: Array) -> None:
        """A placed label (``_placed_labels``), with a leader line from its mark when it had to move away."""
        self.client.scene.add_label(
            name,
            text,
            position=(*centre, -1.0),
            anchor="center-center",
            font_size_mode="scene",
            font_scene_height=PICK_LABEL_HEIGHT,
        )
        if np.max(np.abs(centre - anchor)) > LABEL_CLEARANCE + 2.5 * PICK_LABEL_HEIGHT + 1e-6:
            self._segments(f"{name}_leader", np.array([[anchor, centre]]), (200, 200, 200), 1.0)

    def _segments(self, name: str, segments_local: Array, colours, thickness: float) -> None:
        """Segments (N, 2, 2) in plane-local units, drawn just in front of their plane (``name`` is under the plane's
        node)."""
        lift = np.full(segments_local.shape[:2] + (1,), -0.5)
        self.client.scene.add_line_segments(
            name, np.concatenate([segments_local, lift], axis=2), colours, thickness=thickness, thickness_units="screen"
        )

    def _polyline(self, name: str, v: Viewport, pixels: Array, colour, thickness: float) -> None:
        """A polyline (M, 2) in raw px, its segments on the plane only."""
        keep = v.inside(pixels, margin=0.0)
        local = v.local_from_pixel(pixels)
        segments = np.stack([local[:-1], local[1:]], axis=1)[keep[:-1] & keep[1:]]
        if len(segments):
            self._segments(name, segments, colour, thickness)

    def _draw_loupe(self) -> None:
        """The selected kind's picks magnified (x4) with a crosshair, both views side by side."""
        s = self.session
        picks = s.picks
        if picks is None or all(picks.get(n, self.kind) is None for n in s.names):
            self._set(self.gui_loupe, "visible", False)
            return
        tiles = []
        for n in s.names:
            pick = picks.get(n, self.kind)
            h = LOUPE_HALF_PX
            tile = np.full((2 * h * LOUPE_SCALE, 2 * h * LOUPE_SCALE, 3), 40, np.uint8)  # not picked in this view yet
            if pick is not None:
                centre = np.array(pick.point_px, dtype=np.float64)
                cut = Viewport(
                    self._size(n), (2.0 * h, 2.0 * h), 2 * h * LOUPE_SCALE, (float(centre[0]), float(centre[1]))
                )
                cut = Viewport(
                    cut.image_size,
                    cut.plane_size,
                    cut.texture_width,
                    cut.centre_px,
                    zoom=max(cut.image_size) / (2.0 * h),
                )
                tile = cut.texture(self.images[n]).copy()
                mid = h * LOUPE_SCALE
                colour = np.array(kind_colour(self.kind), np.uint8)
                tile[mid, :][::2] = colour
                tile[:, mid][::2] = colour
                clicked = (np.array(pick.clicked_px) - centre) * LOUPE_SCALE + mid
                cx, cy = np.round(clicked).astype(int)
                if 0 <= cx < tile.shape[1] and 0 <= cy < tile.shape[0]:
                    tile[max(cy - 2, 0) : cy + 3, max(cx - 2, 0) : cx + 3] = 255
            tiles.append(tile)
            tiles.append(np.full((tile.shape[0], 4, 3), 60, np.uint8))
        self.gui_loupe.image = np.concatenate(tiles[:-1], axis=1)
        self._set(self.gui_loupe, "visible", True)
