"""Calibration plausibility (issue 11 item 2) on cameras built from the C-arm's own geometry."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import dlt_camera, project
from planner3d.geometry.carm import CArmGeometry, CArmPose, beam_direction, carm_projection
from planner3d.geometry.distortion import ThesisRadial
from planner3d.geometry.plausibility import (
    coverage_reasons,
    fold_of,
    held_out_errors_mm,
    nominal_geometry_reasons,
    object_levels,
)
from planner3d.io.marker_files import read_calibration_object
from planner3d.paths import assets_dir

OBJECT = read_calibration_object(assets_dir() / "hardware" / "calibration_object.csv")
GEOMETRY = CArmGeometry()
POSES = {"0deg": CArmPose(0.0, 0.0), "20deg": CArmPose(20.0, 40.0)}
BEAMS = {name: beam_direction(GEOMETRY, pose) for name, pose in POSES.items()}


def view(P) -> ViewCalibration:
    return ViewCalibration(P, ThesisRadial((639.5, 511.5)), np.zeros((1, 2)), "test")


def test_levels_come_from_the_file_and_from_its_heights_alike():
    names, level = object_levels(OBJECT.groups, OBJECT.centres_mm)
    assert names == ("top", "middle", "bottom")
    assert [int((level == k).sum()) for k in range(3)] == [9, 16, 10]  # hardware README
    _, by_height = object_levels(("",) * len(OBJECT), OBJECT.centres_mm)
    assert len(set(zip(level.tolist(), by_height.tolist()))) == 3  # the same partition


def test_every_sphere_found_covers_every_level():
    P = carm_projection(GEOMETRY, POSES["0deg"])
    levels = object_levels(OBJECT.groups, OBJECT.centres_mm)
    assert coverage_reasons("0deg", np.ones(len(OBJECT), bool), OBJECT.centres_mm, levels, P) == []


def test_one_level_alone_is_refused_as_coplanar():
    P = carm_projection(GEOMETRY, POSES["0deg"])
    levels = object_levels(OBJECT.groups, OBJECT.centres_mm)
    middle = np.array([g == "middle" for g in OBJECT.groups])
    reasons = coverage_reasons("0deg", middle, OBJECT.centres_mm, levels, P)
    assert any("too few spheres matched on level(s) top 0/9, bottom 0/10" in r and "coplanar" in r for r in reasons)
    assert any("only 16 of 35 calibration spheres were matched" in r for r in reasons)


def test_spheres_on_one_side_only_are_not_spread_over_the_field():
    P = carm_projection(GEOMETRY, POSES["0deg"])
    levels = object_levels(OBJECT.groups, OBJECT.centres_mm)
    one_side = OBJECT.centres_mm[:, 0] < 5.0
    reasons = coverage_reasons("0deg", one_side, OBJECT.centres_mm, levels, P)
    assert any("they are not spread over the field" in r for r in reasons), reasons


def test_the_nominal_c_arm_passes():
    views = {name: view(carm_projection(GEOMETRY, pose)) for name, pose in POSES.items()}
    assert nominal_geometry_reasons(views, BEAMS, GEOMETRY.sid_mm, GEOMETRY.pixel_mm) == []


def test_a_camera_of_another_sid_is_refused():
    other = CArmGeometry(sid_mm=1400.0)
    views = {
        "0deg": view(carm_projection(other, POSES["0deg"])),
        "20deg": view(carm_projection(GEOMETRY, POSES["20deg"])),
    }
    reasons = nominal_geometry_reasons(views, BEAMS, GEOMETRY.sid_mm, GEOMETRY.pixel_mm)
    assert reasons == [
        "view 0deg: the calibrated source-to-image distance is 1400 mm, the C-arm's is 1000 mm "
        "(more than 15% off): the fit is not this C-arm's camera"
    ]


def test_views_taken_at_each_others_pose_are_named_swapped():
    views = {
        "0deg": view(carm_projection(GEOMETRY, POSES["20deg"])),
        "20deg": view(carm_projection(GEOMETRY, POSES["0deg"])),
    }
    reasons = nominal_geometry_reasons(views, BEAMS, GEOMETRY.sid_mm, GEOMETRY.pixel_mm)
    assert sum("look swapped" in r for r in reasons) == 2


def test_views_too_far_apart_are_refused():
    views = {
        "0deg": view(carm_projection(GEOMETRY, POSES["0deg"])),
        "20deg": view(carm_projection(GEOMETRY, CArmPose(35.0, 40.0))),
    }
    reasons = nominal_geometry_reasons(views, BEAMS, GEOMETRY.sid_mm, GEOMETRY.pixel_mm)
    assert any("35.0 deg apart, their orbital hints 20.0 deg" in r for r in reasons)


def test_folds_hold_spheres_of_every_level():
    _, level = object_levels(OBJECT.groups, OBJECT.centres_mm)
    fold = fold_of(len(OBJECT), 5)
    assert all(len(set(level[fold == k])) == 3 for k in range(5))


@pytest.mark.parametrize("sigma_px", [0.0, 0.5])
def test_the_held_out_error_exposes_what_the_fit_hides(sigma_px):
    """DLT cameras on noisy projections: the held-out error is at least the in-fit one (and zero
    without noise); the oracle is the true P of the C-arm's nominal pose."""
    rng = np.random.default_rng(1)
    X = OBJECT.centres_mm
    x = {
        name: project(carm_projection(GEOMETRY, pose), X) + rng.normal(0, sigma_px, (len(X), 2))
        for name, pose in POSES.items()
    }
    refit = lambda name, out: view(dlt_camera(X[~out], x[name][~out]))
    held = held_out_errors_mm(X, x, refit, folds=5)
    fitted = held_out_errors_mm(X, x, lambda name, out: view(dlt_camera(X, x[name])), folds=5)
    if sigma_px == 0:
        assert held.max() < 1e-6
    else:
        assert held.mean() > fitted.mean() > 0
