"""The simulator's C-arm and distortion against the hardware README and an independent projector (OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from planner3d.geometry.camera import decompose_projection, project
from planner3d.geometry.carm import CArmGeometry, CArmPose, beam_direction, carm_camera, carm_projection
from planner3d.simulate.intensifier import IntensifierBuild, IntensifierField, field_for_pose

GEOMETRY = CArmGeometry()


def test_nominal_zero_pose_matches_readme() -> None:
    K, R, C = decompose_projection(carm_projection(GEOMETRY, CArmPose(0.0, 0.0)))
    np.testing.assert_allclose(C, [0.0, 0.0, -745.0], atol=1e-9)  # source near z = -745
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)  # image x along +x, image y along +y, beam +z
    assert K[0, 0] == pytest.approx(1000.0 / 0.305)
    detector_centre = C + GEOMETRY.sid_mm * R[2]
    assert detector_centre[2] == pytest.approx(255.0)


def test_twenty_degree_pose_matches_readme() -> None:
    pose = CArmPose(20.0, 40.0)
    d = beam_direction(GEOMETRY, pose)
    np.testing.assert_allclose(d, [-np.sin(np.radians(20)), 0.0, np.cos(np.radians(20))], atol=1e-12)
    _, _, C = decompose_projection(carm_projection(GEOMETRY, pose))
    iso = np.array(GEOMETRY.isocentre_bed_mm)
    # the whole C turned about the axis 110 mm below the isocentre, then shifted 40 mm along +x
    pivot = iso - [0.0, 0.0, 110.0]
    expected = pivot + 500.0 * np.array([np.sin(np.radians(20)), 0.0, -np.cos(np.radians(20))]) + [40.0, 0.0, 0.0]
    np.testing.assert_allclose(C, expected, atol=1e-9)
    detector = C + GEOMETRY.sid_mm * d
    assert detector[0] < 0  # the image intensifier moves towards -x
    # the isocentre images within a few tens of pixels of the image centre (the 40 mm shift brings it back)
    x = project(carm_projection(GEOMETRY, pose), iso[None])[0]
    assert np.linalg.norm(x - GEOMETRY.image_centre_px) < 60


def test_projection_agrees_with_opencv() -> None:
    pose = CArmPose(
        21.3, 37.0, angulation_deg=0.4, shift_mm=(2.0, -1.0, 3.0), roll_deg=0.7, principal_offset_px=(3.0, -2.0)
    )
    K, R_cam_bed, C = carm_camera(GEOMETRY, pose)
    rvec, _ = cv2.Rodrigues(R_cam_bed)
    X = np.random.default_rng(1).uniform([-80, -80, -170], [80, 80, 10], (50, 3))
    expected, _ = cv2.projectPoints(X, rvec, -R_cam_bed @ C, K, None)
    np.testing.assert_allclose(project(carm_projection(GEOMETRY, pose), X), expected[:, 0], atol=1e-8)


def _field(orbital_deg: float) -> IntensifierField:
    _, R, _ = carm_camera(GEOMETRY, CArmPose(orbital_deg, 0.0))
    build = IntensifierBuild(earth_field_ut=(8.0, 8.0, 23.6), s_per_ut_rad=5e-4, deflection_per_ut_px=0.15)
    return field_for_pose(build, GEOMETRY.image_centre_px, GEOMETRY.focal_px, GEOMETRY.pixel_mm, R)


def test_distortion_size_and_pose_dependence() -> None:
    angles = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    for orbital in (0.0, 20.0):
        field = _field(orbital)
        edge = np.asarray(field.centre_px) + 480.0 * np.c_[np.cos(angles), np.sin(angles)]
        shift = np.linalg.norm(field.distort(edge) - edge, axis=1)
        assert 15.0 < shift.mean() < 30.0 and shift.max() < 35.0  # "up to about 24 px at the edge"
        centre = np.asarray(field.centre_px) + [[10.0, -5.0]]
        assert np.linalg.norm(field.distort(centre) - centre) < 0.05  # next to nothing at the centre
        radial = np.einsum("ij,ij->i", field.distort(edge) - edge, edge - field.centre_px) / 480.0
        assert np.all(radial > 0)  # pincushion: points move outwards
    grid = np.stack(np.meshgrid(np.linspace(150, 1130, 9), np.linspace(50, 970, 9)), -1).reshape(-1, 2)
    difference = np.linalg.norm(_field(0.0).distort(grid) - _field(20.0).distort(grid), axis=1)
    assert difference.max() > 1.0  # the two poses are distorted differently


def test_distortion_inverse_and_json_round_trip() -> None:
    field = _field(20.0)
    raw = np.random.default_rng(2).uniform([140, 12], [1140, 1012], (500, 2))
    np.testing.assert_allclose(field.distort(field.undistort(raw)), raw, atol=1e-8)
    assert IntensifierField.from_json(field.to_json()) == field


def test_true_field_is_not_the_planners_model() -> None:
    """Fitting the planner's richest model (6th-order radial, S-curve, decentring) leaves a residue:
    the truth is deliberately outside its family, yet close enough to be corrected to a fraction of a pixel."""
    from scipy.optimize import least_squares

    from planner3d.geometry.distortion import IntensifierDistortion

    field = _field(20.0)
    c = np.asarray(field.centre_px)
    angles = np.linspace(0, 2 * np.pi, 48, endpoint=False)
    radii = np.linspace(10, 480, 30)
    ideal = c + (radii[:, None, None] * np.stack([np.cos(angles), np.sin(angles)], -1)[None]).reshape(-1, 2)
    raw = field.distort(ideal)
    model = IntensifierDistortion(centre_px=tuple(G_CENTRE))
    start = np.r_[c, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    fit = least_squares(lambda p: (model.to_raw_with(p, ideal) - raw).ravel(), start, method="lm")
    residual = np.linalg.norm((model.to_raw_with(fit.x, ideal) - raw), axis=1)
    assert residual.max() > 0.05  # not identical
    assert residual.max() < 1.5 and np.median(residual) < 0.3  # but a good model gets close


G_CENTRE = GEOMETRY.image_centre_px
