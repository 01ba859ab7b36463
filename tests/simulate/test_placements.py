"""The simulator's second placement of the calibration object: a turn on the bed and a slide along it."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from planner3d.simulate.families import family_settings
from planner3d.simulate.placements import SLIDE_MM, TURN_DEG, second_placement
from planner3d.simulate.theatre import draw_session


def test_the_object_turns_about_the_beds_normal_and_slides_along_the_bed() -> None:
    session = draw_session(3, family_settings("today"))
    C, bed = session.spheres.centres_mm, np.asarray(session.T_world_bed)
    T = second_placement(C, bed)
    moved = C @ T[:3, :3].T + T[:3, 3]
    normal = bed[:3, 2]
    np.testing.assert_allclose(moved @ normal, C @ normal, atol=1e-9)  # every sphere keeps its height
    turn = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    np.testing.assert_allclose(turn, np.radians(TURN_DEG) * normal, atol=1e-12)
    slide = moved.mean(axis=0) - C.mean(axis=0)
    np.testing.assert_allclose([slide @ bed[:3, 0], slide @ bed[:3, 1]], SLIDE_MM, atol=1e-9)
