"""The simulator's local intensifier distortion: size, smoothness, pose dependence, inverse, JSON."""

from __future__ import annotations

import numpy as np

from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_camera
from planner3d.simulate.field_distortion import draw_local_build
from planner3d.simulate.intensifier import IntensifierBuild, IntensifierField, field_for_pose

G = CArmGeometry()
GRID = np.stack(np.meshgrid(np.linspace(160, 1120, 49), np.linspace(30, 990, 49)), -1).reshape(-1, 2)
GRID = GRID[np.linalg.norm(GRID - G.image_centre_px, axis=1) < 480]


def _field(seed: int, orbital_deg: float) -> IntensifierField:
    _, R, _ = carm_camera(G, CArmPose(orbital_deg, 0.0))
    build = IntensifierBuild(
        earth_field_ut=(11.0, 0.0, 23.6),
        s_per_ut_rad=5e-4,
        deflection_per_ut_px=0.15,
        local=draw_local_build(np.random.default_rng(seed)),
    )
    return field_for_pose(build, G.image_centre_px, G.focal_px, G.pixel_mm, R)


def test_local_residual_is_a_few_tenths_of_a_pixel_and_smooth() -> None:
    rms = []
    for seed in range(8):
        d = _field(seed, 0.0).local.displacement(GRID)
        rms.append(np.sqrt(np.mean(np.sum(d**2, axis=1))))
        # smooth: neighbours 20 px apart differ by far less than the field itself
        step = np.linalg.norm(_field(seed, 0.0).local.displacement(GRID + [20.0, 0.0]) - d, axis=1)
        assert np.sqrt(np.mean(step**2)) < 0.3 * rms[-1]
    assert 0.2 < np.median(rms) < 0.5


def test_local_residual_follows_the_orientation_and_inverse_and_json_hold() -> None:
    a, b, a_moved = _field(3, 0.0), _field(3, 20.0), _field(3, 0.3)
    change = lambda f, g: np.sqrt(
        np.mean(np.sum((f.local.displacement(GRID) - g.local.displacement(GRID)) ** 2, axis=1))
    )
    assert change(a, b) > 3 * change(a, a_moved) > 0  # the two poses differ more than a re-positioned pose
    raw = a.distort(GRID)
    np.testing.assert_allclose(a.distort(a.undistort(raw)), raw, atol=1e-8)
    assert IntensifierField.from_json(a.to_json()) == a
