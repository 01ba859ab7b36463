"""Rehearsal scored as the needle would go (``workflow.score``), on the bundled trainee cases, and
``planner3d score``; the history's plot data."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.io.case import ViewSelection, load_case, read_selections
from planner3d.paths import assets_dir
from planner3d.rehearsal.history import Attempt, history_series
from planner3d.rehearsal.scoring import RehearsalScore
from planner3d.workflow.score import score_selections, true_selections

#: Trainee copies of each kind of case (both calibrations of the repeatability campaign, the
#: washer-accuracy one, a calyx and the kidney): the score's path is the same for all sixteen.
TRAINEE = (
    "rep1-run1-trainee",
    "rep2-pos5-trainee",
    "accuracy-3mm-trainee",
    "phantom2-calyx1-trainee",
    "porcine-kidney-trainee",
)
#: what the planner itself leaves with perfect picks on the bundled 10-bit cases (measured on all
#: sixteen: 0.01-1.02 mm, median 0.47; the read-out's own floor is about 0.7 mm median)
PLANNER_FLOOR_MM = 1.5


def trainee(name):
    return load_case(assets_dir() / "cases" / name)


@pytest.mark.parametrize("name", TRAINEE)
def test_clicking_the_true_pixels_leaves_only_the_planners_own_miss(name, bundled_calibration):
    """The trainee's own part is nil (<= 0.3 mm); the needle as set misses by what the planner leaves."""
    case = trainee(name)
    picks = true_selections(case)
    score = score_selections(case, picks, bundled_calibration(case), time_s=12.0, picks=12)
    assert score.picks_target_miss_mm <= 0.3 and score.picks_entry_miss_mm <= 0.3
    assert score.target_miss_mm == pytest.approx(score.floor_target_miss_mm, abs=1e-9)
    assert score.target_miss_mm < PLANNER_FLOOR_MM and score.angle_error_deg < 2.0
    assert all(px == 0.0 for errors in score.pick_errors_px.values() for px in errors.values())
    assert len(score.joint_angles_deg) == 5 and (score.time_s, score.picks) == (
        12.0,
        12,
    )  # (rep2-pos2 plans θ5 at its limit: reachable either way by 0.1 px)


def test_a_target_clicked_off_scores_worse_by_about_its_error(bundled_calibration):
    """The target clicked 12 px off (along the other view's epipolar-free direction, so it is not
    pulled back) in one view: the picks' part grows to millimetres and its pixel error shows."""
    case = trainee("rep1-run1-trainee")
    picks = true_selections(case)
    view = case.views[0].name
    x, y = picks[view].target
    moved = dict(picks)
    moved[view] = ViewSelection(picks[view].wrist_markers, picks[view].entry, (x, y + 12.0))
    score = score_selections(case, moved, bundled_calibration(case))
    assert score.pick_errors_px[view]["target"] == pytest.approx(12.0)
    assert score.picks_target_miss_mm > 1.0
    assert score.target_miss_mm > score.floor_target_miss_mm


def test_scoring_needs_ground_truth(bundled_calibration):
    case = load_case(assets_dir() / "cases" / "rep1-run1")
    with pytest.raises(PlannerError, match="ground truth"):
        score_selections(replace(case, ground_truth=None), true_selections(case), bundled_calibration(case))


def test_cli_score_json_contract_and_bad_picks(tmp_path):
    case = trainee("rep1-run1-trainee")
    picks = {
        v: {"wrist_markers": dict(s.wrist_markers), "entry": list(s.entry), "target": list(s.target)}
        for v, s in true_selections(case).items()
    }
    good = tmp_path / "picks.json"
    good.write_text(json.dumps(picks))
    run = subprocess.run(
        [sys.executable, "-m", "planner3d", "score", str(case.folder), "--picks", str(good), "--json"],
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    data = json.loads(run.stdout)
    assert {"target_miss_mm", "entry_miss_mm", "angle_error_deg"} <= set(data)
    assert all(
        isinstance(data[k], float) and data[k] >= 0 for k in ("target_miss_mm", "entry_miss_mm", "angle_error_deg")
    )
    assert data["picks_target_miss_mm"] <= 0.3
    picks["20deg"]["target"] = [1.0, "x"]
    picks["0deg"]["wrist_markers"]["M7"] = [10.0, 10.0]
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(picks))
    run = subprocess.run(
        [sys.executable, "-m", "planner3d", "score", str(case.folder), "--picks", str(bad), "--json"],
        capture_output=True,
        text=True,
    )
    assert run.returncode != 0 and run.stdout == ""
    assert "bad.json" in run.stderr and "'20deg.target'" in run.stderr and "'0deg.wrist_markers.M7'" in run.stderr
    assert "Traceback" not in run.stderr


def test_read_selections_refuses_pixels_outside_the_image_and_unknown_views(tmp_path):
    case = trainee("rep1-run1-trainee")
    path = tmp_path / "p.json"
    path.write_text(json.dumps({"0deg": {"entry": [5000.0, 10.0]}, "90deg": {}}))
    with pytest.raises(PlannerError) as info:
        read_selections(path, case)
    assert "'0deg.entry'" in str(info.value) and "outside" in str(info.value) and "'90deg'" in str(info.value)
    path.write_text(json.dumps({"0deg": {"entry": [10.0, 10.0]}}))  # a plan needs every pick of every view
    with pytest.raises(PlannerError) as info:
        read_selections(path, case)
    assert "'0deg': picks missing: M1, M2, M3, M4, target" in str(info.value) and "'20deg': missing" in str(info.value)
    path.write_text("[1, 2]")
    with pytest.raises(PlannerError, match="one JSON object"):
        read_selections(path, case)
    path.write_text("{nope")
    with pytest.raises(PlannerError, match="not valid JSON"):
        read_selections(path, case)


def test_history_series_is_the_attempts_in_order():
    attempts = [
        Attempt("Dr A", "c", "t", "2026-12-13T10:00:00+00:00", RehearsalScore(3.0, 2.0, 1.0, 60.0, 9)),
        Attempt("Dr A", "c", "t", "2026-12-14T10:00:00+00:00", RehearsalScore(1.5, 1.0, 0.5, 40.0, 7)),
        Attempt("Dr A", "c", "t", "not a time", RehearsalScore(0.5, 0.4, 0.2, 30.0, 6)),
    ]
    series = history_series(attempts)
    np.testing.assert_array_equal(series.attempt, [1, 2, 3])
    np.testing.assert_allclose(series.elapsed_days[:2], [0.0, 1.0])
    assert np.isnan(series.elapsed_days[2])
    np.testing.assert_array_equal(series.target_miss_mm, [3.0, 1.5, 0.5])
    assert history_series([]).attempt.size == 0


def shifted_target(case, dx_px: float) -> dict:
    """The true picks with the target moved ``dx_px`` right and down in 0deg, right and up in 20deg
    (off the epipolar curve: the plan's needle direction tilts)."""
    return {
        v: {
            "wrist_markers": dict(s.wrist_markers),
            "entry": list(s.entry),
            "target": [s.target[0] + dx_px, s.target[1] + (dx_px if v == "0deg" else -dx_px)],
        }
        for v, s in true_selections(case).items()
    }


def test_cli_score_text_puts_the_own_part_first_and_says_not_settable_for_an_unreachable_plan(tmp_path):
    """Issue 19.3: the trainee's own part first, the floor beside it, why they need not add up; a plan
    the arm cannot be set to (here: theta5 beyond its range) gets "not settable" and no miss."""
    case = trainee("rep1-run1-trainee")
    outputs = {}
    for dx in (0.0, 30.0):
        path = tmp_path / f"picks{dx:g}.json"
        path.write_text(json.dumps(shifted_target(case, dx)))
        for form in ("text", "json"):
            run = subprocess.run(
                [sys.executable, "-m", "planner3d", "score", str(case.folder), "--picks", str(path)]
                + (["--json"] if form == "json" else []),
                capture_output=True,
                text=True,
            )
            assert run.returncode == 0 and "Traceback" not in run.stderr, run.stderr
            outputs[dx, form] = run.stdout
    good, good_json = outputs[0.0, "text"].splitlines(), json.loads(outputs[0.0, "json"])
    assert good[0].startswith("your picks' own part: target") and "system's floor" in good[0]
    assert f"{good_json['floor_target_miss_mm']:.2f} mm" in good[0] and "need not add up" in good[2]
    assert good_json["reachable"] and good_json["reasons"] == []
    bad, bad_json = outputs[30.0, "text"].splitlines(), json.loads(outputs[30.0, "json"])
    assert not bad_json["reachable"] and bad_json["reasons"]  # the contract's fields stay, "reasons" added
    assert {"target_miss_mm", "entry_miss_mm", "angle_error_deg"} <= set(bad_json)
    assert bad[0].startswith("not settable: ") and bad_json["reasons"][0] in bad[0]
    assert "target miss" not in outputs[30.0, "text"] and f"{bad_json['target_miss_mm']:.2f}" not in bad[0]
