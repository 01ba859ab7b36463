"""A pre-calibrated case with an arm is planned from its calibration files (issue 20.9)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from planner3d.cli import main
from planner3d.io.calibration_files import export_calibrations
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.workflow.calibration_cache import cached_calibrate_case
from planner3d.workflow.case_plan import plan_case


@pytest.fixture(scope="module")
def cases(tmp_path_factory) -> tuple[Path, Path]:
    """rep1-run1 and the same views as a pre-calibrated case (its own calibration exported as MayaCam, no carm)."""
    root = tmp_path_factory.mktemp("precalibrated")
    source = assets_dir() / "cases" / "rep1-run1"
    calibrated = root / "calibrated"
    shutil.copytree(source, calibrated)
    case = load_case(calibrated)
    calibration = cached_calibrate_case(case, use_cache=False)
    folder = root / "precalibrated"
    folder.mkdir()
    export_calibrations(folder, calibration.views, case.carm.image_size_px, ("mayacam2",))
    data = json.loads((source / "case.json").read_text())
    index = json.loads((folder / "views.json").read_text())["views"]
    for view, entry in zip(data["views"], index):
        shutil.copy(source / view["target_image"], folder / view["target_image"])
        view.update(entry)
        del view["calibration_image"], view["orbital_deg"], view["lateral_mm"]
    for name in ("wrist_markers.csv",):
        shutil.copy(source / name, folder / name)
    for key in ("carm", "calibration_object"):
        del data[key]
    (folder / "case.json").write_text(json.dumps(data))
    return calibrated, folder


def test_plan_plans_a_precalibrated_case_with_an_arm_as_the_calibrated_one(cases, capsys) -> None:
    calibrated, precalibrated = cases
    assert main(["plan", str(precalibrated), "--json", "--no-cache"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert main(["plan", str(calibrated), "--json", "--no-cache"]) == 0
    reference = json.loads(capsys.readouterr().out)
    truth = np.asarray(load_case(calibrated).ground_truth.target_world_mm)
    # the same cameras through another tool's file; only the weighting differs (the file carries no
    # residuals, so the registration adds no calibration error: 0.35 mm / 0.2 deg measured)
    np.testing.assert_allclose(got["joint_angles_ik_deg"], reference["joint_angles_ik_deg"], atol=0.5)
    assert np.linalg.norm(np.subtract(got["target_world_mm"], reference["target_world_mm"])) < 1.0
    assert np.linalg.norm(np.asarray(got["target_world_mm"]) - truth) < 3.0  # the simulator's truth
    assert got["calibration_accepted"] is True and got["reachable"] == reference["reachable"]


def test_the_precalibrated_calibration_is_the_files(cases) -> None:
    _, precalibrated = cases
    case = load_case(precalibrated)
    calibration = cached_calibrate_case(case)
    assert case.precalibrated and case.has_arm and case.carm is None
    assert list(calibration.views) == ["0deg", "20deg"] and calibration.sphere_ids == ()
    assert "not measured" in calibration.report.ground_truth_method
    plan = plan_case(case, calibration)
    assert np.all(np.isfinite(plan.joint_angles_deg))
