"""Blob-to-sphere correspondence against known assignments, with the hardware's pose tolerances."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.detection.correspondence import ORIENTATIONS, match_spheres
from planner3d.errors import PlannerError
from planner3d.geometry.camera import project
from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_projection
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.io.marker_files import read_calibration_object

CENTRE = np.array([639.5, 511.5])
GEOMETRY = CArmGeometry()


@pytest.fixture(scope="module")
def spheres(hardware_dir):
    return read_calibration_object(hardware_dir / "calibration_object.csv").centres_mm


def true_detections(spheres, rng, orbital, lateral, pose_error_deg=5.0, shift_mm=20.0):
    """Blob centres of a C-arm whose true pose is off the nominal one by up to the given errors."""
    e = rng.uniform(-1, 1, 6)
    shift = shift_mm * e[3:6] / np.linalg.norm(e[3:6])
    true = carm_projection(
        GEOMETRY,
        CArmPose(
            orbital + pose_error_deg * e[0],
            lateral + shift_mm * e[1],
            angulation_deg=pose_error_deg * e[2],
            shift_mm=tuple(shift),
            roll_deg=rng.uniform(-2, 2),
        ),
    )
    field = IntensifierDistortion(
        tuple(CENTRE + rng.uniform(-10, 10, 2)), 500.0, (0.045, 0.006, 0.0), (0.03, 0.01), (0.3, -0.2)
    )
    return field.to_raw(project(true, spheres)) + rng.normal(0, 0.1, (len(spheres), 2))


@pytest.mark.parametrize("seed", range(12))
def test_assignment_survives_pose_error_a_missing_sphere_and_spurious_blobs(spheres, seed):
    rng = np.random.default_rng(seed)
    orbital, lateral = ((0.0, 0.0), (20.0, 40.0))[seed % 2]
    detections = true_detections(spheres, rng, orbital, lateral)
    order = rng.permutation(len(spheres))
    hidden, kept = order[0], order[1:]
    blobs = np.vstack([detections[kept], rng.uniform(250, 1000, (2, 2))])
    match = match_spheres(spheres, blobs, carm_projection(GEOMETRY, CArmPose(orbital, lateral)), CENTRE)
    expected = np.full(len(spheres), -1)
    expected[kept] = np.arange(len(kept))
    np.testing.assert_array_equal(match.detection_of_sphere, expected)
    assert not match.found[hidden]
    assert set(match.spurious) == {len(kept), len(kept) + 1}
    assert match.residual_px < 0.5


@pytest.mark.parametrize("orientation", ["flip_x", "rot180", "transpose"])
def test_a_flipped_or_rotated_display_is_recognised(spheres, orientation):
    rng = np.random.default_rng(7)
    detections = true_detections(spheres, rng, 0.0, 0.0, pose_error_deg=2.0, shift_mm=5.0)
    shown = (detections - CENTRE) @ ORIENTATIONS[orientation].T + CENTRE
    match = match_spheres(spheres, shown, carm_projection(GEOMETRY, CArmPose(0.0, 0.0)), CENTRE)
    assert match.orientation == orientation
    np.testing.assert_array_equal(match.detection_of_sphere, np.arange(len(spheres)))


def test_an_object_file_that_does_not_match_is_refused(spheres):
    rng = np.random.default_rng(8)
    detections = true_detections(spheres, rng, 0.0, 0.0)
    wrong_object = rng.uniform(-80, 80, spheres.shape) * [1, 1, 1]
    ids = tuple(f"s{i}" for i in range(len(spheres)))
    with pytest.raises(PlannerError, match=r"not found: s\d+.*does not match the image"):
        match_spheres(wrong_object, detections, carm_projection(GEOMETRY, CArmPose(0.0, 0.0)), CENTRE, ids=ids)


def test_too_few_blobs_is_refused(spheres):
    with pytest.raises(PlannerError, match="only 4 sphere blobs"):
        match_spheres(
            spheres,
            np.random.default_rng(9).uniform(0, 1000, (4, 2)),
            carm_projection(GEOMETRY, CArmPose(0.0, 0.0)),
            CENTRE,
        )
