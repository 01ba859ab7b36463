"""Calibrating simulated cases end to end, against the simulator's true cameras and distortion,
and the adversarial cases of issue 4 (hidden sphere, extra blob, pose error, noise, bad input)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.geometry.camera import project
from planner3d.io.case import load_case
from planner3d.simulate.intensifier import IntensifierField
from planner3d.workflow.calibrate import calibrate_case

SEEDS = (21, 22)


def held_out_points(n: int = 300) -> np.ndarray:
    """Points filling the calibration object's volume (spheres span x, y in +-70, z in -160..0)."""
    return np.random.default_rng(5).uniform([-65, -65, -155], [65, 65, -5], (n, 3))


@pytest.fixture(scope="module", params=SEEDS)
def calibrated(request, simulated_case):
    case = load_case(simulated_case("calibration", request.param))
    return case, calibrate_case(case)


def test_simulated_cases_are_accepted_far_under_the_thesis_errors(calibrated):
    case, result = calibrated
    assert result.accepted, result.report.reasons
    assert all(not missing for missing in result.missing.values())
    for name in result.views:
        assert result.report.backprojection_px[name].mean < 0.2  # thesis: 1.2-1.9 px
    assert result.report.ground_truth_mm.mean < 0.1  # thesis: 0.9-1.1 mm


def test_calibration_reproduces_the_true_camera_and_distortion(calibrated):
    """Our P and distortion against the simulator's true P and field, on held-out points."""
    case, result = calibrated
    X = held_out_points()
    for name, view in result.views.items():
        truth = case.ground_truth.views[name]
        field = IntensifierField.from_json(dict(truth.calibration_distortion))
        true_raw = field.distort(project(truth.calibration_P, X))
        ours = view.project_raw(X)
        inside = np.linalg.norm(true_raw - [639.5, 511.5], axis=1) < 480
        error = np.linalg.norm(ours[inside] - true_raw[inside], axis=1)
        assert np.sqrt(np.mean(error**2)) < 0.15, name


def copy_case(simulated_case, tmp_path, seed=SEEDS[0]):
    source = simulated_case("calibration", seed)
    target = tmp_path / "case"
    shutil.copytree(source, target)
    return target


def edit_image(folder, name, edit):
    path = folder / name
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(path), edit(image))


def test_a_hidden_sphere_is_reported_and_the_rest_calibrate(simulated_case, tmp_path):
    folder = copy_case(simulated_case, tmp_path)
    truth = load_case(folder).ground_truth.views["0deg"].sphere_blob_centres_px[5]

    def hide(image):
        mask = np.zeros_like(image)
        cv2.circle(mask, tuple(int(v) for v in truth.round()), 20, 255, -1)
        return cv2.inpaint(image, mask, 5, cv2.INPAINT_TELEA)

    edit_image(folder, "cal_0.png", hide)
    result = calibrate_case(load_case(folder))
    assert result.missing["0deg"] == ("5",)
    assert result.accepted and len(result.sphere_ids) == 34


def test_an_extra_blob_is_ignored(simulated_case, tmp_path):
    folder = copy_case(simulated_case, tmp_path)

    def add_blob(image):
        out = image.copy()
        cv2.circle(out, (640, 420), 12, int(np.median(image) * 0.6), -1)
        return cv2.GaussianBlur(out, (3, 3), 0)

    edit_image(folder, "cal_20.png", add_blob)
    result = calibrate_case(load_case(folder))
    assert result.accepted and all(not m for m in result.missing.values())
    assert result.report.backprojection_px["20deg"].mean < 0.2


def test_a_nominal_pose_5_degrees_and_20_mm_off_still_calibrates(simulated_case, tmp_path):
    folder = copy_case(simulated_case, tmp_path)
    data = json.loads((folder / "case.json").read_text())
    data["views"][1]["orbital_deg"] += 5.0
    data["views"][1]["lateral_mm"] -= 20.0
    (folder / "case.json").write_text(json.dumps(data))
    result = calibrate_case(load_case(folder))
    assert result.accepted and all(not m for m in result.missing.values())


def test_heavy_noise_still_calibrates_or_says_why(simulated_case, tmp_path):
    folder = copy_case(simulated_case, tmp_path)
    rng = np.random.default_rng(3)
    for name in ("cal_0.png", "cal_20.png"):
        edit_image(folder, name, lambda im: np.clip(im + rng.normal(0, 12, im.shape), 0, 255).astype(np.uint8))
    result = calibrate_case(load_case(folder))
    assert result.accepted
    assert result.report.ground_truth_mm.mean < 0.3


def test_identical_views_are_refused(simulated_case, tmp_path):
    folder = copy_case(simulated_case, tmp_path)
    shutil.copy(folder / "cal_0.png", folder / "cal_20.png")
    with pytest.raises(PlannerError, match="identical"):
        calibrate_case(load_case(folder))


def test_swapped_views_are_refused(simulated_case, tmp_path):
    folder = copy_case(simulated_case, tmp_path)
    (folder / "cal_0.png").rename(folder / "tmp.png")
    (folder / "cal_20.png").rename(folder / "cal_0.png")
    (folder / "tmp.png").rename(folder / "cal_20.png")
    with pytest.raises(PlannerError, match="swapped"):
        calibrate_case(load_case(folder))


def test_an_object_file_that_does_not_match_is_refused(simulated_case, tmp_path):
    folder = copy_case(simulated_case, tmp_path)
    lines = (folder / "calibration_object.csv").read_text().splitlines()
    rng = np.random.default_rng(4)
    out = []
    for line in lines:
        parts = line.split(",")
        if line.startswith("#") or parts[0] == "id":
            out.append(line)
            continue
        parts[2:5] = [f"{v:.3f}" for v in rng.uniform(-70, 70, 3)]
        out.append(",".join(parts))
    (folder / "calibration_object.csv").write_text("\n".join(out) + "\n")
    with pytest.raises(PlannerError, match="does not match"):
        calibrate_case(load_case(folder))


def test_cli_json_contract_and_plot(simulated_case, tmp_path):
    folder = simulated_case("calibration", SEEDS[0])
    plot = tmp_path / "residuals.png"
    run = subprocess.run(
        [sys.executable, "-m", "planner3d", "calibrate", str(folder), "--json", "--plot", str(plot)],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert data["accepted"] is True and data["reasons"] == []
    for name in ("0deg", "20deg"):
        view = data["views"][name]
        assert np.array(view["P"]).shape == (3, 4)
        assert {"model", "direction", "centre_px"} <= set(view["distortion"])
        assert view["spheres_found"] == 35
        assert set(view["backprojection_px"]) == {"mean", "std", "min", "max"}
    assert set(data["ground_truth_mm"]) == {"mean", "std", "min", "max"}
    assert set(data["triangulation_px"]) == {"0deg", "20deg", "combined"}
    image = cv2.imread(str(plot))
    assert image is not None and image.shape[1] > 1000


def test_cli_bad_case_gives_one_line_reason(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "planner3d", "calibrate", str(tmp_path / "nothing")], capture_output=True, text=True
    )
    assert run.returncode == 2
    assert run.stdout == ""
    assert len(run.stderr.strip().splitlines()) == 1 and "nothing" in run.stderr
