"""Drawing the world (mm) in viser: C-arm views, overlays on the images, points, ellipsoids, the arm.

Thin helpers over viser's scene API; every position comes from the core (``placement``, the
calibration, the plan). Overlays on an image are children of its image node, drawn in the node's
frame (x right, y down, mm) ``OVERLAY_LIFT_MM`` towards the source, so the image is never
re-encoded to show a pick or a curve.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import viser
from viser.extras import ViserUrdf

from planner3d.arm.description import ArmDescription
from planner3d.arm.urdf_model import URDF_PATH, model_files, write_model_files
from planner3d.geometry.transforms import wxyz_from_matrix
from planner3d.paths import repository_root
from planner3d.viewer.placement import DetectorImage, local_from_pixel, world_from_pixel

Array = npt.NDArray[np.float64]
Color = tuple[int, int, int]

#: Overlays float this far in front of their image (towards the source), mm.
OVERLAY_LIFT_MM = 0.5
#: URDF metres -> world millimetres.
URDF_SCALE = 1000.0


def display_rgb(image: np.ndarray, low_percentile: float = 0.5, high_percentile: float = 99.5) -> npt.NDArray[np.uint8]:
    """A grey image (H, W) as the (H, W, 3) uint8 viser needs; 16-bit images are windowed.

    A uint8 image is shown as stored; any other depth is windowed linearly between the given
    percentiles of its values.
    """
    grey = np.asarray(image)
    if grey.dtype != np.uint8:
        lo, hi = np.percentile(grey, [low_percentile, high_percentile])
        scaled = (grey.astype(np.float64) - lo) / max(hi - lo, 1e-9)
        grey = np.clip(np.round(255.0 * scaled), 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, np.newaxis], 3, axis=2)


def add_detector_image(
    server: viser.ViserServer, name: str, image: np.ndarray, placement: DetectorImage, max_width_px: int = 512
) -> viser.ImageHandle:
    """The image node on its detector plane, downscaled to ``max_width_px`` and sent as JPEG (the 3D
    layout shows where the images are; picking happens on the full-resolution 2D layout)."""
    rgb = display_rgb(image)
    if rgb.shape[1] > max_width_px:
        scale = max_width_px / rgb.shape[1]
        rgb = cv2.resize(rgb, (max_width_px, int(round(rgb.shape[0] * scale))), interpolation=cv2.INTER_AREA)
    return server.scene.add_image(
        name,
        rgb,
        placement.render_width_mm,
        placement.render_height_mm,
        format="jpeg",
        jpeg_quality=85,
        wxyz=placement.wxyz,
        position=placement.centre_mm,
        cast_shadow=False,
        receive_shadow=False,
    )


def add_carm_pose(server: viser.ViserServer, name: str, placement: DetectorImage, color: Color) -> None:
    """The source (a sphere) and the frustum (source to the image's corners, and its outline)."""
    w, h = placement.width_px, placement.height_px
    corners = world_from_pixel(placement, [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    rays = np.stack([np.repeat(placement.source_mm[np.newaxis], 4, axis=0), corners], axis=1)
    outline = np.stack([corners, np.roll(corners, -1, axis=0)], axis=1)
    server.scene.add_icosphere(f"{name}/source", radius=8.0, color=color, position=placement.source_mm)
    server.scene.add_label(f"{name}/source_label", f"source {name.rsplit('/', 1)[-1]}", position=placement.source_mm)
    server.scene.add_line_segments(
        f"{name}/frustum", np.concatenate([rays, outline]), color, thickness=1.5, thickness_units="screen"
    )


def image_polyline(
    server: viser.ViserServer,
    name: str,
    placement: DetectorImage,
    pixels: npt.ArrayLike,
    color: Color,
    thickness: float = 2.0,
) -> None:
    """A polyline (M, 2) in raw pixels drawn on an image; ``name`` is a child of the image node."""
    px = np.asarray(pixels, dtype=np.float64)
    if len(px) < 2:
        remove(server, name)
        return
    local = _lifted(placement, px)
    server.scene.add_line_segments(
        name, np.stack([local[:-1], local[1:]], axis=1), color, thickness=thickness, thickness_units="screen"
    )


def image_point(
    server: viser.ViserServer,
    name: str,
    placement: DetectorImage,
    pixel: npt.ArrayLike,
    color: Color,
    radius_px: float = 5.0,
) -> None:
    """A dot at a raw pixel on an image; ``name`` is a child of the image node."""
    local = _lifted(placement, np.asarray(pixel, dtype=np.float64).reshape(1, 2))[0]
    radius = radius_px * placement.render_width_mm / placement.width_px
    server.scene.add_icosphere(name, radius=radius, color=color, position=local, subdivisions=2, cast_shadow=False)


def image_cross(
    server: viser.ViserServer,
    name: str,
    placement: DetectorImage,
    pixel: npt.ArrayLike,
    color: Color,
    size_px: float = 8.0,
) -> None:
    """A '+' at a raw pixel on an image (suggestions, ground truth)."""
    p = np.asarray(pixel, dtype=np.float64).reshape(2)
    ends = np.array([[-size_px, 0], [size_px, 0], [0, -size_px], [0, size_px]]) + p
    local = _lifted(placement, ends)
    server.scene.add_line_segments(name, local.reshape(2, 2, 3), color, thickness=2.0, thickness_units="screen")


def world_segments(
    server: viser.ViserServer,
    name: str,
    starts: npt.ArrayLike,
    ends: npt.ArrayLike,
    color: Color,
    thickness: float = 2.0,
) -> None:
    """Line segments from ``starts`` (N, 3) to ``ends`` (N, 3), world mm."""
    segments = np.stack(
        [np.asarray(starts, dtype=np.float64).reshape(-1, 3), np.asarray(ends, dtype=np.float64).reshape(-1, 3)], axis=1
    )
    server.scene.add_line_segments(name, segments, color, thickness=thickness, thickness_units="screen")


def ellipsoid(
    server: viser.ViserServer,
    name: str,
    centre_mm: npt.ArrayLike,
    covariance_mm2: npt.ArrayLike,
    color: Color,
    k_sigma: float = 3.0,
) -> None:
    """The k-sigma ellipsoid of a 3D covariance (a scaled, turned icosphere), world mm."""
    values, vectors = np.linalg.eigh(np.asarray(covariance_mm2, dtype=np.float64))
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    semi_axes = k_sigma * np.sqrt(np.clip(values, 1e-12, None))
    server.scene.add_icosphere(
        name,
        radius=1.0,
        color=color,
        scale=tuple(semi_axes),
        wxyz=wxyz_from_matrix(vectors),
        position=np.asarray(centre_mm),
        opacity=0.45,
        subdivisions=3,
        cast_shadow=False,
    )


def set_pose(handle: viser.SceneNodeHandle, T_world_node: npt.ArrayLike) -> None:
    """Place a node at a (4, 4) pose (mm)."""
    T = np.asarray(T_world_node, dtype=np.float64)
    handle.wxyz = wxyz_from_matrix(T[:3, :3])
    handle.position = T[:3, 3]


def urdf_path_for(arm: ArmDescription, bundled: bool) -> Path:
    """The URDF to show: the repository's for the bundled arm, else one generated for this arm."""
    if bundled:
        return repository_root() / URDF_PATH
    folder = Path(tempfile.mkdtemp(prefix="planner3d-urdf-"))
    write_model_files(folder, model_files(arm))
    return folder / URDF_PATH


def add_arm(server: viser.ViserServer, root: str, urdf_path: Path, ghost: bool) -> tuple[viser.FrameHandle, ViserUrdf]:
    """The arm's URDF under a frame ``root`` (place it with ``set_pose``), scaled to mm."""
    frame = server.scene.add_frame(root, show_axes=False)
    colour = (0.75, 0.75, 0.8, 0.25) if ghost else None
    return frame, ViserUrdf(server, urdf_path, scale=URDF_SCALE, root_node_name=root, mesh_color_override=colour)


def remove(server: viser.ViserServer, name: str) -> None:
    """Remove a node if it exists (no error otherwise)."""
    server.scene.remove_by_name(name)


def _lifted(placement: DetectorImage, pixels: Array) -> Array:
    local = local_from_pixel(placement, pixels)
    return np.column_stack([local, np.full(len(local), -OVERLAY_LIFT_MM)])
