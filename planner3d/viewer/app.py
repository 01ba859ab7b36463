"""The planning viewer: one case in a viser browser scene, the workflow panel in theatre order.

**Panel** (thesis Chapter 6, Figure 7.2): 1. Calibration (the two calibration images, Calibrate
with progress, the thesis's error report with its verdict and reasons, the residual plot,
Proceed); 2. Targeting (wrist markers auto-labelled or clicked, entry and target on either image
with the other view's epipolar curve, curve snap, patch-match suggestion, feature snap, undo; the
imaging-time joint angles typed or from the live arm); 3. Plan (the five angles as the LCD shows
them, depth, reachability, flags). Rehearsal and the live arm have their own folders.

**Scene** (world = the calibration object's frame, mm): both C-arm poses (source, frustum, the
image on its detector plane), rays through the picks, the calibration volume, the target vector,
the needle with depth ticks, the gyro-centre, uncertainty ellipsoids, the arm at imaging (ghost)
and at the plan, camera presets.

Every number comes from the core: ``calibrate_case``, ``PickSession`` (stereo functions),
``plan_from_picks``, ``label_wrist_markers``, ``snap_pick``, ``score_attempt``. The handlers
(``pick``, ``calibrate``, ``proceed``...) are methods that tests call without a browser.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import viser

from planner3d.arm.description import N_JOINTS, load_arm
from planner3d.viewer.hosts import http_url
from planner3d.detection.snap import snap_pick
from planner3d.detection.wrist_markers import label_wrist_markers, snap_to_candidate
from planner3d.errors import PlannerError
from planner3d.geometry.stereo import PICK_SIGMA_PX
from planner3d.io.case import RecordedCase, load_case
from planner3d.workflow.plots import calibration_plot
from planner3d.io.images import read_image_bytes
from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.readout.reader import JointReader, Reading
from planner3d.readout.simulator import SimulatedArm
from planner3d.rehearsal.history import Attempt, AttemptHistory
from planner3d.rehearsal.scoring import score_attempt
from planner3d.viewer import scene
from planner3d.viewer.live_arm import LiveArmFollower, joint_table_html
from planner3d.viewer.picking import PickSession
from planner3d.viewer.placement import detector_image, look_from, pixel_from_ray, world_from_pixel
from planner3d.viewer.text import error_colours, plan_markdown, report_markdown, score_markdown
from planner3d.viewer.uploads import case_with_calibration_image, default_copy_folder, write_case_copy
from planner3d.workflow.calibrate import CaseCalibration, calibrate_case, nominal_projection
from planner3d.workflow.plan import Picks, Plan, marker_candidates_of, plan_from_picks
from planner3d.workflow.verify import Verification, parse_verify, verification_table, verify_case

Array = npt.NDArray[np.float64]

VIEW_COLOURS = ((230, 80, 40), (40, 120, 230))
KIND_COLOURS = {"entry": (40, 200, 60), "target": (230, 40, 40)}
MARKER_COLOUR = (240, 200, 0)
TRUTH_COLOUR = (255, 0, 255)
SUGGESTION_COLOUR = (0, 230, 230)
#: Depth ticks along the planned needle, every this many mm.
TICK_MM = 10.0


def feature_snapper_for(images: dict[str, np.ndarray], candidates: dict[str, Array]):
    """The feature snap as ``planner3d plan`` applies it (``refine_picks``): a marker click takes the
    marker candidate within 5 px (thesis 6.2), entry and target snap to the feature under them."""

    def snapper(view: str, click: Array, kind: str) -> tuple[Array, str] | None:
        if kind in ("entry", "target"):
            result = snap_pick(images[view], click, "auto")
            return None if result.feature == "none" else (np.array(result.point_px), result.feature)
        centre = snap_to_candidate(candidates[view], click)
        return None if centre is None else (centre, "marker")

    return snapper


class PlannerViewer:
    """A viser server showing one recorded case.

    Args:
        case: the loaded case.
        host, port: where to serve (viser takes the next free port if ``port`` is taken).
        history_path: the rehearsal database (default: the user's data folder).
        rehearsal: start in rehearsal mode (expert picks hidden) if the case has ground truth.
    """

    def __init__(
        self, case: RecordedCase, host: str = "127.0.0.1", port: int = 8080, *, history_path: str | Path | None = None, rehearsal: bool = False
    ) -> None:
        self.case = case
        self.arm = load_arm(case.arm_path())
        self.markers = case.load_wrist_markers()
        self.lock = threading.RLock()
        self.calibration: CaseCalibration | None = None
        self.session: PickSession | None = None
        self.plan: Plan | None = None
        self.plan_error = ""
        self.theta_imaging = np.array(case.joint_angles_deg if case.joint_angles_deg is not None else np.zeros(N_JOINTS), dtype=np.float64)
        # A trainee's copy (ground truth, no picks) opens in rehearsal mode.
        self.rehearsal = case.ground_truth is not None and (rehearsal or not case.selections)
        self.expert_selections = expert_selections(case)
        self.verify_block = parse_verify(case)
        self.verification: Verification | None = None
        self.attempt_started = time.monotonic()
        self.last_pick: tuple[str, str, Array] | None = None
        self.history = AttemptHistory(history_path) if case.ground_truth is not None else None
        self.live: LiveArmFollower | None = None
        self.simulated_arm: SimulatedArm | None = None
        self.live_reading: Reading | None = None
        names = [v.name for v in case.views]
        self.names = names
        self.calibration_images = {n: case.load_image(n, "calibration") for n in names}
        self.target_images = {n: case.load_image(n, "target") for n in names if case.view(n).target_image is not None}
        shape = self.calibration_images[names[0]].shape
        self.placements = {n: detector_image(nominal_projection(case, n, shape), _size(shape), case.carm.sid_mm) for n in names}
        self.urdf_path = scene.urdf_path_for(self.arm, bundled=case.arm is None)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.server.scene.set_up_direction("+z")
        # No share button: viser's share URL would tunnel the patient images to the internet.
        self.server.gui.configure_theme(control_width="large", show_share_button=False)
        self._build_views()
        self._build_gui()
        self.server.on_client_connect(self._on_connect)

    # ---- serving ---------------------------------------------------------------------------
    @property
    def url(self) -> str:
        """The address the server really got (viser moves to the next port when one is taken)."""
        return http_url(self.server.get_host(), self.server.get_port())  # IPv6 bracketed

    def stop(self) -> None:
        """Stop the live arm (and its simulator) and the server."""
        if self.live is not None:
            self.live.close()
        if self.simulated_arm is not None:
            self.simulated_arm.close()
        self.server.stop()

    def _on_connect(self, client: viser.ClientHandle) -> None:
        client.camera.near = 5.0
        client.camera.far = 20000.0
        self.camera_preset(client, "overview")

    # ---- 1. calibration ----------------------------------------------------------------------
    def calibrate(self) -> CaseCalibration:
        """Run ``calibrate_case`` with progress in the panel, then show the report and the volume."""
        self.gui_calibrate.disabled = True
        self.gui_progress.visible = True

        def progress(stage: str, fraction: float) -> None:
            self.gui_progress.value = float(np.clip(100.0 * fraction, 0, 100))
            self.gui_stage.content = f"*{stage}*"

        try:
            calibration = calibrate_case(self.case, progress=progress)
        except PlannerError as exc:
            self.gui_stage.content = f"**Calibration failed:** {exc}"
            raise
        finally:
            self.gui_calibrate.disabled = False
        with self.lock:
            self.calibration = calibration
            shape = self.calibration_images[self.names[0]].shape
            self.placements = {n: detector_image(calibration.views[n].P, _size(shape), self.case.carm.sid_mm) for n in self.names}
            self._build_views()
            self._draw_calibration_volume()
            self.gui_report.content = report_markdown(calibration)
            self.gui_residuals.image = residual_picture(self.case, calibration)
            self.gui_residuals.visible = True
            self.gui_proceed.disabled = not calibration.accepted
        return calibration

    def upload_calibration_image(self, view: str, content: bytes, name: str) -> None:
        """Use an uploaded calibration image (raster or DICOM) for ``view``: written as a new case, then shown."""
        image, _ = read_image_bytes(content, name)
        case = case_with_calibration_image(self.case, view, image)
        with self.lock:
            self.case = case
            self.calibration_images = {n: case.load_image(n, "calibration") for n in self.names}
            self.calibration = None
            self.gui_proceed.disabled = True
            self.gui_report.content = ""
            self._build_views()
            self.gui_cal_images.content = f"Calibration images of `{case.folder}`"

    def proceed(self) -> PickSession:
        """To targeting: the target images, the pick session (with the case's picks unless rehearsing)."""
        if self.calibration is None or not self.calibration.accepted:
            raise PlannerError("calibrate (and pass the thesis's error report) before targeting")
        if len(self.target_images) != 2:
            raise PlannerError(f"{self.case.name}: the case has no target images (a calibration-only case)")
        with self.lock:
            self.marker_candidates = {
                n: marker_candidates_of(self.case, self.target_images[n], self.markers, str(self.case.image_path(n, "target"))) for n in self.names
            }
            self.feature_snapper = feature_snapper_for(self.target_images, self.marker_candidates)
            self.session = PickSession(
                self.calibration.views, self.target_images, tuple(self.markers.ids), self.feature_snapper, snap_to_curve=self.gui_snap_curve.value
            )
            if self.case.selections and not self.rehearsal:
                self._load_recorded_selections()
            self.attempt_started = time.monotonic()
            for n in self.names:
                self.nodes[n]["calibration"].visible = False
                self.nodes[n]["target"].visible = True
            self.gui_calibration.expand_by_default = False
            self.gui_targeting.expand_by_default = True
            self._after_picks()
        return self.session

    # ---- 2. targeting ------------------------------------------------------------------------
    def pick(self, view: str, pixel_px: npt.ArrayLike, kind: str | None = None) -> None:
        """A click at a raw pixel of a view's target image: set the selected (or given) kind there."""
        with self.lock:
            if self.session is None:
                raise PlannerError("proceed to targeting before picking")
            kind = kind or self.gui_kind.value
            px = np.asarray(pixel_px, dtype=np.float64)
            # First the click, its curve snap and curve, drawn at once; then the feature snap.
            self.session.pick(view, kind, px, snap_feature=False)
            self.last_pick = (view, kind, px)
            self._advance_kind(kind)
            kinds = tuple(dict.fromkeys((kind, self.gui_kind.value)))
            self.draw_picks(kinds)
            if self.session.feature_snapper is not None:
                self.session.refine_feature(view, kind)
            self._after_picks(kinds)

    def pick_from_ray(self, view: str, origin: npt.ArrayLike, direction: npt.ArrayLike) -> Array | None:
        """A click's world ray on a view's image -> its pixel, picked (None if it missed the image)."""
        px = pixel_from_ray(self.placements[view], origin, direction)
        if px is not None and self.session is not None:
            self.pick(view, px)
        return px

    def label_markers(self) -> None:
        """Find and label M1-M4 in both target images (``label_wrist_markers``)."""
        if self.session is None or self.calibration is None:
            raise PlannerError("proceed to targeting first")
        labelling = label_wrist_markers(self.marker_candidates, self.calibration.views, self.markers)
        with self.lock:
            for n in self.names:
                for marker_id, px in labelling.pixels[n].items():
                    self.session.accept(n, marker_id, px)
            self._after_picks()

    def accept_suggestion(self) -> None:
        """Take the patch-match suggestion for the selected kind as a click in the view that lacks it
        (so the feature snap then centres it on the washer, calyx or marker)."""
        with self.lock:
            kind = self.gui_kind.value
            for n in self.names:
                if self.session.get(n, kind) is None:
                    match = self.session.suggestion(n, kind)
                    if match is not None:
                        self.session.pick(n, kind, match.point_px)
            self._advance_kind(kind)
            self._after_picks()

    def undo(self) -> None:
        with self.lock:
            if self.session is not None and self.session.undo():
                self._after_picks()

    def set_joint_angles(self, theta_deg: npt.ArrayLike) -> None:
        """The imaging-time joint angles (typed, or captured from the live arm); re-plans."""
        with self.lock:
            self.theta_imaging = np.asarray(theta_deg, dtype=np.float64).reshape(5)
            for handle, value in zip(self.gui_theta, self.theta_imaging):
                handle.value = round(float(value), 3)
            self.case = replace(self.case, joint_angles_deg=tuple(float(v) for v in self.theta_imaging))
            self._after_picks()

    def save_case(self, folder: str | Path | None = None) -> RecordedCase:
        """Write the current picks and imaging-time angles as a new case (the open one is not touched)."""
        if self.session is None:
            raise PlannerError("proceed to targeting before saving picks")
        selections = {n: s for n, s in self.session.selections().items()}
        angles = tuple(float(v) for v in self.theta_imaging)
        saved = write_case_copy(self.case, folder or default_copy_folder(self.case, "planned"), selections=selections, joint_angles_deg=angles)
        self.gui_status.content = f"saved as `{saved.folder}`"
        return saved

    # ---- 3. plan -----------------------------------------------------------------------------
    def replan(self) -> Plan | None:
        """``plan_from_picks`` on the current picks (all six in both views), or None."""
        session = self.session
        if session is None or self.calibration is None or not session.complete():
            self.plan, self.plan_error = None, "" if session is None else "pick the four wrist markers, the entry and the target in both images"
            return None
        picks = {
            n: Picks({m: session.get(n, m).point_px for m in self.markers.ids}, session.get(n, "entry").point_px, session.get(n, "target").point_px)
            for n in self.names
        }
        try:
            self.plan = plan_from_picks(
                self.calibration.views, picks, self.markers, self.theta_imaging, self.case.gyro_offset_mm,
                np.asarray(self.case.joint_step_deg), self.arm,
            )  # fmt: skip
            self.plan_error = ""
        except PlannerError as exc:
            self.plan, self.plan_error = None, str(exc)
        return self.plan

    def verify(self) -> Verification:
        """The verification round (``verify_case``): the needle as set, from the verify images."""
        if self.verify_block is None:
            raise PlannerError(f"{self.case.name}: the case has no verify block (no verify images)")
        if self.plan is None or self.calibration is None:
            raise PlannerError("make a plan before verifying it")
        verification = verify_case(self.case, self.calibration, self.plan, block=self.verify_block)
        self.verification = verification
        line = verification.line
        end = line.origin_mm + (self.plan.insertion_depth_mm + 30.0) * line.direction
        scene.world_segments(self.server, "/verify/needle_as_set", line.origin_mm, end, (150, 0, 200), 3.0)
        self.server.scene.add_label("/verify/label", f"as set: miss {verification.miss_target_mm:.2f} mm at the target", position=end)
        self.gui_verify.content = "```\n" + verification_table(verification, self.case.joint_step_deg) + "\n```"
        return verification

    def camera_preset(self, client: viser.ClientHandle, preset: str) -> None:
        """Point a client's camera: ``overview``, ``needle`` (down the planned needle) or ``source <view>``."""
        centre = self._scene_centre()
        self._show_only_image(preset.split(" ", 1)[1] if preset.startswith("source ") else None)
        if preset.startswith("source "):
            placement = self.placements[preset.split(" ", 1)[1]]
            position, wxyz = look_from(placement.source_mm, placement.centre_mm, placement.R_world_image[:, 1])
            client.camera.fov = 2.0 * np.arctan(0.55 * placement.render_height_mm / placement.distance_mm)
        elif preset == "needle" and self.plan is not None:
            entry, target = self.plan.entry_world_mm, self.plan.target_world_mm
            axis = (target - entry) / np.linalg.norm(target - entry)
            position, wxyz = look_from(entry - 250.0 * axis, target, _perpendicular(axis))
            client.camera.fov = np.radians(40.0)
        else:
            sources = np.array([p.source_mm for p in self.placements.values()])
            detectors = np.array([p.centre_mm for p in self.placements.values()])
            side = np.cross(detectors.mean(0) - sources.mean(0), [0.0, 1.0, 0.0])
            eye = centre + 1300.0 * side / max(np.linalg.norm(side), 1e-9) + [0.0, -700.0, 0.0]
            position, wxyz = look_from(eye, centre, -(detectors.mean(0) - sources.mean(0)))
            client.camera.fov = np.radians(50.0)
        with client.atomic():
            client.camera.wxyz = wxyz
            client.camera.position = position

    # ---- live arm (issue 7) ------------------------------------------------------------------
    def start_live_arm(self, port: str | None = None) -> None:
        """Follow the arm on ``port`` (a device or pyserial URL); None: a simulated arm at the imaging angles."""
        mapping = load_readout_mapping(self.case.arm_path())
        if port is None:
            self.simulated_arm = SimulatedArm(mapping, theta_deg=self.theta_imaging)
            port = self.simulated_arm.serve_tcp()
        self.live_step_deg = mapping.step_deg
        self.arm_live = scene.add_arm(self.server, "/arm/live", self.urdf_path, ghost=False)
        self.gui_live_folder.visible = True
        self.live = LiveArmFollower(JointReader(port, mapping), self._follow)

    def capture_imaging_angles(self) -> None:
        """Take the live arm's angles as the imaging-time angles (the arm must be live)."""
        reading = self.live_reading
        if reading is None or not reading.is_live:
            raise PlannerError(f"the arm is not live ({reading.message if reading else 'no live mode'}): nothing to capture")
        self.set_joint_angles(reading.theta_deg)

    def _follow(self, reading: Reading) -> None:
        """One live update: the live URDF at the read angles (base as registered), and the joint table."""
        self.live_reading = reading
        plan = self.plan
        if reading.is_live:
            self.arm_live[1].update_cfg(np.radians(reading.theta_deg))
            if plan is not None:
                scene.set_pose(self.arm_live[0], plan.T_world_base)
        status = f"{reading.status.value}: {reading.message}" if not reading.is_live else f"live · {reading.port}"
        if plan is None:
            status += " · no plan yet: the arm is drawn at the world origin (its base is registered by the plan)"
        self.gui_live.content = joint_table_html(
            None if plan is None else plan.joint_angles_deg, reading.theta_deg, self.live_step_deg, status
        )

    def _show_layers(self) -> None:
        """The arm (ghost, plan, live) and the calibration volume on or off (they hide picks seen from a source)."""
        show = self.gui_show_arm.value
        for frame in (self.arm_imaging[0], self.arm_plan[0]):
            frame.visible = show and self.plan is not None
        if self.live is not None:
            self.arm_live[0].visible = show
        if self.calibration is not None:
            self.volume_frame.visible = self.gui_show_volume.value

    def _show_only_image(self, view: str | None) -> None:
        """Looking from one source, the other view's image would hide parts of it: show only ``view``'s (None: all)."""
        stage = "target" if self.session is not None else "calibration"
        for n, nodes in self.nodes.items():
            if stage in nodes:
                nodes[stage].visible = view is None or n == view

    # ---- rehearsal ---------------------------------------------------------------------------
    def start_attempt(self) -> None:
        """Rehearsal: hide the expert's picks, clear the trainee's, start the clock."""
        with self.lock:
            self.rehearsal = True
            if self.session is not None:
                self.session.clear()
                self.session.pick_count = 0
            scene.remove(self.server, "/truth")
            self.attempt_started = time.monotonic()
            self.gui_score.content = "Attempt started: pick and plan, then press **Score attempt**."
            self._after_picks()
        if self.history is not None:
            self._show_history()

    def score(self) -> Attempt:
        """Score the trainee's entry and target against the ground truth, store and reveal it."""
        truth = self.case.ground_truth
        if truth is None:
            raise PlannerError(f"{self.case.name}: the case has no ground truth to score against")
        if self.session is None:
            raise PlannerError("proceed to targeting and pick the entry and target first")
        entry, target = self.session.triangulated("entry"), self.session.triangulated("target")
        if entry is None or target is None:
            raise PlannerError("pick the entry and the target in both images before scoring")
        result = score_attempt(entry, target, truth.entry_world_mm, truth.target_world_mm, time.monotonic() - self.attempt_started, self.session.pick_count)
        angles = tuple(float(v) for v in self.plan.joint_angles_deg) if self.plan is not None else ()
        attempt = Attempt(
            self.gui_trainee.value or "trainee", self.case.name, self.case.title, datetime.now(timezone.utc).isoformat(timespec="seconds"), result, angles
        )
        stored = self.history.add(attempt)
        self.gui_score.content = score_markdown(result)
        self.reveal()
        self._show_history()
        return stored

    def reveal(self) -> None:
        """Show the expert's picks and the ground truth in both images and in 3D."""
        truth = self.case.ground_truth
        if truth is None:
            return
        for k, X in (("entry", truth.entry_world_mm), ("target", truth.target_world_mm)):
            self.server.scene.add_icosphere(f"/truth/{k}", radius=1.5, color=TRUTH_COLOUR, position=X, opacity=0.8)
        scene.world_segments(self.server, "/truth/vector", truth.entry_world_mm, truth.target_world_mm, TRUTH_COLOUR, 3.0)
        for n in self.names:
            node = f"/views/{n}/target/truth"
            vt = truth.views.get(n)
            for k in ("entry", "target"):
                px = getattr(vt, f"{k}_px", None) if vt is not None else None
                if px is not None:
                    scene.image_cross(self.server, f"{node}/{k}", self.placements[n], px, TRUTH_COLOUR, 10.0)
            expert = (self.expert_selections or {}).get(n)
            if expert is not None:
                for k in ("entry", "target"):
                    if getattr(expert, k) is not None:
                        scene.image_point(self.server, f"{node}/expert_{k}", self.placements[n], getattr(expert, k), TRUTH_COLOUR, 3.0)

    # ---- drawing -----------------------------------------------------------------------------
    def _build_views(self) -> None:
        """Per view: the C-arm pose, the calibration image and the (clickable) target image."""
        self.nodes: dict[str, dict[str, viser.SceneNodeHandle]] = {}
        targeting = self.session is not None
        for i, n in enumerate(self.names):
            placement = self.placements[n]
            scene.add_carm_pose(self.server, f"/views/{n}", placement, VIEW_COLOURS[i % 2])
            nodes = {"calibration": scene.add_detector_image(self.server, f"/views/{n}/calibration", self.calibration_images[n], placement)}
            nodes["calibration"].visible = not targeting
            if n in self.target_images:
                nodes["target"] = scene.add_detector_image(self.server, f"/views/{n}/target", self.target_images[n], placement)
                nodes["target"].visible = targeting
                nodes["target"].on_click(self._click_handler(n))
            self.nodes[n] = nodes

    def _click_handler(self, view: str):
        def _(event: viser.SceneNodePointerEvent) -> None:
            try:
                self.pick_from_ray(view, event.ray_origin, event.ray_direction)
            except PlannerError as exc:
                self.gui_status.content = f"**{exc}**"

        return _

    def _draw_calibration_volume(self) -> None:
        c = self.calibration
        objects = c.object
        self.volume_frame = self.server.scene.add_frame("/calibration", show_axes=False)
        self.server.scene.add_point_cloud(
            "/calibration/object", objects.centres_mm.astype(np.float32), (150, 150, 150), point_size=1.5, point_shape="circle", precision="float32"
        )
        names = list(c.views)
        triangulated = c.report.triangulated_mm
        errors = c.report.ground_truth_errors_mm
        colours = error_colours(errors, 1.0)
        self.server.scene.add_point_cloud(
            "/calibration/triangulated", triangulated.astype(np.float32), colours, point_size=2.0, point_shape="circle", precision="float32"
        )
        lo, hi = objects.centres_mm.min(0), objects.centres_mm.max(0)
        self.server.scene.add_box("/calibration/box", (120, 120, 120), tuple(hi - lo + 20.0), wireframe=True, position=(lo + hi) / 2)
        self.server.scene.add_label("/calibration/label", f"calibrated volume ({', '.join(names)})", position=hi + 10.0)

    def _after_picks(self, kinds: tuple[str, ...] | None = None) -> None:
        """Redraw after a change: the overlays of ``kinds`` (default all), then re-plan and draw the plan."""
        self.draw_picks(kinds)
        self.replan()
        with self.server.atomic():
            self._draw_plan()
        self._show_status()

    def draw_picks(self, kinds: tuple[str, ...] | None = None) -> None:
        """Overlays of the given kinds (default all): picks, snaps, curves, rays, points; and the suggestion."""
        session = self.session
        if session is None:
            return
        with self.server.atomic():
            for kind in kinds or session.kinds:
                self._draw_kind(kind)
            self._draw_suggestion()

    def _draw_kind(self, kind: str) -> None:
        """One kind in both images (pick, snap, curve) and in 3D (rays, point, ellipsoid)."""
        session = self.session
        colour = KIND_COLOURS.get(kind, MARKER_COLOUR)
        scene.remove(self.server, f"/rays/{kind}")
        for n in self.names:
            root = f"/views/{n}/target/overlay/{kind}"
            scene.remove(self.server, root)
            placement = self.placements[n]
            pick = session.get(n, kind)
            if pick is not None:
                scene.image_point(self.server, f"{root}/pick", placement, pick.point_px, colour)
                if np.linalg.norm(pick.point_px - np.array(pick.clicked_px)) > 0.05:
                    scene.image_polyline(self.server, f"{root}/snap", placement, [pick.clicked_px, pick.point_px], (255, 255, 255), 1.0)
                corrected = self.calibration.views[n].distortion.to_corrected(pick.point_px[np.newaxis])
                end = world_from_pixel(placement, corrected)[0]
                scene.world_segments(self.server, f"/rays/{kind}/{n}", placement.source_mm, end, colour, 1.0)
            if pick is None or kind == self.gui_kind.value:
                curve = session.curve(n, kind)
                if curve is not None and len(curve) > 1:
                    scene.image_polyline(self.server, f"{root}/curve", placement, curve, colour, 1.5)
        X = session.triangulated(kind)
        if X is not None:
            self.server.scene.add_icosphere(f"/rays/{kind}/point", radius=1.2, color=colour, position=X)
            scene.ellipsoid(self.server, f"/rays/{kind}/ellipsoid", X, session.covariance(kind, PICK_SIGMA_PX), colour)

    def _draw_suggestion(self) -> None:
        """The patch-match suggestion for the selected kind where it is not picked yet."""
        selected = self.gui_kind.value
        for n in self.names:
            name = f"/views/{n}/target/overlay/suggestion"
            scene.remove(self.server, name)
            if self.gui_suggest.value and self.session.get(n, selected) is None:
                match = self.session.suggestion(n, selected)
                if match is not None:
                    scene.image_cross(self.server, name, self.placements[n], match.point_px, SUGGESTION_COLOUR)

    def _draw_plan(self) -> None:
        scene.remove(self.server, "/plan")
        plan = self.plan
        if plan is None:
            self.arm_plan[0].visible = self.arm_imaging[0].visible = False
            return
        entry, target = plan.entry_world_mm, plan.target_world_mm
        scene.world_segments(self.server, "/plan/target_vector", entry, target, (255, 140, 0), 4.0)
        R_world_base, t_world_base = plan.T_world_base[:3, :3], plan.T_world_base[:3, 3]
        gyro = R_world_base @ plan.gyro_centre_base_mm + t_world_base
        direction = R_world_base @ plan.needle_direction_base
        tip = gyro + plan.insertion_depth_mm * direction
        scene.world_segments(self.server, "/plan/needle", gyro, tip, (30, 30, 30), 2.0)
        ticks = np.arange(TICK_MM, plan.insertion_depth_mm, TICK_MM)
        if len(ticks):
            across = 3.0 * _perpendicular(direction)
            centres = gyro + ticks[:, np.newaxis] * direction
            scene.world_segments(self.server, "/plan/ticks", centres - across, centres + across, (30, 30, 30), 2.0)
        self.server.scene.add_icosphere("/plan/gyro_centre", radius=2.5, color=(255, 200, 0), position=gyro)
        self.server.scene.add_label("/plan/depth_label", f"depth {plan.insertion_depth_mm:.1f} mm", position=gyro)
        scene.set_pose(self.arm_plan[0], plan.T_world_base)
        scene.set_pose(self.arm_imaging[0], plan.T_world_base)
        self.arm_plan[1].update_cfg(np.radians(plan.joint_angles_deg))
        self.arm_imaging[1].update_cfg(np.radians(self.theta_imaging))
        self.arm_plan[0].visible = self.arm_imaging[0].visible = self.gui_show_arm.value

    # ---- panel -------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown(f"**planner3d** · {self.case.title or self.case.name}")
        self.gui_calibration = gui.add_folder("1 · Calibration")
        with self.gui_calibration:
            self.gui_cal_images = gui.add_markdown(
                "Calibration images: " + ", ".join(f"`{self.case.image_path(n, 'calibration').name}`" for n in self.names)
            )
            uploads = {n: gui.add_upload_button(f"Upload {n} calibration image") for n in self.names}
            self.gui_calibrate = gui.add_button("Calibrate", icon=viser.Icon.TARGET)
            self.gui_progress = gui.add_progress_bar(0.0, visible=False, animated=True)
            self.gui_stage = gui.add_markdown("")
            self.gui_report = gui.add_markdown("")
            self.gui_residuals = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="residuals (x50)", visible=False)
            self.gui_proceed = gui.add_button("Proceed", disabled=True, icon=viser.Icon.ARROW_RIGHT)
        self.gui_targeting = gui.add_folder("2 · Targeting")
        with self.gui_targeting:
            kinds = ("entry", "target", *self.markers.ids)
            self.gui_kind = gui.add_dropdown("Pick", kinds, initial_value=kinds[0])
            self.gui_snap_curve = gui.add_checkbox("Snap to epipolar curve", True)
            self.gui_snap_feature = gui.add_checkbox("Snap to image feature", True)
            self.gui_suggest = gui.add_checkbox("Suggest by patch match", True)
            accept = gui.add_button("Accept suggestion")
            markers = gui.add_button("Auto-label wrist markers")
            undo = gui.add_button("Undo", icon=viser.Icon.ARROW_BACK_UP)
            remove = gui.add_button("Remove selected pick")
            self.gui_status = gui.add_markdown("Calibrate, then Proceed.")
            gui.add_markdown("Joint angles at imaging (deg)")
            self.gui_theta = [gui.add_number(f"θ{i + 1}", round(float(v), 3), step=0.001) for i, v in enumerate(self.theta_imaging)]
            submit = gui.add_button("Submit angles")
            from_live = gui.add_button("Take angles from live arm")
            save = gui.add_button("Save picks and angles as a new case")
        with gui.add_folder("3 · Plan"):
            self.gui_plan = gui.add_markdown("No plan yet.")
            presets = gui.add_button_group("View", ("overview", "needle", *(f"source {n}" for n in self.names)))
            self.gui_show_arm = gui.add_checkbox("Show the arm", True)
            self.gui_show_volume = gui.add_checkbox("Show the calibration volume", True)
            verify = gui.add_button("Verify (verify images)", visible=self.verify_block is not None)
            self.gui_verify = gui.add_markdown("")
        self.gui_live_folder = gui.add_folder("Live arm", visible=False)
        with self.gui_live_folder:
            self.gui_live = gui.add_html("")
            capture = gui.add_button("Capture imaging angles")
        with gui.add_folder("Rehearsal", expand_by_default=self.rehearsal):
            self.gui_trainee = gui.add_text("Trainee", "")
            start = gui.add_button("Start attempt", disabled=self.history is None)
            score = gui.add_button("Score attempt", disabled=self.history is None)
            self.gui_score = gui.add_markdown("" if self.history is not None else "This case has no ground truth: no rehearsal.")
            self.gui_history = gui.add_markdown("")
        self.arm_imaging = scene.add_arm(self.server, "/arm/imaging", self.urdf_path, ghost=True)
        self.arm_plan = scene.add_arm(self.server, "/arm/plan", self.urdf_path, ghost=False)
        self.arm_plan[0].visible = self.arm_imaging[0].visible = False

        self.gui_calibrate.on_click(lambda _: self._guarded(self.calibrate))
        for n, button in uploads.items():
            button.on_upload(lambda _, n=n, b=button: self._guarded(lambda: self.upload_calibration_image(n, b.value.content, b.value.name)))
        self.gui_proceed.on_click(lambda _: self._guarded(self.proceed))
        accept.on_click(lambda _: self._guarded(self.accept_suggestion))
        markers.on_click(lambda _: self._guarded(self.label_markers))
        undo.on_click(lambda _: self._guarded(self.undo))
        remove.on_click(lambda _: self._guarded(self._remove_selected))
        submit.on_click(lambda _: self._guarded(lambda: self.set_joint_angles([h.value for h in self.gui_theta])))
        self.gui_snap_curve.on_update(lambda _: self._guarded(self._set_snaps))
        self.gui_snap_feature.on_update(lambda _: self._guarded(self._set_snaps))
        self.gui_kind.on_update(lambda _: self._guarded(self.draw_picks))
        presets.on_click(lambda event: self.camera_preset(event.client, presets.value) if event.client is not None else None)
        capture.on_click(lambda _: self._guarded(self.capture_imaging_angles))
        from_live.on_click(lambda _: self._guarded(self.capture_imaging_angles))
        verify.on_click(lambda _: self._guarded(self.verify))
        self.gui_show_arm.on_update(lambda _: self._show_layers())
        self.gui_show_volume.on_update(lambda _: self._show_layers())
        save.on_click(lambda _: self._guarded(self.save_case))
        start.on_click(lambda _: self._guarded(self.start_attempt))
        score.on_click(lambda _: self._guarded(self.score))

    def _guarded(self, action) -> None:
        """Run a panel action; a PlannerError becomes a message in the panel instead of a traceback."""
        try:
            action()
        except PlannerError as exc:
            self.gui_status.content = f"**{exc}**"

    def _set_snaps(self) -> None:
        with self.lock:
            if self.session is None:
                return
            self.session.snap_to_curve = self.gui_snap_curve.value
            self.session.feature_snapper = self.feature_snapper if self.gui_snap_feature.value else None
            on = self.gui_snap_feature.value
            for p in self.session.picks():
                if on and p.feature_px is None:
                    self.session.refine_feature(p.view, p.kind)  # picked while the snap was off
                if p.feature_px is not None or on:
                    self.session.set_use_feature(p.view, p.kind, on)
            self._after_picks()

    def _remove_selected(self) -> None:
        with self.lock:
            for n in self.names:
                self.session.remove(n, self.gui_kind.value)
            self._after_picks()

    def _advance_kind(self, kind: str) -> None:
        """After both views have ``kind``, select the next kind still missing somewhere."""
        session = self.session
        if any(session.get(n, kind) is None for n in self.names):
            return
        for k in session.kinds:
            if any(session.get(n, k) is None for n in self.names):
                self.gui_kind.value = k
                return

    def _load_recorded_selections(self) -> None:
        snap = self.session.snap_to_curve
        self.session.snap_to_curve = False
        for n, selection in self.case.selections.items():
            for marker_id, px in selection.wrist_markers.items():
                self.session.pick(n, marker_id, px)
            for k in ("entry", "target"):
                if getattr(selection, k) is not None:
                    self.session.pick(n, k, getattr(selection, k))
        self.session.snap_to_curve = snap

    def _show_status(self) -> None:
        session = self.session
        if session is None:
            return
        lines = []
        for p in session.picks():
            snaps = []
            if p.feature_px is not None:
                snaps.append(f"{p.feature}{'' if p.use_feature else ' (off)'}")
            if p.curve_px is not None:
                snaps.append(f"curve {p.curve_distance_px:.1f} px")
            lines.append(f"- {p.view} {p.kind}: ({p.point_px[0]:.1f}, {p.point_px[1]:.1f}) {' · '.join(snaps)}")
        self.gui_status.content = "\n".join(lines) or "Click the selected point on either target image."
        self.gui_plan.content = plan_markdown(self.plan, self.plan_error, self.case.joint_step_deg)

    def _show_history(self) -> None:
        attempts = self.history.attempts(self.gui_trainee.value or "trainee", self.case.name)
        rows = [f"| {a.finished_utc[11:16]} | {a.score.target_miss_mm:.2f} | {a.score.entry_miss_mm:.2f} | {a.score.angle_error_deg:.2f} | {a.score.time_s:.0f} | {a.score.picks} |" for a in attempts]
        self.gui_history.content = "| time | target mm | entry mm | angle ° | s | picks |\n|---|---|---|---|---|---|\n" + "\n".join(rows)

    def _scene_centre(self) -> Array:
        if self.calibration is not None:
            return self.calibration.object.centres_mm.mean(0)
        sources = np.array([p.source_mm for p in self.placements.values()])
        detectors = np.array([p.centre_mm for p in self.placements.values()])
        return 0.5 * (sources.mean(0) + detectors.mean(0))


# ---- pure helpers for the panel -----------------------------------------------------------------
def expert_selections(case: RecordedCase):
    """The expert's picks to reveal after a rehearsal: the case's own, else those of the expert's
    case a trainee copy was made from (the sibling folder without ``-trainee``), else None."""
    if case.selections:
        return case.selections
    if case.folder is None or not case.name.endswith("-trainee"):
        return None
    try:
        return load_case(case.folder.parent / case.name.removesuffix("-trainee"), check_images=False).selections
    except PlannerError:
        return None


def residual_picture(case: RecordedCase, calibration: CaseCalibration, width_px: int = 480) -> npt.NDArray[np.uint8]:
    """The command line's ``--plot`` picture (thesis Figure 6.3), RGB, ``width_px`` wide."""
    picture = calibration_plot(case, calibration)[:, :, ::-1]
    height = int(round(picture.shape[0] * width_px / picture.shape[1]))
    return np.ascontiguousarray(cv2.resize(picture, (width_px, height), interpolation=cv2.INTER_AREA))


def _size(shape: tuple[int, ...]) -> tuple[int, int]:
    return int(shape[1]), int(shape[0])


def _perpendicular(v: Array) -> Array:
    other = np.eye(3)[np.argmin(np.abs(v))]
    p = np.cross(v, other)
    return p / np.linalg.norm(p)

