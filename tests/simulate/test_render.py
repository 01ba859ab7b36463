"""Rendering against analytic geometry: sphere and washer images where the cone-beam conics put them."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.geometry.camera import project
from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_camera, carm_projection
from planner3d.simulate.conics import (
    circle_conic,
    ellipse_of_conic,
    raw_blob_centroid,
    sphere_conic,
    sphere_image_centre,
)
from planner3d.simulate.intensifier import IntensifierBuild, IntensifierField, field_for_pose
from planner3d.simulate.raycast import ring, sphere
from planner3d.simulate.render import Exposure, coverage, line_integrals

G = CArmGeometry()
NO_DISTORTION = IntensifierField(tuple(G.image_centre_px), G.focal_px, 1e12, 0.0, 300.0, (0.0, 0.0))


def _exposure(pose: CArmPose, distorted: bool) -> Exposure:
    P = carm_projection(G, pose)
    if distorted:
        _, R, _ = carm_camera(G, pose)
        build = IntensifierBuild(earth_field_ut=(8.0, 8.0, 23.6), s_per_ut_rad=5e-4, deflection_per_ut_px=0.15)
        field = field_for_pose(build, G.image_centre_px, G.focal_px, G.pixel_mm, R)
    else:
        field = NO_DISTORTION
    return Exposure(P, field, G.width_px, G.height_px, tuple(G.image_centre_px), 500.0)


def _moments(weights: np.ndarray, box) -> tuple[np.ndarray, np.ndarray]:
    x0, y0, x1, y1 = box
    yy, xx = np.mgrid[y0:y1, x0:x1]
    total = weights.sum()
    mean = np.array([(weights * xx).sum(), (weights * yy).sum()]) / total
    dx, dy = xx - mean[0], yy - mean[1]
    cov = (
        np.array(
            [
                [(weights * dx * dx).sum(), (weights * dx * dy).sum()],
                [(weights * dx * dy).sum(), (weights * dy * dy).sum()],
            ]
        )
        / total
    )
    return mean, cov


CORNERS = [(60.0, 60.0, -160.0), (-70.0, -60.0, 0.0), (0.0, 0.0, -80.0), (70.0, -20.0, -160.0)]


@pytest.mark.parametrize("distorted", [False, True], ids=["ideal", "distorted"])
@pytest.mark.parametrize("centre", CORNERS)
def test_sphere_silhouette_is_centred_on_the_analytic_conic(centre, distorted: bool) -> None:
    e = _exposure(CArmPose(20.0, 40.0, roll_deg=0.7), distorted)
    ball = sphere("ball", centre, 5.0, 0.45)
    cov, box = coverage(ball, e, supersample=8)
    measured, _ = _moments(cov, box)
    expected = raw_blob_centroid(e.P, e.field.distort, centre, 2.5)
    np.testing.assert_allclose(measured, expected, atol=0.01)
    if not distorted:  # without distortion the silhouette's centroid is the ellipse centre itself
        np.testing.assert_allclose(expected, sphere_image_centre(e.P, centre, 2.5), atol=1e-6)


def test_attenuation_weighted_centroid_is_sub_pixel(centre=(60.0, 60.0, -160.0)) -> None:
    e = _exposure(CArmPose(20.0, 40.0, roll_deg=0.7), distorted=True)
    ball = sphere("ball", centre, 5.0, 0.45)
    box = e.pixel_box(ball)
    x0, y0, x1, y1 = box
    attenuation = -line_integrals([ball], e)[y0:y1, x0:x1]
    measured, _ = _moments(attenuation, box)
    assert np.linalg.norm(measured - raw_blob_centroid(e.P, e.field.distort, centre, 2.5)) < 0.05
    assert np.linalg.norm(measured - e.field.distort(project(e.P, [centre])[0])) < 0.1


def test_imaged_radius_matches_the_magnification() -> None:
    """A 5 mm ball on the axis, 55 mm above the isocentre: radius f R / sqrt(|s|^2 - R^2), about 12-13 px."""
    e = _exposure(CArmPose(0.0, 0.0), distorted=False)
    centre = np.array([0.0, 0.0, -80.0])
    ball = sphere("ball", centre, 5.0, 0.45)
    cov, _ = coverage(ball, e, supersample=8)
    radius = np.sqrt(cov.sum() / np.pi)
    distance = np.linalg.norm(centre - e.source())
    expected = G.focal_px * 2.5 / np.sqrt(distance**2 - 2.5**2)
    assert radius == pytest.approx(expected, abs=0.01)
    assert 12.0 < radius < 13.5
    _, axes, _ = ellipse_of_conic(sphere_conic(e.P, centre, 2.5))
    np.testing.assert_allclose(axes, expected, rtol=1e-9)


@pytest.mark.parametrize("diameter_mm", [16.0, 8.0])
def test_oblique_disc_images_as_the_projected_circle(diameter_mm: float) -> None:
    """A horizontal washer seen at 20°: its outline and hole are the conics of their circles."""
    e = _exposure(CArmPose(20.0, 40.0), distorted=False)
    centre = np.array([5.0, -3.0, -75.0])
    disc = ring("disc", centre, [0, 0, 1], 0.0, diameter_mm, 0.02, 0.45, fine=True)
    cov, box = coverage(disc, e, supersample=8)
    mean, second = _moments(cov, box)
    c, axes, _ = ellipse_of_conic(circle_conic(e.P, centre, [0, 0, 1], diameter_mm / 2))
    # a uniform ellipse has second moments a^2/4 and b^2/4 along its axes
    np.testing.assert_allclose(2 * np.sqrt(np.linalg.eigvalsh(second))[::-1], axes, atol=0.02)
    np.testing.assert_allclose(mean, c, atol=0.02)
    ratio = axes[1] / axes[0]
    assert 0.9 < ratio < 0.96  # foreshortened by about cos 20°


def test_rendered_blob_supersampling_converges() -> None:
    """Edge supersampling: 4x4 and 8x8 sub-rays give the same pixel attenuation to a few thousandths."""
    e = _exposure(CArmPose(0.0, 0.0), distorted=True)
    ball = sphere("ball", (40.0, -30.0, -160.0), 5.0, 0.45)
    x0, y0, x1, y1 = e.pixel_box(ball)
    a4 = line_integrals([ball], e, supersample=4)[y0:y1, x0:x1]
    a8 = line_integrals([ball], e, supersample=8)[y0:y1, x0:x1]
    assert np.abs(np.exp(a4) - np.exp(a8)).max() < 0.02
    assert np.abs(a4.sum() - a8.sum()) / abs(a8.sum()) < 1e-3
