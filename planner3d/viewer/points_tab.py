"""The viewer on a pre-calibrated case (no arm): one tab's panel and the shared 3D scene of a ``PointsSession``.

The 2D picking layout is the planning viewer's (``tab.Tab``: both X-rays side by side, per-image
zoom and pan cut by the server from the full-resolution image, the active point's epipolar curve
in the other image, the finished points' curves faintly, a pick the snap moved drawn moved with
the distance, the loupe); this tab only brings its own panel: the step strip calibrate (done:
pre-calibrated) → pick → export, the named points with their pixels, 3D positions and residuals,
the CSV export, and the plan's controls disabled with the reason (the case has no arm).

The 3D layout (``PointsWorld``): both sources, their image frusta with the images, the picks and
their rays, the triangulated points with their names.
"""

from __future__ import annotations

import html

import numpy as np
import numpy.typing as npt
import viser

from planner3d.geometry.camera import decompose_projection
from planner3d.viewer import scene
from planner3d.viewer.placement import DetectorImage, detector_image, world_from_pixel
from planner3d.viewer.points import (
    STEPS,
    NamedPoint,
    PointsSession,
    common_field_centre,
    default_export_folder,
)
from planner3d.viewer.session import Change, Event
from planner3d.viewer.tab import Tab
from planner3d.viewer.world import VIEW_COLOURS, kind_colour

Array = npt.NDArray[np.float64]

#: The detector plane drawn this many times farther from its source than the common field's middle
#: (another tool's calibration gives no source-to-image distance in mm; a biplane rig's subject
#: sits about halfway).
DETECTOR_FACTOR = 2.0


def points_html(points: tuple[NamedPoint, ...], names: tuple[str, ...], unconfirmed: dict[tuple[str, str], str]) -> str:
    """The points panel, one short line each (legible in a narrow panel): per point its name, its
    pixel in each view (how the snap placed it), its 3D position (mm) and residuals (px)."""

    def row(what: str, value: str, note: str = "", grey: bool = False) -> str:
        colour = "color:#868e96;" if grey else ""
        return (
            f"<tr><td style='padding-right:8px'>{what}</td><td style='{colour}padding-right:8px'>{value}</td>"
            f"<td style='color:#868e96'>{note}</td></tr>"
        )

    rows = []
    for p in points:
        rows.append(
            f"<tr><td colspan=3 style='white-space:normal;padding-top:4px'><b>{html.escape(p.name)}</b></td></tr>"
        )
        for n in names:
            if p.px[n] is None:
                rows.append(row(html.escape(n), "–", grey=True))
                continue
            note = p.snap[n] or "click"
            if (n, p.id) in unconfirmed:
                note += f" · <b style='color:#f08c00'>⚠ moved {p.moved_px[n]:.1f}</b>"
            elif p.moved_px[n] > 0.05:
                note += f" · moved {p.moved_px[n]:.1f}"
            rows.append(row(html.escape(n), f"{p.px[n][0]:.2f}, {p.px[n][1]:.2f}", note))
        if p.world_mm is None:
            reason = "behind a source" if all(p.px[n] is not None for n in names) else "pick in both"
            rows.append(row("3D", reason, grey=True))
        elif p.on_curve:  # a pick put on the other's curve: both residuals are zero by construction
            rows.append(row("3D mm", ", ".join(f"{v:.2f}" for v in p.world_mm), "on the curve by construction"))
        else:
            residuals = f"epi {p.epipolar_px:.2f} · reproj {p.reprojection_px:.2f}"
            rows.append(row("3D mm", ", ".join(f"{v:.2f}" for v in p.world_mm), residuals))
    table = "<table style='font-size:0.78em;border-collapse:collapse;white-space:nowrap'>" + "".join(rows) + "</table>"
    return table + (
        "<div style='font-size:0.72em;color:#adb5bd'>px: raw image pixels (moved: by the snap). epi: distance "
        "from the other view's epipolar line; reproj: RMS reprojection error (both corrected px).</div>"
    )


class PointsWorld:
    """The shared 3D scene of a pre-calibrated case (module docstring); the renderer's ``world``."""

    def __init__(self, server: viser.ViserServer, session: PointsSession) -> None:
        self.server = server
        self.session = session
        self.middle = common_field_centre(session.views)
        self.placements: dict[str, DetectorImage] = {}
        for i, n in enumerate(session.names):
            P = session.views[n].P
            _, R, C = decompose_projection(P)
            h, w = session.images[n].shape[:2]
            self.placements[n] = placement = detector_image(
                P, (w, h), DETECTOR_FACTOR * float(R[2] @ (self.middle - C))
            )
            scene.add_carm_pose(server, f"/views/{n}", placement, VIEW_COLOURS[i % 2])
            scene.add_detector_image(server, f"/views/{n}/image", session.images[n], placement)
        self.draw(frozenset({"points"}))

    def centre(self) -> Array:
        """Where the 3D layout's camera looks: the middle of the two views' common field."""
        return self.middle

    def draw(self, changed: frozenset[str]) -> None:
        """The picks on the images, their rays and the triangulated points (after a change of the points)."""
        if not changed & {"points", "picks"}:
            return
        s = self.session
        with self.server.atomic():
            scene.remove(self.server, "/rays")
            for n in s.names:
                scene.remove(self.server, f"/views/{n}/image/picks")
            for i, n in enumerate(s.names):
                placement, view = self.placements[n], s.views[n]
                for p in (p for p in s.picks.picks() if p.view == n):
                    scene.image_point(
                        self.server, f"/views/{n}/image/picks/{p.kind}", placement, p.point_px, kind_colour(p.kind), 6.0
                    )
                    end = world_from_pixel(placement, view.distortion.to_corrected(p.point_px[np.newaxis]))[0]
                    scene.world_segments(
                        self.server, f"/rays/{p.kind}/{n}", placement.source_mm, end, VIEW_COLOURS[i % 2], 1.0
                    )
            for p in s.points():
                if p.world_mm is not None:
                    self.server.scene.add_icosphere(
                        f"/rays/{p.id}/point", radius=1.5, color=kind_colour(p.id), position=p.world_mm
                    )
                    self.server.scene.add_label(f"/rays/{p.id}/label", p.name, position=p.world_mm + [0.0, 0.0, 3.0])


class PointsTab(Tab):
    """One client's view of a ``PointsSession``: the planning tab's picking layout, this mode's panel."""

    session: PointsSession

    def _stage_images(self) -> dict[str, np.ndarray]:
        self._stage = "target"
        return self.session.images

    def label(self, kind: str) -> str:
        return self.session.point_names.get(kind, kind)

    def set_kind(self, kind: str) -> None:
        self.kind = kind
        self._set(self.gui_kind, "options", tuple(self.label(k) for k in self.session.kinds))
        self._set(self.gui_kind, "value", self.label(kind))
        self._set(self.gui_name, "value", self.label(kind))

    def _kind_chosen(self) -> None:
        chosen = next((k for k in self.session.kinds if self.label(k) == self.gui_kind.value), None)
        if chosen is not None and chosen != self.kind:
            self.set_kind(chosen)
            self.refresh(Event(frozenset({Change.PICKS})))

    def click(self, n: str, px: npt.ArrayLike) -> None:
        """A pick of the selected point (its move judged at this tab's zoom); once it is in both
        images, the next point is selected (a new one if none is left)."""
        s = self.session
        kind = self.kind
        s.run("pick", lambda: s.pick(n, kind, px, self.image_px_per_screen_px(n)))
        if all(s.picks.get(m, kind) is not None for m in s.names):
            missing = [k for k in s.kinds if any(s.picks.get(m, k) is None for m in s.names)]
            self.set_kind(missing[0] if missing else s.run("new_point", s.new_point) or kind)
        self.refresh(Event(frozenset({Change.PICKS})))

    def _new_point(self) -> None:
        point = self.session.run("new_point", self.session.new_point)
        if point is not None:
            self.set_kind(point)
        self.refresh(Event(frozenset({Change.PICKS})))

    def _rename(self) -> None:
        s = self.session
        s.run("rename", lambda: s.rename(self.kind, self.gui_name.value))
        self.set_kind(self.kind)
        self.refresh(Event(frozenset({Change.PICKS})))

    def _download(self) -> None:
        s = self.session
        text = s.run("download", s.csv_text)
        if text is not None:
            name = s.csv_filename()
            self.client.send_file_download(name, text.encode("utf-8"), save_immediately=True)
            s.messages["download"] = f"Sent `{name}` to this browser's downloads"
            self.refresh(Event(frozenset({Change.POINTS})))

    def _build_panel(self) -> None:
        s, gui = self.session, self.client.gui
        self._errors: dict[str, viser.GuiMarkdownHandle] = {}
        self._actions: dict[str, viser.GuiButtonHandle] = {}
        case = s.case
        presets = self._build_header(STEPS, ("overview",))
        self._layout_only["3D"].append(presets)
        with gui.add_folder("1 · Calibrate ✓", expand_by_default=False):
            files = ", ".join(f"{v.name}: `{v.calibration['file']}` ({v.calibration['format']})" for v in case.views)
            gui.add_markdown(f"Pre-calibrated by another tool: {files}.")
            self._button("Calibrate", "calibrate", lambda: None, hint=s.why_not("calibrate"))
        with gui.add_folder("2 · Pick", expand_by_default=True):
            labels = tuple(self.label(k) for k in s.kinds)
            self.gui_kind = gui.add_dropdown("Point", labels, initial_value=self.label(self.kind))
            self.gui_kind.on_update(lambda _: self._guard(self._kind_chosen))
            self._errors["pick"] = gui.add_markdown("")
            self.gui_name = gui.add_text("Name", self.label(self.kind))
            self._button("Rename point", "rename", self._rename)
            self._button("New point", "new_point", self._new_point)
            self.gui_snap_curve = gui.add_checkbox(
                "Snap to the epipolar curve", s.snap_curve, hint="when no bead is found under the click"
            )
            self.gui_snap_feature = gui.add_checkbox(
                "Snap to beads", s.snap_feature, hint="the sub-pixel centre of the bead under the click"
            )
            for box in (self.gui_snap_curve, self.gui_snap_feature):
                box.on_update(
                    lambda _: s.run("pick", lambda: s.set_snaps(self.gui_snap_curve.value, self.gui_snap_feature.value))
                )
            self.gui_beads = gui.add_markdown("")
            self._button(
                "Confirm moved picks",
                "confirm",
                lambda: s.run("confirm", s.confirm),
                hint="the snap moved a pick far from the click",
            )
            self._button("Undo", "undo", lambda: s.run("undo", s.undo), icon=viser.Icon.ARROW_BACK_UP)
            self._button(
                "Remove selected point's picks", "remove", lambda: s.run("remove", lambda: s.remove(self.kind))
            )
            self.gui_loupe = gui.add_image(
                np.zeros((8, 16, 3), np.uint8), label="loupe: the selected point in both images (x4)", visible=False
            )
            self.gui_points = gui.add_html("")
        with gui.add_folder("3 · Export", expand_by_default=True):
            self.gui_folder = gui.add_text(
                "Folder", str(default_export_folder()), hint="the CSV is written here (never into the case's folder)"
            )
            self._button(
                "Export CSV",
                "export",
                lambda: s.run("export", lambda: s.export_csv(self.gui_folder.value)),
                icon=viser.Icon.DOWNLOAD,
            )
            self._button("Download CSV", "download", self._download, hint="to this browser's downloads")
            self.gui_exported = gui.add_markdown("")
        with gui.add_folder("Plan (not for this case)", expand_by_default=False):
            gui.add_markdown(f"No plan: {s.why_not('plan')}.")
            self._button("Plan", "plan", lambda: None, hint=s.why_not("plan"))

    def _refresh_panel(self) -> None:
        s = self.session
        self._refresh_controls(STEPS)
        self._set(self.gui_kind, "options", tuple(self.label(k) for k in s.kinds))
        self._set(self.gui_kind, "value", self.label(self.kind))
        self._set(self.gui_beads, "content", s.beads_status())
        self._set(self.gui_snap_curve, "value", s.snap_curve)
        self._set(self.gui_snap_feature, "value", s.snap_feature)
        self._set(self.gui_points, "content", points_html(s.points(), s.names, s.unconfirmed))
        self._set(
            self.gui_exported, "content", "  \n".join(s.messages[k] for k in ("export", "download") if k in s.messages)
        )
