"""``bench calibrate``'s measure of the calibration where the needle goes: the map error against
the simulator's true map on a grid inside the calibration object's hull (issue 21.2)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial import ConvexHull

from planner3d.bench.accuracy import TrueField
from planner3d.bench.calibrate import hull_grid, map_error_px
from planner3d.geometry.calibration import ViewCalibration, calibrate_view
from planner3d.geometry.camera import normalise_projection
from planner3d.simulate.families import family_settings
from planner3d.simulate.theatre import blob_centres_raw, draw_session


def test_hull_grid_fills_the_hull_and_only_it(object_points) -> None:
    grid = hull_grid(object_points, 10.0)
    hull = ConvexHull(object_points)
    inside = np.all(grid @ hull.equations[:, :3].T + hull.equations[:, 3] <= 1e-9, axis=1)
    assert inside.all() and len(grid) > 200
    assert np.ptp(grid, axis=0).min() > 100.0  # it spans the object's three levels and its width


def test_map_error_is_zero_for_the_truth_and_shows_the_local_field() -> None:
    """The true P and field measure 0 px; a view calibrated on the true blob centres of a session
    with a long-range local field measures more with the parametric model alone than with the
    local spline, and the spline's error stays under the field's own size."""
    session = draw_session(3, family_settings("local-long"))
    pose = session.calibration_poses["0deg"]
    exposure = session.exposure(pose)
    grid = hull_grid(session.spheres.centres_mm)
    exact = ViewCalibration(normalise_projection(exposure.P), TrueField(exposure.field), np.zeros((1, 2)), "truth")
    assert map_error_px(exact, exposure.P, exposure.field, grid).max() < 1e-6
    centres = blob_centres_raw(exposure, session.spheres.centres_mm, session.spheres.diameters_mm)
    rms = {}
    for local in (False, True):
        view = calibrate_view(
            session.spheres.centres_mm, centres, exposure.field_centre_px, radius_px=500.0, local_residual=local
        )
        rms[local] = float(np.sqrt(np.mean(map_error_px(view, exposure.P, exposure.field, grid) ** 2)))
    local_rms = float(np.sqrt(np.mean(np.sum(exposure.field.local.displacement(centres) ** 2, axis=1))))
    assert rms[True] < 0.8 * rms[False]
    assert rms[True] < 0.5 * local_rms


def test_the_sampling_floor_is_nil_where_sampled_and_the_field_between_sparse_samples() -> None:
    """The Gaussian-process floor from exact samples: 0 at the samples themselves, the field's own
    size far from every sample, and in between on a session's spheres it lies under the field and
    over 0; the share above Nyquist is 0 for modes slower than pi / spacing and 1 for faster ones."""
    from planner3d.bench.calibrate import energy_above_nyquist, sampling_floor_px
    from planner3d.simulate.field_distortion import draw_local_build

    build = draw_local_build(np.random.default_rng(2), correlation_px=50.0, modes=64)
    local = build.for_field((640.0, 512.0), np.zeros(3))
    rng = np.random.default_rng(3)
    samples = rng.uniform(200.0, 1000.0, (40, 2))
    far = rng.uniform(3000.0, 4000.0, (400, 2))  # many correlation lengths from every sample
    np.testing.assert_allclose(sampling_floor_px(local, 50.0, samples, samples), 0.0, atol=1e-4)
    size = np.sqrt(np.mean(np.sum(local.displacement(far) ** 2, axis=1)))
    np.testing.assert_allclose(np.sqrt(np.mean(sampling_floor_px(local, 50.0, samples, far) ** 2)), size, rtol=1e-6)
    between = rng.uniform(300.0, 900.0, (400, 2))
    floor = np.sqrt(np.mean(sampling_floor_px(local, 50.0, samples, between) ** 2))
    assert 0.2 * size < floor < 1.2 * size
    grid = np.stack(np.meshgrid(np.arange(0.0, 500.0, 100.0), np.arange(0.0, 500.0, 100.0)), -1).reshape(-1, 2)
    slow = replace(local, wavevectors_rad_per_px=tuple((0.5 * np.pi / 100.0, 0.0) for _ in local.phases_rad))
    fast = replace(local, wavevectors_rad_per_px=tuple((0.0, 1.5 * np.pi / 100.0) for _ in local.phases_rad))
    assert energy_above_nyquist(slow, grid) == 0.0 and energy_above_nyquist(fast, grid) == 1.0
