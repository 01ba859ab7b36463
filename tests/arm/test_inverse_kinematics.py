"""Inverse kinematics: FK(IK(x)) = x over random reachable targets, degenerate and unreachable cases."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.arm.description import load_arm
from planner3d.arm.inverse_kinematics import (
    analytic_ik,
    angle_between_deg,
    inverse_kinematics,
    within_limits,
)
from planner3d.arm.kinematics import forward_kinematics, frame_poses, gyro_centre, needle_direction
from planner3d.errors import PlannerError


@pytest.fixture(scope="module")
def arm():
    return load_arm()


def _random_elbow_up(arm, n, seed):
    """Random joint angles within the limits with θ3 <= 0 (elbow-up), and the targets they reach."""
    rng = np.random.default_rng(seed)
    lo, hi = arm.joint_limits_deg.T
    theta = rng.uniform(lo, np.minimum(hi, [hi[0], hi[1], 0.0, hi[3], hi[4]]), size=(n, 5))
    T = forward_kinematics(arm, theta)
    return theta, gyro_centre(T), needle_direction(T)


def test_fk_of_ik_recovers_thousands_of_targets(arm):
    theta, p, n = _random_elbow_up(arm, 5000, seed=5)
    sol = analytic_ik(arm, p, n)
    assert within_limits(arm, sol).all()
    T = forward_kinematics(arm, sol)
    assert np.abs(gyro_centre(T) - p).max() < 1e-9  # mm
    assert np.radians(angle_between_deg(needle_direction(T), n)).max() < 1e-9  # rad
    # elbow-up and |θ5| < 90° make the solution unique: the sampled angles come back
    np.testing.assert_allclose(sol, theta, atol=1e-7)


def test_record_api_agrees_with_vectorised(arm):
    theta, p, n = _random_elbow_up(arm, 40, seed=6)
    for t, pi, ni in zip(theta, p, n):
        s = inverse_kinematics(arm, pi, ni)
        assert s.reachable and s.reasons == ()
        assert s.position_error_mm < 1e-9 and s.direction_error_deg < 1e-7
        np.testing.assert_allclose(s.theta_deg, t, atol=1e-7)


def test_needle_parallel_to_base_x_is_not_degenerate(arm):
    # thesis 5.3 builds y_wrist = x_wrist × x_base, which fails here; the decoupled IK must not.
    rng = np.random.default_rng(7)
    solved = 0
    for p in rng.uniform([250, -150, -50], [380, 150, 150], size=(60, 3)):
        for sign in (1.0, -1.0):
            s = inverse_kinematics(arm, p, [sign, 0.0, 0.0])
            if s.reachable:
                solved += 1
                assert s.position_error_mm < 1e-9
                assert np.radians(angle_between_deg(s.needle_direction, [sign, 0, 0])) < 1e-9
    assert solved > 30


def test_too_far_and_too_close_name_the_reason_and_stay_in_limits(arm):
    far = inverse_kinematics(arm, [700.0, 50.0, 151.0], [0.0, 0.0, -1.0])
    assert not far.reachable and far.reasons[0].startswith("too far")
    # the closest reachable gyro-centre is on the reach sphere towards the target: 700 - 410 mm off
    assert far.position_error_mm == pytest.approx(np.hypot(700, 50) - 410.0, abs=1e-6)
    close = inverse_kinematics(arm, [60.0, 0.0, 151.0], [0.0, 0.0, -1.0])
    assert not close.reachable and close.reasons[0].startswith("too close")
    for s in (far, close):
        assert within_limits(arm, s.theta_deg)
        np.testing.assert_allclose(gyro_centre(forward_kinematics(arm, s.theta_deg)), s.gyro_centre_mm)


def test_orientation_beyond_theta5_gives_nearest_direction(arm):
    s = inverse_kinematics(arm, [330.0, 80.0, 60.0], [0.0, 0.0, 1.0])  # needle straight up
    assert not s.reachable
    assert any("theta5" in r and "[-50, 50]" in r for r in s.reasons)
    assert s.position_error_mm < 1e-9  # the gyro-centre is still reached
    assert abs(abs(s.theta_deg[4]) - 50.0) < 1e-6  # θ5 at its limit
    # oracle: no direction reachable at this gyro-centre is closer (dense scan of θ4, θ5)
    t4, t5 = np.meshgrid(np.linspace(-180, 180, 721), np.linspace(-50, 50, 201))
    grid = np.tile(s.theta_deg, (t4.size, 1))
    grid[:, 3], grid[:, 4] = t4.ravel(), t5.ravel()
    best = angle_between_deg(needle_direction(forward_kinematics(arm, grid)), [0, 0, 1]).min()
    assert s.direction_error_deg <= best + 1e-6


def test_joint_limit_closest_alternative_beats_brute_force(arm):
    rng = np.random.default_rng(8)
    lo, hi = arm.joint_limits_deg.T
    samples = gyro_centre(forward_kinematics(arm, rng.uniform(lo, hi, size=(200_000, 5))))
    for target in ([-250.0, 40.0, 120.0], [0.0, -300.0, -150.0], [150.0, 0.0, 560.0]):
        s = inverse_kinematics(arm, np.array(target), [0.0, 0.0, -1.0])
        assert not s.reachable and s.reasons
        assert within_limits(arm, s.theta_deg)
        assert s.position_error_mm <= np.linalg.norm(samples - target, axis=1).min() + 1e-6


def test_joint_limit_reason_names_the_joint(arm):
    s = inverse_kinematics(arm, [-250.0, 40.0, 120.0], [0.0, 0.0, -1.0])
    assert any(r.startswith("the gyro-centre needs theta") and "beyond its range" in r for r in s.reasons)


def test_bad_requests(arm):
    with pytest.raises(PlannerError, match="zero vector"):
        inverse_kinematics(arm, [300.0, 0.0, 100.0], [0.0, 0.0, 0.0])
    with pytest.raises(PlannerError, match=r"shape \(3,\)"):
        inverse_kinematics(arm, [300.0, 0.0], [0.0, 0.0, 1.0])


def test_thesis_wrist_formulas_lose_theta4s_quadrant(arm):
    """Thesis 5.3.1: θ4 = arctan(r21/r11), θ5 = arctan(−r31/√(1−r31²)) on R3_6 = R0_3ᵀ R0_6.

    The first column of its eq. 5.8, (c4 c5, s4 c5, −s5), is right (it is the x column of our
    R3_5), so θ5 agrees; but arctan of a ratio puts θ4 in (−90°, 90°): wrong by 180° whenever
    r11 < 0, which FK shows as a needle pointing elsewhere.
    """
    theta, p, n = _random_elbow_up(arm, 2000, seed=9)
    R0_3 = frame_poses(arm, np.c_[theta[:, :3], np.zeros((2000, 2))])[:, 3, :3, :3]
    r = np.einsum("nji,nj->ni", R0_3, -n)  # first column of R3_6: x_wrist in frame 3
    theta4 = np.degrees(np.arctan(r[:, 1] / r[:, 0]))
    theta5 = np.degrees(np.arctan(-r[:, 2] / np.sqrt(1 - r[:, 2] ** 2)))
    np.testing.assert_allclose(theta5, theta[:, 4], atol=1e-9)
    thesis = np.c_[theta[:, :3], theta4, theta5]
    miss = angle_between_deg(needle_direction(forward_kinematics(arm, thesis)), n)
    negative = r[:, 0] < 0
    assert negative.sum() > 500
    assert miss[~negative].max() < 1e-9
    assert miss[negative].min() > 180.0 - 2 * 50.0 - 1e-6  # θ4 off by 180° turns the needle by 180° − 2|θ5|
