"""Simulated cases: reproducible, loadable, and their ground truth coherent with the hardware files.

One phantom-1 case is rendered once for the module (not timed; the speed figure is
``planner3d bench simulate``).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics, needle_direction
from planner3d.cli import main
from planner3d.geometry.camera import project
from planner3d.geometry.transforms import transform_points
from planner3d.io.case import load_case, load_case_json
from planner3d.simulate.intensifier import IntensifierField
from planner3d.simulate.library import simulate_case
from planner3d.simulate.theatre import TheatreSettings, draw_session, read_out

SEED = 11


@pytest.fixture(scope="module")
def case_dir(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("sim") / "phantom1"
    simulate_case(folder, "phantom1", SEED, washer_mm=5.0)
    return folder


def test_seed_reproduces_images_bit_for_bit(case_dir: Path, tmp_path: Path) -> None:
    again = simulate_case(tmp_path / "again", "phantom1", SEED, washer_mm=5.0)
    first = load_case(case_dir)
    assert again == first
    for view in ("0deg", "20deg"):
        for kind in ("calibration", "target"):
            assert np.array_equal(again.load_image(view, kind), first.load_image(view, kind))
    other = simulate_case(tmp_path / "other", "calibration", SEED + 1)  # a calibration-only case
    assert not np.array_equal(other.load_image("0deg", "calibration"), first.load_image("0deg", "calibration"))
    assert other.joint_angles_deg is None and other.selections is None
    assert all(v.target_image is None for v in other.views)
    assert other.ground_truth.views["0deg"].sphere_centres_px.shape == (35, 2)


def test_case_is_valid_and_carries_the_contract_fields(case_dir: Path) -> None:
    case = load_case(case_dir)
    data = load_case_json(case_dir)
    assert data["format"] == "planner3d-case" and data["version"] == 1
    assert [v.name for v in case.views] == ["0deg", "20deg"]
    assert (case.views[1].orbital_deg, case.views[1].lateral_mm) == (20.0, 40.0)
    image = case.load_image("0deg", "target")
    assert image.shape == (1024, 1280) and image.dtype == np.uint8
    assert image[0:5, 600:680].max() == 0 and image[1019:, 600:680].max() == 0  # black outside the field
    assert image[512, 640] > 100  # light background inside
    assert set(case.selections) == {"0deg", "20deg"}
    assert set(case.selections["0deg"].wrist_markers) == {"M1", "M2", "M3", "M4"}
    assert case.gyro_offset_mm == 40.0


def test_ground_truth_is_coherent_with_kinematics_and_markers(case_dir: Path) -> None:
    """Rebuild the markers' pixels from the truth's angles, base pose, P and distortion, independently."""
    case = load_case(case_dir)
    truth = case.ground_truth
    arm = load_arm()
    T_world_wrist = truth.T_world_base @ forward_kinematics(arm, truth.joint_angles_deg)
    markers = case.load_wrist_markers()
    markers_world = transform_points(T_world_wrist, markers.centres_mm)
    for view, vt in truth.views.items():
        field = IntensifierField.from_json(dict(vt.target_distortion))
        np.testing.assert_allclose(field.distort(project(vt.target_P, markers_world)), vt.marker_centres_px, atol=1e-9)
        entry_px = field.distort(project(vt.target_P, truth.entry_world_mm[None]))[0]
        np.testing.assert_allclose(entry_px, vt.entry_px, atol=1e-9)
        # the calibration and target images differ by the re-positioning error: a little, not nothing
        cal_field = IntensifierField.from_json(dict(vt.calibration_distortion))
        spheres = case.load_calibration_object().centres_mm
        np.testing.assert_allclose(
            cal_field.distort(project(vt.calibration_P, spheres)), vt.sphere_centres_px, atol=1e-9
        )
        moved = np.linalg.norm(project(vt.target_P, spheres) - project(vt.calibration_P, spheres), axis=1)
        assert 0.05 < moved.mean() < 15.0, view
    # the needle roughly points at the target from above (the arm was set by eye, then planned)
    gyro = T_world_wrist[:3, 3]
    u = truth.target_world_mm - truth.entry_world_mm
    u /= np.linalg.norm(u)
    needle = T_world_wrist[:3, :3] @ -np.eye(3)[0]
    assert gyro[2] > truth.entry_world_mm[2]
    assert np.degrees(np.arccos(np.clip(needle @ u, -1, 1))) < 30.0
    assert np.allclose(
        needle, truth.T_world_base[:3, :3] @ needle_direction(forward_kinematics(arm, truth.joint_angles_deg))
    )


def test_read_out_and_clicks_carry_the_theatre_errors(case_dir: Path) -> None:
    case = load_case(case_dir)
    truth = case.ground_truth
    step = np.array(case.joint_step_deg)
    error = np.abs(np.array(case.joint_angles_deg) - truth.joint_angles_deg)
    assert np.all(error <= step / 2 + 1e-6)  # within half an ADC count
    assert np.any(error > 1e-3)  # but quantised, not the truth
    for view, sel in case.selections.items():
        vt = truth.views[view]
        picks = np.array([sel.wrist_markers[m] for m in ("M1", "M2", "M3", "M4")] + [sel.entry, sel.target])
        true = np.vstack([vt.marker_centres_px, vt.entry_px, vt.target_px])
        distance = np.linalg.norm(picks - true, axis=1)
        assert distance.max() < 4.0 and distance.mean() > 0.05  # about 1 px of click noise


def test_rendered_calibration_blobs_sit_on_the_true_centroids(case_dir: Path) -> None:
    """In the 8-bit image itself: the darkness-weighted centroid of each isolated sphere on flat ground vs the truth."""
    case = load_case(case_dir)
    for view in ("0deg", "20deg"):
        image = case.load_image(view, "calibration").astype(float)
        centres = case.ground_truth.views[view].sphere_blob_centres_px
        gaps = np.linalg.norm(centres[:, None] - centres[None], axis=2) + np.eye(len(centres)) * 1e9
        errors = []
        for c in centres[gaps.min(axis=1) > 45]:
            x0, y0 = np.round(c).astype(int) - 20
            patch = image[y0 : y0 + 41, x0 : x0 + 41]
            yy, xx = np.mgrid[y0 : y0 + 41, x0 : x0 + 41]
            ring = np.hypot(xx - c[0], yy - c[1])
            annulus = patch[(ring > 17) & (ring < 20)]
            if (
                annulus.std() > 3.0
            ):  # a plate edge or a neighbour in the window: this simple estimator needs flat ground
                continue
            background = np.median(annulus)
            weight = np.clip(background - patch, 0, None) * (ring < 17)
            measured = np.array([(weight * xx).sum(), (weight * yy).sum()]) / weight.sum()
            errors.append(np.linalg.norm(measured - c))
        assert len(errors) >= 10
        assert np.median(errors) < 0.1 and max(errors) < 0.25, (view, np.round(errors, 3))


def test_twelve_bit_read_out() -> None:
    session = draw_session(3, TheatreSettings(adc_bits=12))
    theta = np.array([10.0, 20.0, -30.0, 40.0, -5.0])
    shown = read_out(session, theta)
    step = np.array([270 / 4095] * 3 + [360 / 4095] * 2)
    assert np.all(np.abs(shown - theta) <= step / 2 + 1e-12)
    counts = (shown - session.readout_zero_deg) / step
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)  # whole ADC counts


def test_cli_simulate_refuses_to_overwrite(case_dir: Path, capsys) -> None:
    assert main(["simulate", str(case_dir), "--seed", "1"]) == 2
    assert "refusing to overwrite" in capsys.readouterr().err


def test_quantum_noise_is_present_and_modest(case_dir: Path) -> None:
    """Pixel-to-pixel differences on flat ground: noisy like a frame-averaged fluoroscopy capture, not clean."""
    image = load_case(case_dir).load_image("0deg", "calibration").astype(float)
    truth = load_case(case_dir).ground_truth.views["0deg"].sphere_blob_centres_px
    near = np.zeros(image.shape, np.uint8)
    for x, y in truth:
        cv2.circle(near, (int(round(x)), int(round(y))), 25, 1, -1)
    yy, xx = np.mgrid[:1024, :1280]
    flat = (np.hypot(xx - 639.5, yy - 511.5) < 450) & (near == 0)
    second = image[:, 2:] - 2 * image[:, 1:-1] + image[:, :-2]  # removes smooth shading
    sigma = np.median(np.abs(second[flat[:, 1:-1]])) / 0.6745 / np.sqrt(6)
    assert 0.15 < sigma < 3.0, sigma


def test_true_plan_points_the_needle_through_entry_and_target(case_dir: Path) -> None:
    """The truth's plan block, checked by forward kinematics alone (not by the planner's IK)."""
    case = load_case(case_dir)
    truth, plan = case.ground_truth, case.ground_truth.plan
    arm = load_arm()
    theta = np.array(plan["joint_angles_deg"])
    assert np.all((theta >= arm.joint_limits_deg[:, 0]) & (theta <= arm.joint_limits_deg[:, 1]))
    T_world_wrist = truth.T_world_base @ forward_kinematics(arm, theta)
    u = truth.target_world_mm - truth.entry_world_mm
    u /= np.linalg.norm(u)
    np.testing.assert_allclose(T_world_wrist[:3, 3], truth.entry_world_mm - case.gyro_offset_mm * u, atol=1e-3)
    np.testing.assert_allclose(-T_world_wrist[:3, 0], u, atol=1e-5)
    np.testing.assert_allclose(truth.T_world_base[:3, :3] @ plan["needle_direction_base"], u, atol=1e-5)
    gyro_to_target = np.linalg.norm(truth.target_world_mm - T_world_wrist[:3, 3])
    assert plan["insertion_depth_mm"] == pytest.approx(gyro_to_target, abs=1e-3)
