"""Where things sit in the viewer's world frame (mm): each X-ray on its detector plane, screen pixels.

Pure numpy, no viser: the viewer's click handling and its tests share these functions.

An image node in viser is a rectangle in its own frame with x to the right, y down (the top row
at -y) and its centre at the origin, seen from -z (viser draws it double sided). So an image whose
frame is the view's camera frame (x right, y down, z from the source towards the detector:
``R_world_image = R.T`` from P = K R [I | -C]), placed at depth ``distance_mm`` in front of the
source, shows the raw image exactly as the source sees the detector. A click gives a world ray;
intersecting it with the plane z = 0 of that frame gives the pixel (``pixel_from_ray``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.checks import check_points
from planner3d.geometry.transforms import matrix_from_wxyz, wxyz_from_matrix

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class DetectorImage:
    """One view's image placed on its detector plane.

    Attributes:
        width_px, height_px: the image size, px.
        R_world_image: shape (3, 3), columns = image x (right), y (down), z (source -> detector) in the world.
        centre_mm: shape (3,), the image rectangle's centre, world mm.
        render_width_mm, render_height_mm: the rectangle's size, mm.
        source_mm: shape (3,), the X-ray source (camera centre C), world mm.
        distance_mm: the plane's depth in front of the source, mm.
    """

    width_px: int
    height_px: int
    R_world_image: Array
    centre_mm: Array
    render_width_mm: float
    render_height_mm: float
    source_mm: Array
    distance_mm: float

    @property
    def wxyz(self) -> Array:
        """The image frame's orientation as a quaternion (w, x, y, z), for viser."""
        return wxyz_from_matrix(self.R_world_image)


def detector_image(P: npt.ArrayLike, image_size: tuple[int, int], distance_mm: float) -> DetectorImage:
    """Place an image of size (width, height) px on the plane ``distance_mm`` in front of P's source.

    The rectangle's corners are where the rays through the outer pixel edges (-0.5 and W - 0.5,
    -0.5 and H - 0.5) meet that plane (the skew of K, if any, is not drawn).

    Args:
        P: shape (3, 4), the view's projection (world mm -> corrected px).
        image_size: (width, height), px.
        distance_mm: depth of the plane from the source along the viewing axis (e.g. the SID), mm.
    """
    K, R, C = decompose_projection(P)
    width, height = image_size
    centre_cam = distance_mm * np.linalg.solve(K, [(width - 1) / 2.0, (height - 1) / 2.0, 1.0])
    return DetectorImage(
        width_px=int(width),
        height_px=int(height),
        R_world_image=R.T,
        centre_mm=C + R.T @ centre_cam,
        render_width_mm=float(width * distance_mm / K[0, 0]),
        render_height_mm=float(height * distance_mm / K[1, 1]),
        source_mm=C,
        distance_mm=float(distance_mm),
    )


def image_corners(image: DetectorImage) -> Array:
    """The four corners (4, 3) of an image's rectangle on its detector plane, world mm."""
    signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], dtype=np.float64)
    half = 0.5 * signs * [image.render_width_mm, image.render_height_mm]
    return image.centre_mm + half @ image.R_world_image[:, :2].T


def local_from_pixel(image: DetectorImage, pixels: npt.ArrayLike) -> Array:
    """Pixels (N, 2) -> points (N, 2) in the image node's frame, mm (pixel centres at integers)."""
    px = check_points(pixels, 2, "pixels")
    size_px = np.array([image.width_px, image.height_px], dtype=np.float64)
    size_mm = np.array([image.render_width_mm, image.render_height_mm])
    return ((px + 0.5) / size_px - 0.5) * size_mm


def pixel_from_local(image: DetectorImage, local_mm: npt.ArrayLike) -> Array:
    """Points (N, 2) in the image node's frame, mm -> pixels (N, 2); inverse of ``local_from_pixel``."""
    xy = check_points(local_mm, 2, "local_mm")
    size_px = np.array([image.width_px, image.height_px], dtype=np.float64)
    size_mm = np.array([image.render_width_mm, image.render_height_mm])
    return (xy / size_mm + 0.5) * size_px - 0.5


def world_from_pixel(image: DetectorImage, pixels: npt.ArrayLike, lift_mm: float = 0.0) -> Array:
    """Pixels (N, 2) -> their world points (N, 3) on the image, mm; ``lift_mm`` towards the source."""
    local = local_from_pixel(image, pixels)
    local3 = np.column_stack([local, np.full(len(local), -lift_mm)])
    return image.centre_mm + local3 @ image.R_world_image.T


def pixel_from_ray(image: DetectorImage, origin: npt.ArrayLike, direction: npt.ArrayLike) -> Array | None:
    """The pixel (2,) where a world ray meets the image plane, or None if it misses the image.

    Args:
        origin: shape (3,), ray origin, world mm.
        direction: shape (3,), ray direction (any length), world.
    """
    R = image.R_world_image
    o = R.T @ (np.asarray(origin, dtype=np.float64) - image.centre_mm)
    d = R.T @ np.asarray(direction, dtype=np.float64)
    if abs(d[2]) < 1e-12:
        return None
    t = -o[2] / d[2]
    if t < 0:
        return None
    px = pixel_from_local(image, (o + t * d)[np.newaxis, :2])[0]
    inside = -0.5 <= px[0] <= image.width_px - 0.5 and -0.5 <= px[1] <= image.height_px - 0.5
    return px if inside else None


def screen_from_world(
    position: npt.ArrayLike, wxyz: npt.ArrayLike, fov_rad: float, aspect: float, X_world: npt.ArrayLike
) -> Array:
    """Where world points appear on a viewer's canvas, as fractions (N, 2) of its width and height.

    The viewer's camera follows OpenCV's convention (x right, y down, z forward; ``wxyz`` and
    ``position`` give the camera's pose in the world) with a vertical field of view ``fov_rad`` and
    ``aspect`` = width / height. (0, 0) is the canvas's top-left corner, (1, 1) its bottom-right.
    """
    X = check_points(X_world, 3, "X_world")
    p = (X - np.asarray(position, dtype=np.float64)) @ matrix_from_wxyz(wxyz)
    t = np.tan(fov_rad / 2.0)
    ndc = np.column_stack([p[:, 0] / (p[:, 2] * t * aspect), p[:, 1] / (p[:, 2] * t)])
    return (1.0 + ndc) / 2.0


def look_from(eye_mm: npt.ArrayLike, target_mm: npt.ArrayLike, down: npt.ArrayLike) -> tuple[Array, Array]:
    """A camera pose at ``eye_mm`` looking at ``target_mm`` with image-down close to ``down``.

    Returns:
        position (3,) and wxyz (4,) of the camera (OpenCV convention).
    """
    eye = np.asarray(eye_mm, dtype=np.float64)
    z = np.asarray(target_mm, dtype=np.float64) - eye
    z /= np.linalg.norm(z)
    y = np.asarray(down, dtype=np.float64) - (np.asarray(down, dtype=np.float64) @ z) * z
    if np.linalg.norm(y) < 1e-9:
        y = np.eye(3)[np.argmin(np.abs(z))] - z * z[np.argmin(np.abs(z))]
    y /= np.linalg.norm(y)
    return eye, wxyz_from_matrix(np.column_stack([np.cross(y, z), y, z]))


#: A label's box per character and its height, as fractions of the font height (a sans-serif
#: glyph averages under 0.62 of the height; the box adds a margin).
LABEL_CHAR_WIDTH = 0.62
LABEL_BOX_HEIGHT = 1.3


def label_size(text: str, font_height: float) -> tuple[float, float]:
    """The box (width, height) a one-line label of ``text`` takes at ``font_height``, same units."""
    return (LABEL_CHAR_WIDTH * font_height * (len(text) + 1), LABEL_BOX_HEIGHT * font_height)


def boxes_overlap(a_centre: Array, a_size: Array, b_centre: Array, b_size: Array) -> bool:
    """Whether two axis-aligned boxes (centre (2,), size (2,)) overlap (touching is not overlapping)."""
    return bool(np.all(np.abs(np.asarray(a_centre) - b_centre) < (np.asarray(a_size) + b_size) / 2.0))


def place_labels(anchors: npt.ArrayLike, sizes: npt.ArrayLike, clearance: float, rings: int = 12) -> Array:
    """Label boxes that never overlap each other or any anchor's mark (greedy, in the given order).

    Each label is tried beside its own anchor first, in eight directions (right, left, below,
    above, then the diagonals) just clear of its mark (a square of half-side ``clearance`` about
    the anchor), then on rings further out (steps of one box height); the first free place is
    taken. A label placed away from its anchor is for a leader line from the mark to it.

    Args:
        anchors: (N, 2) where each label's point is (x right, y down, any units).
        sizes: (N, 2) each label's box (width, height), same units (``label_size``).
        clearance: half-side of the square kept free about every anchor (its ring), same units.
        rings: how many rings further out to try before stacking the label below everything.

    Returns:
        (N, 2) each label box's centre.
    """
    anchors = check_points(anchors, 2, "anchors")
    sizes = check_points(sizes, 2, "sizes")
    marks = np.full(2, 2.0 * clearance)
    directions = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [-1, 1], [1, -1], [-1, -1]], dtype=np.float64)
    placed: list[tuple[Array, Array]] = []
    out = np.zeros_like(anchors)
    for i, (anchor, size) in enumerate(zip(anchors, sizes)):
        half = size / 2.0
        choice = None
        for ring in range(rings + 1):
            for d in directions:
                centre = anchor + d * (clearance + half + ring * size[1])
                free = not any(boxes_overlap(centre, size, c, s) for c, s in placed)
                free = free and not any(boxes_overlap(centre, size, a, marks) for a in anchors)
                if free:
                    choice = centre
                    break
            if choice is not None:
                break
        if choice is None:  # below everything placed so far
            lowest = max([anchors[:, 1].max() + clearance] + [c[1] + s[1] / 2.0 for c, s in placed])
            choice = np.array([anchor[0], lowest + half[1]])
        placed.append((choice, size))
        out[i] = choice
    return out
