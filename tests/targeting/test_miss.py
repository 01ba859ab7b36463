"""Needle line and miss distance against hand-made geometry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics, frame_poses
from planner3d.errors import PlannerError
from planner3d.targeting.miss import (
    NeedleLine,
    miss_distance,
    needle_line_from_wrist,
    plane_crossing_offset,
    set_needle_line,
)


def test_miss_of_points_off_a_vertical_needle():
    line = NeedleLine(np.array([10.0, 20.0, 100.0]), np.array([0.0, 0.0, -1.0]))
    points = np.array([[10.0, 20.0, 0.0], [13.0, 24.0, 50.0], [10.0, 18.5, 300.0]])
    np.testing.assert_allclose(miss_distance(line, points), [0.0, 5.0, 1.5], atol=1e-12)
    assert miss_distance(line, [11.0, 20.0, -40.0]) == pytest.approx(1.0)


def test_washer_crossing_of_an_oblique_needle():
    # 45 degrees down in x-z: crossing z = 0 at x = 100, the washer centre 3 mm off in y
    line = NeedleLine(np.array([0.0, 0.0, 100.0]), np.array([1.0, 0.0, -1.0]) / np.sqrt(2))
    assert plane_crossing_offset(line, [100.0, 3.0, 0.0], [0.0, 0.0, 1.0]) == pytest.approx(3.0)
    # 2 mm in x along the plane is 2 mm in-plane, but only sqrt(2) mm perpendicular to the line
    assert plane_crossing_offset(line, [102.0, 0.0, 0.0], [0.0, 0.0, 2.0]) == pytest.approx(2.0)
    assert miss_distance(line, [102.0, 0.0, 0.0]) == pytest.approx(np.sqrt(2.0))
    assert plane_crossing_offset(line, [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]) == float("inf")


@settings(max_examples=50, deadline=None)
@given(st.floats(-80, 80), st.floats(-80, 80), st.floats(0.1, 200), st.floats(0, 2 * np.pi))
def test_a_point_built_at_a_known_offset_misses_by_it(along, t2, offset, phi):
    rng = np.random.default_rng(int(offset * 1000))
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(d, u)
    origin = np.array([t2, -t2, 30.0])
    point = origin + along * d + offset * (np.cos(phi) * u + np.sin(phi) * w)
    assert miss_distance(NeedleLine(origin, d), point) == pytest.approx(offset, rel=1e-9, abs=1e-9)


def test_set_needle_line_is_minus_x_of_the_wrist_through_the_gyro_centre():
    arm = load_arm()
    theta = np.array([20.0, 35.0, -70.0, 10.0, -15.0])
    T_world_base = np.eye(4)
    T_world_base[:3, 3] = [-280.0, 15.0, -170.0]
    line = set_needle_line(arm, T_world_base, theta)
    gyro_base = frame_poses(arm, theta)[5, :3, 3]
    np.testing.assert_allclose(line.origin_mm, gyro_base + T_world_base[:3, 3], atol=1e-9)
    np.testing.assert_allclose(line.direction, -forward_kinematics(arm, theta)[:3, 0], atol=1e-12)
    # a point 50 mm down the needle is on the line; the gyro-centre shifted sideways is not
    assert miss_distance(line, line.origin_mm + 50.0 * line.direction) < 1e-9
    side = np.cross(line.direction, [0.0, 0.0, 1.0])
    assert miss_distance(line, line.origin_mm + 2.0 * side / np.linalg.norm(side)) == pytest.approx(2.0)


def test_bad_inputs_are_refused():
    with pytest.raises(PlannerError, match=r"\(4, 4\)"):
        needle_line_from_wrist(np.eye(3))
    with pytest.raises(PlannerError, match=r"\(N, 3\)"):
        miss_distance(NeedleLine(np.zeros(3), np.array([1.0, 0.0, 0.0])), np.zeros((4, 2)))
