"""``bench calibrate``'s measure of the calibration where the needle goes: the map error against
the simulator's true map on a grid inside the calibration object's hull (issue 21.2)."""

from __future__ import annotations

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
