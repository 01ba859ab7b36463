"""The simulator's second placement of the calibration object: a slide along the bed of about half
the spheres' imaged spacing, a hand's turn, and the object still inside the field of both views."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from planner3d.simulate.families import family_settings
from planner3d.simulate.placements import SLIDE_MM, SLIDES_MM, TURN_DEG, second_placement, session_second_placement
from planner3d.simulate.theatre import SPHERE_MARGIN_PX, draw_session


def test_the_object_turns_about_the_beds_normal_and_slides_along_the_bed() -> None:
    session = draw_session(3, family_settings("today"))
    C, bed = session.spheres.centres_mm, np.asarray(session.T_world_bed)
    T = second_placement(C, bed, slide_mm=SLIDES_MM[2])
    moved = C @ T[:3, :3].T + T[:3, 3]
    normal = bed[:3, 2]
    np.testing.assert_allclose(moved @ normal, C @ normal, atol=1e-9)  # every sphere keeps its height
    turn = Rotation.from_matrix(T[:3, :3]).as_rotvec()
    np.testing.assert_allclose(turn, np.radians(TURN_DEG) * normal, atol=1e-12)
    slide = moved.mean(axis=0) - C.mean(axis=0)
    np.testing.assert_allclose([slide @ bed[:3, 0], slide @ bed[:3, 1]], (0.0, SLIDE_MM), atol=1e-9)


def test_the_second_placements_spheres_image_between_the_firsts_and_inside_the_field() -> None:
    """Both views of two sessions (one recentred near the field's edge is among the drawn): every
    sphere of the moved object images inside the field with the detector's margin, and its nearest
    first-placement sphere is a third to two thirds of the first's own nearest-neighbour spacing."""
    for seed in (7000, 7001):
        session = draw_session(seed, family_settings("worst"))
        T = session_second_placement(session)
        C = session.spheres.centres_mm
        for pose in session.calibration_poses.values():
            e = session.exposure(pose)
            x1, x2 = e.raw_of_world(C), e.raw_of_world(C @ T[:3, :3].T + T[:3, 3])
            r2 = np.linalg.norm(x2 - np.asarray(e.field_centre_px), axis=1)
            assert np.all(r2 < e.field_radius_px - SPHERE_MARGIN_PX), (seed, r2.max())
            spacing = np.median(cKDTree(x1).query(x1, k=2)[0][:, 1])
            between = np.median(cKDTree(x1).query(x2)[0])
            assert spacing / 3 < between < 2 * spacing / 3, (seed, spacing, between)
