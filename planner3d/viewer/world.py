"""The 3D layout, shared by every tab: the session's state drawn in the world frame (mm).

Both C-arm poses (source, frustum, the image on its detector plane), the picks on those images
and their rays, the triangulated points with their uncertainty, the calibration volume, the
target vector, the planned needle with depth ticks and the gyro-centre, the arm at the plan and
its ghost at imaging, the live arm, the truth after a rehearsal score, the needle as set after a
verification. ``World.draw(changed)`` redraws what a session change touched.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import viser

from planner3d.geometry.stereo import PICK_SIGMA_PX
from planner3d.viewer import scene
from planner3d.viewer.placement import DetectorImage, detector_image, image_corners, world_from_pixel
from planner3d.viewer.session import PlanningSession
from planner3d.viewer.text import error_colours
from planner3d.workflow.calibrate import nominal_projection

Array = npt.NDArray[np.float64]

VIEW_COLOURS = ((230, 80, 40), (40, 120, 230))
#: Each pick kind's colour, in both layouts and the legend (never the colour of anything else).
KIND_COLOURS = {
    "entry": (40, 200, 60),
    "target": (235, 45, 45),
    "M1": (255, 215, 0),
    "M2": (255, 130, 20),
    "M3": (60, 170, 255),
    "M4": (190, 90, 255),
}
TRUTH_COLOUR = (255, 0, 255)
#: The planned needle and its depth ticks (the legend's swatch), in both layouts.
NEEDLE_COLOUR = (120, 255, 255)
#: The target vector (entry -> target): a colour of its own, none of the picks' (M2 is orange).
TARGET_VECTOR_COLOUR = (255, 255, 255)
#: Depth ticks along the planned needle, every this many mm.
TICK_MM = 10.0


#: The named points of a pre-calibrated case (P1, P2, …) cycle through these.
POINT_COLOURS = ((255, 215, 0), (0, 225, 225), (255, 110, 200), (140, 255, 90), (255, 150, 40), (160, 150, 255))


def kind_colour(kind: str) -> tuple[int, int, int]:
    if kind[:1] == "P" and kind[1:].isdigit():
        return POINT_COLOURS[(int(kind[1:]) - 1) % len(POINT_COLOURS)]
    return KIND_COLOURS.get(kind, (255, 255, 255))


def needle_world(session: PlanningSession) -> tuple[Array, Array] | None:
    """The planned needle (gyro-centre, tip at the planned depth), world mm, or None without a plan."""
    plan = session.plan
    if plan is None:
        return None
    R, t = plan.T_world_base[:3, :3], plan.T_world_base[:3, 3]
    gyro = R @ plan.gyro_centre_base_mm + t
    return gyro, gyro + plan.insertion_depth_mm * (R @ plan.needle_direction_base)


class World:
    """The shared 3D scene of one server (module docstring)."""

    def __init__(self, server: viser.ViserServer, session: PlanningSession) -> None:
        self.server = server
        self.session = session
        self.show_arm = True
        self.show_volume = True
        self.show_rays = True
        self.placements: dict[str, DetectorImage] = {}
        self.urdf_path = scene.urdf_path_for(session.arm, bundled=session.case.arm is None)
        self.arm_imaging = scene.add_arm(server, "/arm/imaging", self.urdf_path, ghost=True)
        self.arm_plan = scene.add_arm(server, "/arm/plan", self.urdf_path, ghost=False)
        self.arm_live: tuple | None = None
        self.arm_plan[0].visible = self.arm_imaging[0].visible = False
        self._place_views()
        self._draw_views()

    def centre(self) -> Array:
        """Where the 3D layout's camera looks: the calibration object, else between sources and detectors."""
        if self.session.calibration is not None:
            return self.session.calibration.object.centres_mm.mean(0)
        sources = np.array([p.source_mm for p in self.placements.values()])
        detectors = np.array([p.centre_mm for p in self.placements.values()])
        return 0.5 * (sources.mean(0) + detectors.mean(0))

    def draw(self, changed: frozenset[str]) -> None:
        """Redraw the parts a session change touched (a pick's first announcement is the picking layout's alone)."""
        if all(c.startswith("kind:") for c in changed):
            return
        with self.server.atomic():
            if changed & {"calibration", "images"}:
                self._place_views()
                self._draw_views()
                self._draw_calibration_volume()
            if changed & {"picks", "images", "calibration"}:
                self._draw_picks()
            if changed & {"plan", "picks", "angles"}:
                self._draw_plan()
                self._draw_calibration_volume()  # its caption keeps off the plan
            if "rehearsal" in changed or "picks" in changed:
                self._draw_truth()
            if "verification" in changed or "plan" in changed:
                self._draw_verification()
            if "live" in changed:
                self._draw_live()

    def set_layers(self, arm: bool, volume: bool, rays: bool) -> None:
        """The 3D layout's toggles: the arm (ghost, plan, live), the calibration volume, the rays."""
        self.show_arm, self.show_volume, self.show_rays = arm, volume, rays
        self._draw_plan()
        self._draw_calibration_volume()
        self._draw_picks()

    # ---- drawing -----------------------------------------------------------------------------
    def _place_views(self) -> None:
        s = self.session
        shape = next(iter({**s.target_images, **s.calibration_images}.values())).shape
        size = (int(shape[1]), int(shape[0]))
        if s.calibration is not None:
            P = {n: s.calibration.views[n].P for n in s.names}
        else:
            P = {n: nominal_projection(s.case, n, shape) for n in s.names}
        self.placements = {n: detector_image(P[n], size, s.case.carm.sid_mm) for n in s.names}

    def _draw_views(self) -> None:
        s = self.session
        targeting = s.picks is not None
        for i, n in enumerate(s.names):
            placement = self.placements[n]
            scene.add_carm_pose(self.server, f"/views/{n}", placement, VIEW_COLOURS[i % 2])
            images = s.target_images if (targeting or n not in s.calibration_images) else s.calibration_images
            if n in images:
                scene.add_detector_image(self.server, f"/views/{n}/image", images[n], placement)

    def _draw_calibration_volume(self) -> None:
        scene.remove(self.server, "/calibration")
        c = self.session.calibration
        if c is None or not self.show_volume:
            return
        objects = c.object
        self.server.scene.add_point_cloud(
            "/calibration/object",
            objects.centres_mm.astype(np.float32),
            (150, 150, 150),
            point_size=1.5,
            point_shape="circle",
            precision="float32",
        )
        colours = error_colours(c.report.ground_truth_errors_mm, 1.0)
        self.server.scene.add_point_cloud(
            "/calibration/triangulated",
            c.report.triangulated_mm.astype(np.float32),
            colours,
            point_size=2.0,
            point_shape="circle",
            precision="float32",
        )
        lo, hi = objects.centres_mm.min(0), objects.centres_mm.max(0)
        self.server.scene.add_box(
            "/calibration/box", (120, 120, 120), tuple(hi - lo + 20.0), wireframe=True, position=(lo + hi) / 2
        )
        plan = self.session.plan
        avoid = np.array([plan.entry_world_mm, plan.target_world_mm]) if plan is not None else (lo + hi)[None] / 2
        corner = caption_corner(lo - 10.0, hi + 10.0, avoid)
        right = overview_axes(self.placements.values())[2]
        self.server.scene.add_label(
            "/calibration/label",
            "calibrated volume: triangulated spheres grey (0 mm) to white (1 mm error)",
            position=corner,
            anchor="top-right" if (corner - self.centre()) @ right > 0 else "top-left",  # towards the middle
        )

    def _draw_picks(self) -> None:
        s = self.session
        scene.remove(self.server, "/rays")
        for n in s.names:
            scene.remove(self.server, f"/views/{n}/image/picks")
        picks = s.picks
        if picks is None or s.calibration is None:
            return
        for n in s.names:
            placement = self.placements[n]
            for p in (p for p in picks.picks() if p.view == n):
                colour = kind_colour(p.kind)
                scene.image_point(self.server, f"/views/{n}/image/picks/{p.kind}", placement, p.point_px, colour, 6.0)
                if self.show_rays:
                    corrected = s.calibration.views[n].distortion.to_corrected(p.point_px[np.newaxis])
                    end = world_from_pixel(placement, corrected)[0]
                    scene.world_segments(self.server, f"/rays/{p.kind}/{n}", placement.source_mm, end, colour, 1.0)
        for kind, X in picks.triangulated_all().items():
            colour = kind_colour(kind)
            self.server.scene.add_icosphere(f"/rays/{kind}/point", radius=1.2, color=colour, position=X)
            if kind in ("entry", "target"):
                scene.ellipsoid(
                    self.server, f"/rays/{kind}/ellipsoid", X, picks.covariance(kind, PICK_SIGMA_PX), colour
                )

    def _draw_plan(self) -> None:
        scene.remove(self.server, "/plan")
        plan = self.session.plan
        if plan is None:
            self.arm_plan[0].visible = self.arm_imaging[0].visible = False
            return
        scene.world_segments(
            self.server, "/plan/target_vector", plan.entry_world_mm, plan.target_world_mm, TARGET_VECTOR_COLOUR, 4.0
        )
        gyro, tip = needle_world(self.session)
        scene.world_segments(self.server, "/plan/needle", gyro, tip, NEEDLE_COLOUR, 3.0)
        direction = (tip - gyro) / np.linalg.norm(tip - gyro)
        ticks = np.arange(TICK_MM, plan.insertion_depth_mm, TICK_MM)
        if len(ticks):
            across = 4.0 * perpendicular(direction)
            centres = gyro + ticks[:, np.newaxis] * direction
            scene.world_segments(self.server, "/plan/ticks", centres - across, centres + across, NEEDLE_COLOUR, 3.0)
        self.server.scene.add_icosphere("/plan/gyro_centre", radius=2.5, color=(255, 200, 0), position=gyro)
        self.server.scene.add_label("/plan/depth_label", f"depth {plan.insertion_depth_mm:.1f} mm", position=gyro)
        for frame, ik in ((self.arm_plan, plan.joint_angles_display), (self.arm_imaging, self.session.theta_imaging)):
            scene.set_pose(frame[0], plan.T_world_base)
            frame[1].update_cfg(np.radians(ik))
            # a flagged or unreachable plan is not shown as an arm to set (issue 19 item 1)
            frame[0].visible = self.show_arm and (frame is self.arm_imaging or self.session.settable())

    def _draw_truth(self) -> None:
        scene.remove(self.server, "/truth")
        s = self.session
        truth = s.case.ground_truth
        if not s.revealed or truth is None:
            return
        for k, X in (("entry", truth.entry_world_mm), ("target", truth.target_world_mm)):
            self.server.scene.add_icosphere(f"/truth/{k}", radius=1.5, color=TRUTH_COLOUR, position=X, opacity=0.8)
        scene.world_segments(
            self.server, "/truth/vector", truth.entry_world_mm, truth.target_world_mm, TRUTH_COLOUR, 3.0
        )

    def _draw_verification(self) -> None:
        scene.remove(self.server, "/verify")
        v, plan = self.session.verification, self.session.plan
        if v is None or plan is None:
            return
        end = v.line.origin_mm + (plan.insertion_depth_mm + 30.0) * v.line.direction
        scene.world_segments(self.server, "/verify/needle_as_set", v.line.origin_mm, end, (150, 0, 200), 3.0)
        self.server.scene.add_label(
            "/verify/label", f"as set: miss {v.miss_target_mm:.2f} mm at the target", position=end
        )

    def _draw_live(self) -> None:
        reading = self.session.live_reading
        if reading is None:
            return
        if self.arm_live is None:
            self.arm_live = scene.add_arm(self.server, "/arm/live", self.urdf_path, ghost=False)
        if reading.is_live:
            self.arm_live[1].update_cfg(np.radians(reading.theta_deg))
            if self.session.plan is not None:
                scene.set_pose(self.arm_live[0], self.session.plan.T_world_base)
        self.arm_live[0].visible = self.show_arm


def perpendicular(v: Array) -> Array:
    """A unit vector (3,) perpendicular to ``v`` (3,)."""
    other = np.eye(3)[np.argmin(np.abs(v))]
    p = np.cross(v, other)
    return p / np.linalg.norm(p)


def caption_corner(lo: Array, hi: Array, avoid_mm: Array) -> Array:
    """Where the volume's caption sits clear of the points ``avoid_mm`` (N, 3) (the planned entry,
    target and needle, inside the volume): below the box ``lo``..``hi`` (3,) by a quarter of its
    height (the plan lies above the box's floor, the arm above it), at the bottom corner farthest
    from those points."""
    z = lo[2] - 0.25 * (hi[2] - lo[2])
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    clearance = np.min(np.linalg.norm(corners[:, None] - np.asarray(avoid_mm)[None], axis=2), axis=1)
    return corners[int(np.argmax(np.round(clearance, 3)))]


def overview_axes(placements) -> tuple[Array, Array, Array, Array]:
    """The 3D overview's directions, world (3,) each: ``up`` (the beam's, source -> detector),
    ``eye`` (from the centre towards the camera: along the C's orbital axis, across the sources'
    baseline, a little from above), and the screen's ``right`` and ``true_up``."""
    placements = list(placements)
    sources = np.array([p.source_mm for p in placements])
    detectors = np.array([p.centre_mm for p in placements])
    beam = detectors.mean(0) - sources.mean(0)
    up = beam / max(np.linalg.norm(beam), 1e-9)
    baseline = sources[-1] - sources[0] if len(sources) > 1 else np.zeros(3)
    baseline -= (baseline @ up) * up
    if np.linalg.norm(baseline) < 1e-6:
        baseline = perpendicular(up)
    side = np.cross(up, baseline / np.linalg.norm(baseline))
    eye = side + 0.35 * up
    eye /= np.linalg.norm(eye)
    right = np.cross(-eye, up)
    right /= np.linalg.norm(right)
    return up, eye, right, np.cross(right, -eye)


def overview_camera(
    placements, centre_mm: Array, fov_rad: float, aspect: float, margin: float = 1.1
) -> tuple[Array, Array]:
    """The 3D overview's camera (position (3,), up (3,)) looking at ``centre_mm`` (3,).

    ``placements``: the views' ``DetectorImage`` s. Up is the beam's direction, source -> detector
    (the sources below, the detectors above, as the C-arm geometry has them: the tube under the
    table, the intensifier over it). The camera looks along the C's orbital axis (across the
    sources' baseline), from a little above (``overview_axes``), and stands back far enough that
    every source and every image's corners are in frame (``margin`` about them) for a vertical
    field of view ``fov_rad`` and the canvas's ``aspect`` (width / height).
    """
    placements = list(placements)
    sources = np.array([p.source_mm for p in placements])
    corners = np.vstack([image_corners(p) for p in placements])
    up, eye, right, true_up = overview_axes(placements)
    forward = -eye
    q = np.vstack([sources, corners]) - centre_mm
    ty = np.tan(fov_rad / 2.0) / margin
    tx = ty * aspect
    distance = float(np.max(np.maximum(np.abs(q @ right) / tx, np.abs(q @ true_up) / ty) - q @ forward))
    return centre_mm + max(distance, 1.0) * eye, up
