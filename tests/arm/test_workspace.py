"""Workspace: reachability against FK samples and an independent bounded optimiser; coverage and picture."""

from __future__ import annotations

import tempfile

import cv2
import numpy as np
import pytest
from scipy.optimize import least_squares

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics, gyro_centre
from planner3d.arm.workspace import (
    DOME_CENTRE_MM,
    DOME_RADIUS_MM,
    dome_coverage,
    dome_grid,
    reachable,
    workspace_picture,
)
from planner3d.bench import workspace as bench_workspace


@pytest.fixture(scope="module")
def arm():
    return load_arm()


def test_every_fk_point_is_reachable(arm):
    rng = np.random.default_rng(31)
    lo, hi = arm.joint_limits_deg.T
    theta = rng.uniform(lo, np.minimum(hi, [hi[0], hi[1], 0.0, hi[3], hi[4]]), size=(20_000, 5))  # elbow-up
    assert reachable(arm, gyro_centre(forward_kinematics(arm, theta))).all()


def test_reachability_agrees_with_a_bounded_optimiser(arm):
    rng = np.random.default_rng(32)
    points = dome_grid(10.0)[rng.choice(len(dome_grid(10.0)), 80, replace=False)]
    lo, hi = arm.joint_limits_deg[:3].T
    starts = [lo + f * (hi - lo) for f in np.random.default_rng(33).uniform(0.05, 0.95, size=(8, 3))]
    checked = 0
    for p, ok in zip(points, reachable(arm, points)):

        def residual(t):
            return gyro_centre(forward_kinematics(arm, np.r_[t, 0.0, 0.0])) - p

        best = min(np.sqrt(2 * least_squares(residual, s, bounds=(lo, hi)).cost) for s in starts)
        if 1e-4 < best < 1.0:
            continue  # within a millimetre of the boundary: the optimiser's tolerance decides
        assert ok == (best <= 1e-4), (p, best)
        checked += 1
    assert checked > 60


def test_coverage_is_stable_and_matches_the_thesis_claim(arm):
    coarse, fine = dome_coverage(arm, spacing_mm=15.0), dome_coverage(arm, spacing_mm=10.0)
    assert abs(coarse.fraction - fine.fraction) < 0.01
    # thesis B.1.2: the work-volume "only covers one half of the desired volume"
    assert 0.35 < fine.fraction < 0.65
    assert fine.near_half_fraction > fine.fraction
    assert 0 < fine.vertical_needle_fraction < fine.fraction
    assert fine.samples == pytest.approx(2 / 3 * np.pi * DOME_RADIUS_MM**3 / 10.0**3, rel=0.02)


def test_picture_shows_dome_and_reach(arm):
    image = workspace_picture(arm, mm_per_px=4.0, coverage=dome_coverage(arm, spacing_mm=15.0))
    assert image.dtype == np.uint8 and image.ndim == 3
    green = np.all(image == (80, 190, 80), axis=-1).sum()
    red = np.all(image == (80, 80, 230), axis=-1).sum()
    assert green > 1000 and red > 1000
    assert cv2.imencode(".png", image)[0]


def test_bench_runs(capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # the picture goes to a temporary folder
    assert bench_workspace.run(quick=True) == 0
    out = capsys.readouterr().out
    assert "reachable gyro-centre" in out and "read-out error" in out and str(DOME_CENTRE_MM) in out
    assert len(list(tmp_path.glob("planner3d-workspace-*/workspace.png"))) == 1
