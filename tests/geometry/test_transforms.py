"""geometry.transforms against pytransform3d (an independent implementation) and OpenCV's Rodrigues.

The rigid fit's own accuracy tests (noise-free recovery, agreement with scipy's align_vectors,
no reflection, bad input) are in tests/targeting/test_registration.py, where registration uses it.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from pytransform3d import rotations as pr
from pytransform3d import transformations as pt

from planner3d.errors import DegenerateConfigurationError
from planner3d.geometry.transforms import (
    compose,
    euler_from_matrix,
    invert_rigid,
    matrix_from_axis_angle,
    matrix_from_euler,
    matrix_from_rotvec,
    matrix_from_wxyz,
    rotation_x,
    rotation_y,
    rotation_z,
    rotvec_from_matrix,
    transform_from,
    transform_points,
    wxyz_from_matrix,
)


def _random_transforms(seed: int, n: int = 20):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield pt.random_transform(rng), rng


def test_transform_from_invert_and_apply_match_pytransform3d():
    for T, rng in _random_transforms(1):
        np.testing.assert_allclose(
            transform_from(T[:3, :3], T[:3, 3]), pt.transform_from(T[:3, :3], T[:3, 3]), atol=1e-12
        )
        np.testing.assert_allclose(invert_rigid(T), pt.invert_transform(T), atol=1e-12)
        P = rng.uniform(-200, 200, size=(7, 3))
        expected = pt.transform(T, pt.vectors_to_points(P))[:, :3]
        np.testing.assert_allclose(transform_points(T, P), expected, atol=1e-9)
        np.testing.assert_allclose(transform_points(T, P[0]), expected[0], atol=1e-9)  # one point (3,)


def test_compose_chains_left_to_right_like_pytransform3d_concat():
    gen = _random_transforms(2, 10)
    for (T_a_b, _), (T_b_c, _) in zip(gen, gen):
        # pytransform3d's concat(A2B, B2C) = B2C · A2B: the transform applied first comes first
        np.testing.assert_allclose(compose(T_a_b, T_b_c), pt.concat(T_b_c, T_a_b), atol=1e-12)
        np.testing.assert_allclose(compose(T_a_b, invert_rigid(T_a_b)), np.eye(4), atol=1e-12)
    np.testing.assert_array_equal(compose(), np.eye(4))


def test_elementary_rotations_match_pytransform3d():
    for angle in (-170.0, -17.0, 0.0, 1e-100, 33.0, 90.0, 180.0):
        a = np.radians(angle)
        np.testing.assert_allclose(rotation_x(angle), pr.active_matrix_from_angle(0, a), atol=1e-15)
        np.testing.assert_allclose(rotation_y(angle), pr.active_matrix_from_angle(1, a), atol=1e-15)
        np.testing.assert_allclose(rotation_z(angle), pr.active_matrix_from_angle(2, a), atol=1e-15)


def test_rotation_vector_round_trip_matches_opencv_rodrigues_and_pytransform3d():
    rng = np.random.default_rng(3)
    for _ in range(50):
        v = rng.normal(size=3) * rng.uniform(0, 3)
        R = matrix_from_rotvec(v)
        np.testing.assert_allclose(R, cv2.Rodrigues(v)[0], atol=1e-12)
        np.testing.assert_allclose(R, pr.matrix_from_compact_axis_angle(v), atol=1e-12)
        np.testing.assert_allclose(rotvec_from_matrix(R), cv2.Rodrigues(R)[0][:, 0], atol=1e-9)
    np.testing.assert_array_equal(matrix_from_rotvec(np.zeros(3)), np.eye(3))


def test_axis_angle_normalises_the_axis_and_refuses_a_zero_axis():
    axis = np.array([1.0, -2.0, 0.5])
    expected = pr.matrix_from_axis_angle(np.r_[axis / np.linalg.norm(axis), 0.7])
    np.testing.assert_allclose(matrix_from_axis_angle(3.0 * axis, 0.7), expected, atol=1e-12)
    with pytest.raises(DegenerateConfigurationError, match="zero length"):
        matrix_from_axis_angle([0.0, 0.0, 0.0], 1.0)


def test_euler_sequences_used_here_match_pytransform3d():
    rng = np.random.default_rng(4)
    for _ in range(20):
        rpy = rng.uniform(-1.5, 1.5, 3)
        # URDF rpy: extrinsic x, y, z (R = Rz(yaw) Ry(pitch) Rx(roll))
        R = matrix_from_euler("xyz", rpy)
        np.testing.assert_allclose(R, pr.matrix_from_euler(rpy, 0, 1, 2, extrinsic=True), atol=1e-12)
        np.testing.assert_allclose(
            R,
            rotation_z(np.degrees(rpy[2])) @ rotation_y(np.degrees(rpy[1])) @ rotation_x(np.degrees(rpy[0])),
            atol=1e-12,
        )
        np.testing.assert_allclose(euler_from_matrix(R, "xyz"), rpy, atol=1e-9)
        # the calibration object's tilt: extrinsic x then y, degrees
        tilt = np.degrees(rpy[:2])
        np.testing.assert_allclose(
            matrix_from_euler("xy", tilt, degrees=True), rotation_y(tilt[1]) @ rotation_x(tilt[0]), atol=1e-12
        )


def test_quaternion_is_in_viser_order_wxyz_with_w_non_negative():
    for T, _ in _random_transforms(5, 50):
        R = T[:3, :3]
        q = wxyz_from_matrix(R)
        assert q[0] >= 0
        expected = pr.quaternion_from_matrix(R)  # pytransform3d's order is (w, x, y, z) too
        np.testing.assert_allclose(q, expected * np.sign(expected[0]), atol=1e-12)
        np.testing.assert_allclose(matrix_from_wxyz(q), R, atol=1e-12)
    np.testing.assert_allclose(wxyz_from_matrix(rotation_z(90.0)), [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)], atol=1e-15)


def test_frame_naming_convention_T_a_b_maps_b_coordinates_to_a():
    """A convention test: the origin of frame b, seen from a, is T_a_b's translation column; the
    inverse maps it back; the swapped order (compose(T_b_c, T_a_b)) does not give T_a_c."""
    T_a_b = transform_from(rotation_z(90.0), [10.0, 0.0, 0.0])
    T_b_c = transform_from(np.eye(3), [0.0, 5.0, 0.0])
    np.testing.assert_allclose(transform_points(T_a_b, np.zeros(3)), [10.0, 0.0, 0.0], atol=1e-12)
    # the origin of c is 5 mm along b's y, which is a's -x: at (10 - 5, 0, 0) in a
    np.testing.assert_allclose(transform_points(compose(T_a_b, T_b_c), np.zeros(3)), [5.0, 0.0, 0.0], atol=1e-12)
    assert not np.allclose(transform_points(compose(T_b_c, T_a_b), np.zeros(3)), [5.0, 0.0, 0.0])
    np.testing.assert_allclose(transform_points(invert_rigid(T_a_b), [10.0, 0.0, 0.0]), np.zeros(3), atol=1e-12)


def test_invert_rigid_works_on_stacks_as_on_one():
    rng = np.random.default_rng(3)
    from planner3d.geometry.transforms import invert_rigid, matrix_from_rotvec, transform_from

    stack = np.array(
        [transform_from(matrix_from_rotvec(rng.normal(size=3)), rng.normal(size=3) * 100) for _ in range(6)]
    ).reshape(2, 3, 4, 4)
    inverse = invert_rigid(stack)
    assert inverse.shape == (2, 3, 4, 4)
    np.testing.assert_allclose(inverse, np.linalg.inv(stack), atol=1e-12)
    np.testing.assert_allclose(invert_rigid(stack[1, 2]), np.linalg.inv(stack[1, 2]), atol=1e-12)
