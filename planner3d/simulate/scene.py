"""What is in the beam: the calibration object, the phantoms of thesis Chapter 7, the arm.

Everything but the calibration object is placed in the *bed frame* (``carm``) and moved into
the world (calibration-object) frame by ``T_world_bed``. Attenuation coefficients are effective
values for a ~60 kV fluoroscopy beam after hardening (1/mm), chosen so that steel is dark,
contrast medium clearly visible and perspex, PVC and foam faint (hardware README).
"""

from __future__ import annotations

import types
from dataclasses import asdict, dataclass, replace

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import ArmDescription
from planner3d.arm.kinematics import frame_poses
from planner3d.geometry.markers import MarkerSet
from planner3d.geometry.transforms import invert_rigid, rotation_z, transform_from, transform_points
from planner3d.simulate.raycast import Body, box, ellipsoid, half_cylinder_shell, ring, rod, sphere, tube

Array = npt.NDArray[np.float64]

MU_PER_MM = types.MappingProxyType(
    {
        "steel": 0.45,
        "perspex": 0.018,
        "pvc": 0.03,
        "foam": 0.0015,
        "sponge": 0.0008,
        "wood": 0.005,
        "tissue": 0.018,
        "contrast": 0.10,
        "carbon_fibre": 0.004,
    }
)

#: Height of the bed's top surface in the bed frame (the calibration object stands on it), mm.
BED_TOP_MM = -170.0


def calibration_object_bodies(spheres: MarkerSet, plate_thickness_mm: float = 10.0) -> list[Body]:
    """The 35 steel spheres in their perspex levels (world frame = the object's frame).

    Each level is a plate around its spheres' mean height, 10 mm beyond the outermost spheres.
    """
    bodies = [
        sphere(f"sphere {i}", c, d, MU_PER_MM["steel"])
        for i, c, d in zip(spheres.ids, spheres.centres_mm, spheres.diameters_mm)
    ]
    for level in dict.fromkeys(spheres.groups):
        rows = [k for k, g in enumerate(spheres.groups) if g == level]
        c = spheres.centres_mm[rows]
        lo, hi = c.min(axis=0) - 10.0, c.max(axis=0) + 10.0
        centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, c[:, 2].mean()])
        size = np.array([hi[0] - lo[0], hi[1] - lo[1], plate_thickness_mm])
        bodies.append(box(f"perspex level {level}", transform_from(np.eye(3), centre), size, MU_PER_MM["perspex"]))
    return bodies


def bed_bodies(T_world_bed: npt.ArrayLike) -> list[Body]:
    """The carbon-fibre table top (20 mm, 520 mm wide) under everything."""
    centre = transform_points(T_world_bed, [[0.0, 0.0, BED_TOP_MM - 10.0]])[0]
    T = transform_from(np.asarray(T_world_bed)[:3, :3], centre)
    return [box("table top", T, (520.0, 2000.0, 20.0), MU_PER_MM["carbon_fibre"])]


@dataclass(frozen=True)
class Phantom1:
    """Thesis 7.2.1: a sponge in a wooden frame holding two horizontal steel washers.

    The upper washer's centre is the entry, the lower one's the target; they are
    ``vertical_offset_mm`` apart in height and ``horizontal_offset_mm`` sideways (along the
    phantom's x). ``centre_bed_mm`` is the midpoint of the two washer centres.
    """

    washer_inner_mm: float = 8.0
    centre_bed_mm: tuple[float, float, float] = (0.0, 0.0, -80.0)
    yaw_deg: float = 0.0
    vertical_offset_mm: float = 10.0
    horizontal_offset_mm: float = 3.0
    kind: str = "phantom1"

    @property
    def washer_outer_mm(self) -> float:
        """Outer diameter of the washers (about ISO 7089 proportions), mm."""
        return 2.0 * self.washer_inner_mm

    @property
    def washer_thickness_mm(self) -> float:
        """Thickness of the washers, mm."""
        return float(np.clip(0.2 * self.washer_inner_mm, 0.5, 1.6))

    def _local(self) -> Array:
        h, v = self.horizontal_offset_mm / 2, self.vertical_offset_mm / 2
        return np.array([[-h, 0.0, v], [h, 0.0, -v]])

    def frame(self, T_world_bed: npt.ArrayLike) -> Array:
        """(4, 4) the phantom's frame in the world."""
        return np.asarray(T_world_bed) @ transform_from(rotation_z(self.yaw_deg), self.centre_bed_mm)

    def entry_target_world(self, T_world_bed: npt.ArrayLike) -> tuple[Array, Array]:
        """(entry (3,), target (3,)) world mm: the washer centres, upper first."""
        e, t = transform_points(self.frame(T_world_bed), self._local())
        return e, t

    def washer_normal_world(self, T_world_bed: npt.ArrayLike) -> Array:
        """(3,) the washers' axis (vertical in the phantom)."""
        return self.frame(T_world_bed)[:3, 2].copy()

    def bodies(self, T_world_bed: npt.ArrayLike) -> list[Body]:
        F = self.frame(T_world_bed)
        n = F[:3, 2]
        washers = [
            ring(
                f"washer {k}",
                c,
                n,
                self.washer_inner_mm,
                self.washer_outer_mm,
                self.washer_thickness_mm,
                MU_PER_MM["steel"],
                fine=True,
            )
            for k, c in zip(("entry", "target"), self.entry_target_world(T_world_bed))
        ]
        # the sponge stands on the frame's 5 mm base on the bed and covers the upper washer by 20 mm
        height_on_bed = transform_points(invert_rigid(T_world_bed), F[None, :3, 3])[0][2]
        bottom, top = BED_TOP_MM + 5.0, height_on_bed + self.vertical_offset_mm / 2 + 20.0
        sponge_centre = np.array([0.0, 0.0, (top + bottom) / 2 - height_on_bed])
        parts = [
            box(
                "sponge",
                F @ transform_from(np.eye(3), sponge_centre),
                (110.0, 110.0, top - bottom),
                MU_PER_MM["sponge"],
            )
        ]
        wall = 0.6 * (top - bottom)  # the frame's walls hold the lower part of the sponge
        for k, (dx, dy, sx, sy) in enumerate(
            ((-62, 0, 10, 134), (62, 0, 10, 134), (0, -62, 114, 10), (0, 62, 114, 10))
        ):
            T = F @ transform_from(np.eye(3), [dx, dy, bottom + wall / 2 - height_on_bed])
            parts.append(box(f"wooden frame {k}", T, (sx, sy, wall), MU_PER_MM["wood"]))
        return washers + parts

    def to_json(self) -> dict:
        return {
            **asdict(self),
            "washer_outer_mm": self.washer_outer_mm,
            "washer_thickness_mm": self.washer_thickness_mm,
        }


def _abdomen(T_world_bed: npt.ArrayLike, x_mm: float, y_mm: float) -> Body:
    """A bent foam sheet (half a cylindrical shell along the bed) as the abdomen (thesis 7.2.4)."""
    T = np.asarray(T_world_bed)
    frame = T @ transform_from(np.eye(3), [x_mm, y_mm, BED_TOP_MM])
    return half_cylinder_shell("foam abdomen", frame, 165.0, 20.0, 320.0, MU_PER_MM["foam"])


def _unit(v: npt.ArrayLike) -> Array:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _axes_along(direction: npt.ArrayLike) -> Array:
    """(3, 3) orthonormal columns, the first along ``direction``."""
    a = _unit(direction)
    helper = np.array([0.0, 1.0, 0.0]) if abs(a[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    b = _unit(np.cross(a, helper))
    return np.column_stack([a, b, np.cross(a, b)])


@dataclass(frozen=True)
class Phantom2:
    """Thesis 7.2.4: a foam kidney with three contrast-filled calyces in a foam abdomen.

    Calyces 1, 2, 3 are vertical, at 45° and horizontal; ``calyx`` is the one targeted. The target
    is its centre; the entry lies ``entry_depth_mm`` back along the approach (the calyx's own axis
    when it is steep enough, else tilted ``max_tilt_deg`` from vertical towards it).
    """

    calyx: int = 1
    centre_bed_mm: tuple[float, float, float] = (0.0, 0.0, -95.0)
    yaw_deg: float = 0.0
    entry_depth_mm: float = 8.0
    max_tilt_deg: float = 45.0
    kind: str = "phantom2"

    def frame(self, T_world_bed: npt.ArrayLike) -> Array:
        return np.asarray(T_world_bed) @ transform_from(rotation_z(self.yaw_deg), self.centre_bed_mm)

    def calyces_local(self) -> list[tuple[Array, Array]]:
        """(centre (3,), unit axis (3,)) of calyces 1-3 in the kidney frame, mm."""
        s = np.sqrt(0.5)
        return [
            (np.array([-24.0, 0.0, 4.0]), np.array([0.0, 0.0, 1.0])),
            (np.array([0.0, 2.0, 2.0]), np.array([s, 0.0, s])),
            (np.array([24.0, -2.0, 0.0]), np.array([1.0, 0.0, 0.0])),
        ]

    def entry_target_world(self, T_world_bed: npt.ArrayLike) -> tuple[Array, Array]:
        F = self.frame(T_world_bed)
        centre, axis = self.calyces_local()[self.calyx - 1]
        return _entry_target(F, centre, axis, self.entry_depth_mm, self.max_tilt_deg)

    def bodies(self, T_world_bed: npt.ArrayLike) -> list[Body]:
        F = self.frame(T_world_bed)
        R = F[:3, :3]
        out = [ellipsoid("foam kidney", F[:3, 3], R, (55.0, 30.0, 25.0), MU_PER_MM["foam"])]
        for k, (c, a) in enumerate(self.calyces_local(), 1):
            out.append(
                ellipsoid(
                    f"calyx {k}",
                    transform_points(F, [c])[0],
                    R @ _axes_along(a),
                    (9.0, 3.5, 3.5),
                    MU_PER_MM["contrast"],
                )
            )
        x, y = self.centre_bed_mm[:2]
        return out + [_abdomen(T_world_bed, x, y)]

    def to_json(self) -> dict:
        return asdict(self)


def _entry_target(F: Array, centre: Array, axis: Array, depth: float, max_tilt_deg: float) -> tuple[Array, Array]:
    """Target at a calyx's centre, entry ``depth`` back along an approach from above (world mm)."""
    up = _unit(axis if axis[2] >= 0 else -axis)
    tilt = np.degrees(np.arccos(np.clip(up[2], -1, 1)))
    if tilt > max_tilt_deg:
        horizontal = _unit([up[0], up[1], 0.0])
        t = np.radians(max_tilt_deg)
        up = np.cos(t) * np.array([0.0, 0.0, 1.0]) + np.sin(t) * horizontal
    target = transform_points(F, [centre])[0]
    entry = transform_points(F, [centre + depth * up])[0]
    return entry, target


@dataclass(frozen=True)
class PorcineKidney:
    """Thesis 7.3: a porcine-like kidney (tissue) with irregular contrast-filled calyces in the abdomen.

    A renal pelvis and ``n_calyces`` calyces radiate from the hilum, each an infundibulum (a thin
    neck) and a cup, with sizes and directions drawn from ``shape_seed``. The target calyx is the
    one whose cup points most steeply upwards; target = its cup centre, entry ``entry_depth_mm``
    back along its axis.
    """

    shape_seed: int = 7
    centre_bed_mm: tuple[float, float, float] = (0.0, 0.0, -95.0)
    yaw_deg: float = 0.0
    n_calyces: int = 7
    entry_depth_mm: float = 8.0
    kind: str = "porcine"

    def frame(self, T_world_bed: npt.ArrayLike) -> Array:
        return np.asarray(T_world_bed) @ transform_from(rotation_z(self.yaw_deg), self.centre_bed_mm)

    def collecting_system(self) -> list[tuple[str, Array, Array, Array]]:
        """(name, centre (3,), axes (3, 3), semi-axes (3,)) of each contrast ellipsoid, kidney frame."""
        rng = np.random.default_rng(self.shape_seed)
        hilum = np.array([0.0, -14.0, 0.0])
        parts = [("pelvis", hilum + [0.0, 4.0, 0.0], np.eye(3), np.array([14.0, 7.0, 5.0]))]
        for k in range(self.n_calyces):
            angle = np.radians(-150.0 + 300.0 * (k + rng.uniform(0.2, 0.8)) / self.n_calyces)
            direction = _unit([np.sin(angle), 0.55 + rng.uniform(-0.2, 0.2), np.cos(angle)])
            length = rng.uniform(22.0, 32.0)
            neck = hilum + direction * length * 0.55
            cup = hilum + direction * length + rng.normal(0.0, 1.0, 3)
            cup_axes = _axes_along(_unit(direction + rng.normal(0.0, 0.25, 3)))
            parts.append((f"infundibulum {k + 1}", neck, _axes_along(direction), np.array([length * 0.3, 1.6, 1.4])))
            parts.append((f"calyx {k + 1}", cup, cup_axes, np.array(rng.uniform([5.0, 3.0, 2.5], [8.0, 4.5, 4.0]))))
        return parts

    def target_calyx(self) -> tuple[Array, Array]:
        """(cup centre (3,), unit outward axis (3,)) of the targeted calyx, kidney frame."""
        hilum = np.array([0.0, -14.0, 0.0])
        cups = [(c, _unit(c - hilum)) for name, c, _, _ in self.collecting_system() if name.startswith("calyx")]
        return max(cups, key=lambda cup: cup[1][2])

    def entry_target_world(self, T_world_bed: npt.ArrayLike) -> tuple[Array, Array]:
        centre, outward = self.target_calyx()
        return _entry_target(self.frame(T_world_bed), centre, outward, self.entry_depth_mm, 45.0)

    def bodies(self, T_world_bed: npt.ArrayLike) -> list[Body]:
        F = self.frame(T_world_bed)
        R = F[:3, :3]
        out = [ellipsoid("kidney", F[:3, 3], R, (55.0, 30.0, 24.0), MU_PER_MM["tissue"])]
        for name, c, axes, semi in self.collecting_system():
            out.append(ellipsoid(name, transform_points(F, [c])[0], R @ axes, semi, MU_PER_MM["contrast"] * 0.8))
        x, y = self.centre_bed_mm[:2]
        return out + [_abdomen(T_world_bed, x, y)]

    def to_json(self) -> dict:
        return asdict(self)


def arm_bodies(
    arm: ArmDescription, theta_deg: npt.ArrayLike, T_world_base: npt.ArrayLike, markers: MarkerSet
) -> list[Body]:
    """The arm at joint angles ``theta_deg``: PVC column, links and yokes, steel wrist markers.

    Args:
        arm: the arm description (DH table and link sizes).
        theta_deg: (5,) joint angles, degrees.
        T_world_base: (4, 4) the base in the world, mm.
        markers: the wrist markers (wrist frame).

    Returns:
        bodies in the world frame (markers named ``marker <id>``).
    """
    frames = np.asarray(T_world_base) @ frame_poses(arm, theta_deg)
    pvc = MU_PER_MM["pvc"]
    width, wall = arm.link("tube_width_mm"), arm.link("tube_wall_mm")
    origins = frames[:, :3, 3]
    out = [
        box(
            "column",
            frames[0] @ transform_from(np.eye(3), [0.0, 0.0, arm.d_mm[0] / 2]),
            (arm.link("column_width_mm"),) * 2 + (arm.d_mm[0],),
            pvc,
        ),
    ]
    gyro = origins[5]
    yoke_room = arm.link("yoke_outer_radius_mm") + 5.0
    for name, start, end in (("link 2", origins[1], origins[2]), ("link 3", origins[3], gyro)):
        axis = end - start
        length = float(np.linalg.norm(axis))
        if name == "link 3":
            length -= yoke_room
        if length <= 1.0:
            continue
        z = axis / np.linalg.norm(axis)
        R = _axes_along(z)[:, [1, 2, 0]]
        out.append(tube(name, transform_from(R, start + z * length / 2), width, length, wall, pvc))
    W = frames[5]
    section = arm.link("yoke_section_mm")
    r_out, r_in = arm.link("yoke_outer_radius_mm"), arm.link("yoke_inner_radius_mm")
    outer_normal = _unit(np.cross(frames[3][:3, 2], frames[4][:3, 2]))
    out.append(ring("outer yoke", gyro, outer_normal, 2 * (r_out - section), 2 * r_out, section, pvc))
    marker_radius = float(np.median(np.linalg.norm(markers.centres_mm[:, 1:], axis=1)))
    out.append(ring("inner yoke", gyro, W[:3, 0], 2 * (marker_radius - 5), 2 * min(marker_radius + 5, r_in), 16.0, pvc))
    needle = -W[:3, 0]
    offset, length = arm.link("needle_guide_offset_mm"), arm.link("needle_guide_length_mm")
    guide = arm.link("needle_guide_outer_diameter_mm")
    out.append(
        rod("needle guide", gyro + offset * needle, gyro + (offset + length) * needle, guide, pvc, bore_mm=guide - 2.0)
    )
    for marker_id, centre, diameter in zip(markers.ids, transform_points(W, markers.centres_mm), markers.diameters_mm):
        out.append(sphere(f"marker {marker_id}", centre, diameter, MU_PER_MM["steel"]))
    return out


def centred_on_wrist(scene, T_world_bed: npt.ArrayLike, gyro_offset_mm: float, xy_bed_mm: npt.ArrayLike):
    """The scene moved across the bed so that the midpoint of target and gyro-centre lies over ``xy_bed_mm``.

    For an oblique approach the gyro-centre sits far to one side of the target; a surgeon then
    places the patient (or the C) so that both stay in view. Returns a scene of the same type.
    """
    entry, target = scene.entry_target_world(T_world_bed)
    gyro = entry - gyro_offset_mm * (target - entry) / np.linalg.norm(target - entry)
    mid = transform_points(invert_rigid(T_world_bed), [(gyro + target) / 2])[0]
    shift = np.asarray(xy_bed_mm, dtype=np.float64) - mid[:2]
    c = scene.centre_bed_mm
    return replace(scene, centre_bed_mm=(float(c[0] + shift[0]), float(c[1] + shift[1]), float(c[2])))
