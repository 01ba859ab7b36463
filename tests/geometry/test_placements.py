"""One view calibrated from two placements of the calibration object, against the simulator's truth:
the second placement's pose as it was moved, and the map inside the calibrated volume against the
true map (``bench.calibrate.map_error_px``), one placement against two on the same sessions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner3d.bench.calibrate import hull_grid, map_error_px
from planner3d.errors import PlannerError
from planner3d.geometry.calibration import calibrate_view
from planner3d.geometry.placements import calibrate_view_two_placements
from planner3d.simulate.families import family_settings
from planner3d.simulate.theatre import blob_centres_raw, draw_session

#: The object turned 30 degrees on the bed about its vertical axis and slid 15 mm, 10 mm.
TURN_DEG, SLIDE_MM = 30.0, np.array([15.0, 10.0, 0.0])
#: Detection noise of a sphere centre, px.
NOISE_PX = 0.05


def placements(seed: int, view: str):
    """A session's exposure, the object's spheres at both placements (those inside the viewing
    circle, as a detector would find them) with noisy raw centres, and the true pose."""
    session = draw_session(seed, family_settings("local-mid"))
    exposure = session.exposure(session.calibration_poses[view])
    C, d = session.spheres.centres_mm, session.spheres.diameters_mm
    middle = C.mean(axis=0)
    R = Rotation.from_euler("z", TURN_DEG, degrees=True).as_matrix()
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, middle + SLIDE_MM - R @ middle
    rng = np.random.default_rng(seed)
    shots = []
    for X_world in (C, C @ R.T + T[:3, 3]):
        x = blob_centres_raw(exposure, X_world, d) + rng.normal(0.0, NOISE_PX, (len(C), 2))
        seen = np.linalg.norm(x - exposure.field_centre_px, axis=1) < 0.95 * 500.0
        shots.append((C[seen], x[seen]))
    return exposure, shots, T


def test_two_placements_find_the_move_and_map_the_volume_better() -> None:
    """Three sessions of the local-field family, both views: the pose within 0.3 mm and 0.1 deg;
    the map error pooled clearly lower with two placements, and no view much worse."""
    errors = {1: [], 2: []}
    for seed in (3, 4, 5):
        for view in ("0deg", "20deg"):
            exposure, ((X1, x1), (X2, x2)), T_true = placements(seed, view)
            grid = hull_grid(X1)
            one = calibrate_view(X1, x1, exposure.field_centre_px, radius_px=500.0)
            two = calibrate_view_two_placements(X1, x1, X2, x2, exposure.field_centre_px, radius_px=500.0)
            T = two.T_world_second
            assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.3
            assert np.degrees(Rotation.from_matrix(T[:3, :3] @ T_true[:3, :3].T).magnitude()) < 0.1
            assert two.counts == (len(X1), len(X2)) and len(two.view.held_out_residuals_px) == len(X1) + len(X2)
            errors[1].append(map_error_px(one, exposure.P, exposure.field, grid))
            errors[2].append(map_error_px(two.view, exposure.P, exposure.field, grid))
    rms = {k: np.array([np.sqrt(np.mean(e**2)) for e in v]) for k, v in errors.items()}
    pooled = {k: float(np.sqrt(np.mean(np.concatenate(v) ** 2))) for k, v in errors.items()}
    assert pooled[2] < 0.75 * pooled[1], pooled
    assert np.all(rms[2] < 1.25 * rms[1]), (
        rms
    )  # one view of six: 0.079 against 0.068 px with the held-out spline default


def test_a_second_placement_that_is_not_the_object_is_refused() -> None:
    exposure, ((X1, x1), (X2, x2)), _ = placements(3, "0deg")
    with pytest.raises(PlannerError):
        calibrate_view_two_placements(X1, x1, X2[:5], x2[:5], exposure.field_centre_px)
