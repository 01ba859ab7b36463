"""A second placement of the calibration object on the bed (issue 21.3): the truth of the move.

The C-arm stays at each calibration pose; the radiographer slides the object along the bed by
about half the imaged spacing of its spheres, so that the second image's spheres fall between the
first's (what a second placement adds to the local field's sampling), turning it a little as a
hand does. The object's spheres lie on a 10 mm grid and image about 5 px/mm apart, some 100 px
from their nearest neighbour: a 10 mm slide moves them about 50 px. Of the four ways along the
bed's axes the simulator slides the object the way that keeps the most spheres inside the field
in both views (the radiographer looks at the screen). The move is the truth a two-placement
calibration (``geometry.placements``) must recover.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from planner3d.io.case import RecordedCase
from planner3d.simulate.render import render_image
from planner3d.simulate.scene import bed_bodies, calibration_object_bodies
from planner3d.simulate.theatre import NOMINAL_VIEWS, SPHERE_MARGIN_PX, Session, Shot, stream

Array = npt.NDArray[np.float64]

#: The simulator's second placement: a turn about the bed's normal, degrees (a hand's, within
#: what the sphere correspondence searches), and the slide along the bed, mm (module docstring).
TURN_DEG = 2.0
SLIDE_MM = 10.0
#: The slides tried, in the bed's (x, y) axes, mm: the first that keeps the most spheres in the field.
SLIDES_MM = ((SLIDE_MM, 0.0), (-SLIDE_MM, 0.0), (0.0, SLIDE_MM), (0.0, -SLIDE_MM))
#: The random stream of the second placement's images (``theatre.stream``'s first key).
STREAM = 11


def second_placement(
    centres_mm: npt.ArrayLike,
    T_world_bed: npt.ArrayLike,
    turn_deg: float = TURN_DEG,
    slide_mm: tuple[float, float] = SLIDES_MM[0],
) -> Array:
    """(4, 4) pose of the moved object in the world (= first placement) frame, mm.

    Args:
        centres_mm: shape (N, 3), the object's sphere centres at the first placement (world), mm.
        T_world_bed: shape (4, 4), the bed frame (z: its normal) in the world frame.
        turn_deg: the turn about the bed's normal through the spheres' middle, degrees.
        slide_mm: the slide along the bed's x and y, mm.
    """
    bed = np.asarray(T_world_bed, dtype=np.float64)
    middle = np.asarray(centres_mm, dtype=np.float64).mean(axis=0)
    R = Rotation.from_rotvec(np.radians(turn_deg) * bed[:3, 2]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = middle - R @ middle + slide_mm[0] * bed[:3, 0] + slide_mm[1] * bed[:3, 1]
    return T


def spheres_in_field(session: Session, T_world_second: Array, margin_px: float = SPHERE_MARGIN_PX) -> int:
    """How many of the moved object's spheres image inside the field in the worse calibration view."""
    centres = session.spheres.centres_mm @ T_world_second[:3, :3].T + T_world_second[:3, 3]
    counts = []
    for pose in session.calibration_poses.values():
        e = session.exposure(pose)
        r = np.linalg.norm(e.raw_of_world(centres) - np.asarray(e.field_centre_px), axis=1)
        counts.append(int(np.sum(r < e.field_radius_px - margin_px)))
    return min(counts)


def session_second_placement(session: Session) -> Array:
    """(4, 4) the session's second placement: the slide of ``SLIDES_MM`` that keeps the most spheres
    inside the field of both views (the first of equals), with the turn ``TURN_DEG``."""
    moves = [second_placement(session.spheres.centres_mm, session.T_world_bed, slide_mm=s) for s in SLIDES_MM]
    counts = [spheres_in_field(session, T) for T in moves]
    return moves[int(np.argmax(counts))]


def second_placement_shots(session: Session, T_world_second: Array) -> dict[str, Shot]:
    """The calibration object imaged again at each calibration pose, moved by ``T_world_second`` (4, 4)."""
    spheres = session.spheres
    moved = replace(spheres, centres_mm=spheres.centres_mm @ T_world_second[:3, :3].T + T_world_second[:3, 3])
    bodies = calibration_object_bodies(moved) + bed_bodies(session.T_world_bed)
    shots = {}
    for i, (name, _, _) in enumerate(NOMINAL_VIEWS):
        pose = session.calibration_poses[name]
        exposure = session.exposure(pose)
        shots[name] = Shot(
            render_image(bodies, exposure, session.settings.chain, stream(session.seed, STREAM, i)), pose, exposure
        )
    return shots


def with_second_placement(session: Session, case: RecordedCase, files: dict) -> tuple[RecordedCase, dict]:
    """A simulated case (``theatre.make_case``'s case and files) with a second calibration image per view."""
    T = session_second_placement(session)
    shots = second_placement_shots(session, T)
    files = dict(files)
    views = []
    for view in case.views:
        name = f"cal2_{view.name}.png"
        files[name] = shots[view.name].image
        views.append(replace(view, second_calibration_image=name))
    return replace(case, views=tuple(views)), files
