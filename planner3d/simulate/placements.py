"""A second placement of the calibration object on the bed (issue 21.3): the truth of the move.

The C-arm stays at each calibration pose; the object is turned on the bed about the bed's normal
through its middle and slid along the bed. The move is the truth a two-placement calibration
(``geometry.placements``) must recover.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from planner3d.io.case import RecordedCase
from planner3d.simulate.render import render_image
from planner3d.simulate.scene import bed_bodies, calibration_object_bodies
from planner3d.simulate.theatre import NOMINAL_VIEWS, Session, Shot, stream

Array = npt.NDArray[np.float64]

#: The simulator's second placement: a turn about the bed's normal, degrees, and a slide in the
#: bed's plane (along its x and y), mm: the object stays inside the viewing circle, and the turn
#: stays within what the sphere correspondence searches (a few degrees).
TURN_DEG = 2.0
SLIDE_MM = (25.0, 15.0)
#: The random stream of the second placement's images (``theatre.stream``'s first key).
STREAM = 11


def second_placement(
    centres_mm: npt.ArrayLike,
    T_world_bed: npt.ArrayLike,
    turn_deg: float = TURN_DEG,
    slide_mm: tuple[float, float] = SLIDE_MM,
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
    T = second_placement(session.spheres.centres_mm, session.T_world_bed)
    shots = second_placement_shots(session, T)
    files = dict(files)
    views = []
    for view in case.views:
        name = f"cal2_{view.name}.png"
        files[name] = shots[view.name].image
        views.append(replace(view, second_calibration_image=name))
    return replace(case, views=tuple(views)), files
