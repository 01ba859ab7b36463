"""C-arm pose geometry: where source and detector are for a pose, and its pinhole P.

Shared by the planner (the nominal pose of a view is its hint for correspondence) and by the
simulator (the true pose, nominal plus theatre errors).

Follows the hardware README ("C-arm", Philips BV Pulsera, thesis Section 4.3.1). Frames: the *bed
frame* has z up, x across the bed, y along it; at the nominal 0° pose the beam runs along +z
(source below the bed) and image x / y (down) run along bed +x / +y as seen from the source. A
pose turns the whole C about an orbital axis parallel to y that lies ``pivot_below_iso_mm``
below the isocentre (towards the source at 0°), by -orbital_deg about +y (right-hand rule), then
shifts it ``lateral_mm`` along +x ("A"); small extra terms (angulation about x, a shift, the
detector's in-plane roll, the principal point's offset) make the true pose differ from nominal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.geometry.camera import projection_from_krc
from planner3d.geometry.transforms import rotation_x, rotation_y, rotation_z

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class CArmGeometry:
    """The C-arm's fixed build (nominal values of the hardware README).

    Attributes:
        sid_mm: source-to-image (detector plane) distance, mm.
        sod_mm: source-to-isocentre distance, mm.
        pixel_mm: pixel pitch at the detector, mm.
        width_px, height_px: image size, px.
        field_diameter_px: diameter of the circular field (raw image), px.
        isocentre_bed_mm: (3,) the isocentre in the bed frame at the nominal 0° pose, mm.
        pivot_below_iso_mm: distance of the orbital axis from the isocentre towards the source, mm.
    """

    sid_mm: float = 1000.0
    sod_mm: float = 610.0
    pixel_mm: float = 0.305
    width_px: int = 1280
    height_px: int = 1024
    field_diameter_px: float = 1000.0
    isocentre_bed_mm: tuple[float, float, float] = (0.0, 0.0, -135.0)
    pivot_below_iso_mm: float = 110.0

    @property
    def focal_px(self) -> float:
        """Source-to-image distance in pixels (the pinhole's focal length)."""
        return self.sid_mm / self.pixel_mm

    @property
    def image_centre_px(self) -> Array:
        """(2,) centre of the image, px (top-left pixel centre at (0, 0))."""
        return np.array([(self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0])


@dataclass(frozen=True)
class CArmPose:
    """One true pose of the C.

    Attributes:
        orbital_deg: orbital angle "E" (README sign: +20 turns the C by -20° about +y).
        lateral_mm: lateral shift "A" along +x, mm.
        angulation_deg: small rotation of the C about the bed's x axis (about the pivot), degrees.
        shift_mm: (3,) extra translation of the whole C, bed frame, mm.
        roll_deg: in-plane rotation of the detector about the beam, degrees.
        principal_offset_px: (2,) principal point minus image centre, px.
    """

    orbital_deg: float
    lateral_mm: float
    angulation_deg: float = 0.0
    shift_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    roll_deg: float = 0.0
    principal_offset_px: tuple[float, float] = (0.0, 0.0)


def c_transform(geometry: CArmGeometry, pose: CArmPose) -> tuple[Array, Array]:
    """The rigid motion of the C from its nominal 0° place to ``pose``, in the bed frame.

    Returns:
        (R, t): (3, 3) and (3,), a point q of the C at 0° moves to R q + t, mm.
    """
    iso = np.asarray(geometry.isocentre_bed_mm, dtype=np.float64)
    pivot = iso - np.array([0.0, 0.0, geometry.pivot_below_iso_mm])
    R = rotation_x(pose.angulation_deg) @ rotation_y(-pose.orbital_deg)
    t = pivot - R @ pivot + np.array([pose.lateral_mm, 0.0, 0.0]) + np.asarray(pose.shift_mm, dtype=np.float64)
    return R, t


def carm_camera(geometry: CArmGeometry, pose: CArmPose) -> tuple[Array, Array, Array]:
    """The pinhole of a pose in the bed frame (thesis eq. 3.17).

    Returns:
        K: (3, 3) intrinsics, px. R: (3, 3) rotation bed -> camera (camera z along the beam,
        x / y along image x / y). C: (3,) the source, bed frame, mm.
    """
    Rc, t = c_transform(geometry, pose)
    iso = np.asarray(geometry.isocentre_bed_mm, dtype=np.float64)
    source0 = iso - np.array([0.0, 0.0, geometry.sod_mm])
    C = Rc @ source0 + t
    R_bed_cam = Rc @ rotation_z(pose.roll_deg)
    f = geometry.focal_px
    cx, cy = geometry.image_centre_px + np.asarray(pose.principal_offset_px, dtype=np.float64)
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return K, R_bed_cam.T, C


def carm_projection(geometry: CArmGeometry, pose: CArmPose, T_world_bed: npt.ArrayLike | None = None) -> Array:
    """The true P of a pose, mapping world points (mm) to ideal pixels.

    Args:
        geometry: the C-arm build.
        pose: its true pose.
        T_world_bed: (4, 4) the bed frame in the world (calibration-object) frame; None = identity.

    Returns:
        (3, 4) P = K R [I | -C] with world-frame R and C.
    """
    K, R_cam_bed, C_bed = carm_camera(geometry, pose)
    T = np.eye(4) if T_world_bed is None else np.asarray(T_world_bed, dtype=np.float64)
    R_world_bed, t_world_bed = T[:3, :3], T[:3, 3]
    return projection_from_krc(K, R_cam_bed @ R_world_bed.T, R_world_bed @ C_bed + t_world_bed)


def beam_direction(geometry: CArmGeometry, pose: CArmPose) -> Array:
    """(3,) unit vector from source to detector, bed frame (README: (-sin E, 0, cos E) for angulation 0)."""
    Rc, _ = c_transform(geometry, pose)
    return Rc @ np.array([0.0, 0.0, 1.0])
