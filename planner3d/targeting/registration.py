"""Wrist registration: the wrist frame in the world from the four triangulated wrist markers.

Two methods (thesis 5.2.2 and issue 5):
  * ``geometry.transforms.rigid_fit`` (the default): the least-squares rigid transform (Kabsch / Umeyama without
    scale) taking the marker file (wrist frame) onto the triangulated markers (world); its RMS
    residual is the quality check.
  * ``thesis_wrist_frame``: the thesis's construction: y = l2 (M2 -> M1), l1 = M3 -> M4,
    x' = l1 × l2, x_wrist = x' turned about l2 by the tilt (+17° in the thesis; derived here from
    the marker file by ``marker_tilt_deg``), z = x × y, origin the triangulated gyro-centre (the
    intersection of the two marker lines in each image, ``line_intersection_2d``).
Convention: ``T_a_b`` (4, 4) maps points in frame b to frame a; mm.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.errors import DegenerateConfigurationError, PlannerError
from planner3d.geometry.checks import check_matrix, check_points
from planner3d.geometry.markers import MarkerSet, wrist_marker_centres
from planner3d.geometry.transforms import invert_rigid, matrix_from_axis_angle

THESIS_TILT_DEG = 17.0  # thesis 5.2.2, from its CMM measurement


def marker_lines(markers_mm: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Unit directions of l2 (M2 -> M1) and l1 (M3 -> M4) (thesis Figure 5.4).

    Args:
        markers_mm: shape (4, 3), M1, M2, M3, M4 in that order, in any one frame, mm.

    Returns:
        (l2, l1), each shape (3,), unit.
    """
    M = check_points(markers_mm, 3, "markers (M1, M2, M3, M4)", min_count=4)
    if M.shape[0] != 4:
        raise PlannerError(f"markers (M1, M2, M3, M4) must be 4 points, got {M.shape[0]}")
    l2, l1 = M[0] - M[1], M[3] - M[2]
    for name, v in (("M2 -> M1 (l2)", l2), ("M3 -> M4 (l1)", l1)):
        if np.linalg.norm(v) < 1e-9:
            raise DegenerateConfigurationError(f"wrist markers: the two markers of line {name} coincide")
    l2, l1 = l2 / np.linalg.norm(l2), l1 / np.linalg.norm(l1)
    if np.linalg.norm(np.cross(l1, l2)) < 1e-6:
        raise DegenerateConfigurationError("wrist markers: lines l1 and l2 are parallel, so l1 × l2 is undefined")
    return l2, l1


def marker_tilt_deg(markers: MarkerSet) -> float:
    """The angle about l2 from x' = l1 × l2 to the wrist frame's x, from the marker file (thesis: 17°).

    Args:
        markers: the wrist-marker file (wrist frame), with M1…M4.

    Returns:
        degrees, signed by the right-hand rule about l2 (positive for the prototype).
    """
    l2, l1 = marker_lines(wrist_marker_centres(markers))
    x_prime = np.cross(l1, l2)
    x_prime /= np.linalg.norm(x_prime)
    x_axis = np.array([1.0, 0.0, 0.0]) - l2[0] * l2  # the wrist x made normal to l2 (the file's l2 is ~y)
    return float(np.degrees(np.arctan2(np.cross(x_prime, x_axis) @ l2, x_prime @ x_axis)))


def thesis_wrist_frame(
    markers_world_mm: npt.ArrayLike, gyro_centre_world_mm: npt.ArrayLike, tilt_deg: float = THESIS_TILT_DEG
) -> npt.NDArray[np.float64]:
    """T_world_wrist by the thesis's construction (5.2.2, eq. 5.2).

    Args:
        markers_world_mm: shape (4, 3), triangulated M1, M2, M3, M4, world mm.
        gyro_centre_world_mm: shape (3,), the triangulated gyro-centre (origin of the wrist frame), world mm.
        tilt_deg: rotation of x' about l2 onto x_wrist; ``marker_tilt_deg(file)`` or the thesis's 17°.

    Returns:
        shape (4, 4), columns x_wrist, y_wrist = l2, z_wrist = x × y and the origin, in the world.
    """
    l2, l1 = marker_lines(markers_world_mm)
    origin = check_points(gyro_centre_world_mm, 3, "gyro_centre_world_mm")[0]
    x_prime = np.cross(l1, l2)
    x = matrix_from_axis_angle(l2, np.radians(tilt_deg)) @ (x_prime / np.linalg.norm(x_prime))
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, l2, np.cross(x, l2), origin
    return T


def line_intersection_2d(
    l1_points: npt.ArrayLike, l2_points: npt.ArrayLike, min_angle_deg: float = 0.01
) -> npt.NDArray[np.float64]:
    """The image-space gyro-centre: the point closest (least squares) to two lines through marker pairs.

    For two lines that are not parallel this is their intersection; its error grows as
    1/sin(angle between the lines).

    Args:
        l1_points: shape (2, 2), the image centres of M3 and M4, px.
        l2_points: shape (2, 2), the image centres of M2 and M1, px.
        min_angle_deg: lines closer than this to parallel are refused.

    Returns:
        shape (2,), px.

    Raises:
        DegenerateConfigurationError: a line's two points coincide, or the lines are parallel.
    """
    normals, offsets = [], []
    for name, pts in (("l1", l1_points), ("l2", l2_points)):
        p = check_matrix(pts, (2, 2), f"{name}_points")
        d = p[1] - p[0]
        length = np.linalg.norm(d)
        if length < 1e-9:
            raise DegenerateConfigurationError(f"line_intersection_2d: the two points of {name} coincide")
        n = np.array([-d[1], d[0]]) / length
        normals.append(n)
        offsets.append(n @ p[0])
    N = np.array(normals)
    sine = abs(N[0, 0] * N[1, 1] - N[0, 1] * N[1, 0])
    if sine < np.sin(np.radians(min_angle_deg)):
        raise DegenerateConfigurationError(
            "line_intersection_2d: the marker lines are parallel in this image "
            f"(angle {np.degrees(np.arcsin(min(sine, 1.0))):.4f} deg)"
        )
    return np.linalg.lstsq(N, np.array(offsets), rcond=None)[0]


def T_base_world(T_world_wrist: npt.ArrayLike, T_base_wrist: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """World to base through the wrist: P_base = T_base_wrist · T_world_wrist⁻¹ · P_world (thesis eq. 5.1, 5.3).

    Args:
        T_world_wrist: shape (4, 4), the registered wrist frame in the world (from the markers).
        T_base_wrist: shape (4, 4), forward kinematics at the joint angles read when the images were taken.

    Returns:
        shape (4, 4).
    """
    T_ww = check_matrix(T_world_wrist, (4, 4), "T_world_wrist")
    T_bw = check_matrix(T_base_wrist, (4, 4), "T_base_wrist")
    return T_bw @ invert_rigid(T_ww)
