"""Rehearsal scoring (against hand-made geometry) and the SQLite attempt history."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.rehearsal.history import Attempt, AttemptHistory, default_database_path
from planner3d.rehearsal.scoring import RehearsalScore, score_attempt


def test_score_of_a_known_offset_and_tilt():
    # Truth: entry at the origin, target 100 mm along +z. Trainee: target moved 3 mm along x,
    # entry moved 4 mm along y: the misses are 3 and 4 mm, and the vector (3, -4, 100) is tilted
    # by atan(5 / 100) from +z.
    score = score_attempt([0, 4, 0], [3, 0, 100], [0, 0, 0], [0, 0, 100], time_s=42.5, picks=7)
    assert score.target_miss_mm == pytest.approx(3.0)
    assert score.entry_miss_mm == pytest.approx(4.0)
    assert score.angle_error_deg == pytest.approx(np.degrees(np.arctan2(5.0, 100.0)))
    assert (score.time_s, score.picks) == (42.5, 7)


def test_perfect_attempt_scores_zero():
    rng = np.random.default_rng(4)
    entry, target = rng.normal(size=3) * 50, rng.normal(size=3) * 50
    score = score_attempt(entry, target, entry, target, 10.0, 4)
    assert score.target_miss_mm == 0 and score.entry_miss_mm == 0 and score.angle_error_deg < 1e-6


def test_bad_attempts_are_refused_with_reasons():
    with pytest.raises(PlannerError, match="coincide"):
        score_attempt([1, 2, 3], [1, 2, 3], [0, 0, 0], [0, 0, 1], 1.0, 2)
    with pytest.raises(PlannerError, match="time_s"):
        score_attempt([0, 0, 0], [0, 0, 1], [0, 0, 0], [0, 0, 1], -1.0, 2)
    with pytest.raises(PlannerError, match=r"shape \(N, 3\)"):
        score_attempt([0, 0], [0, 0, 1], [0, 0, 0], [0, 0, 1], 1.0, 2)


def test_history_keeps_attempts_per_trainee_and_case(tmp_path):
    path = tmp_path / "sub" / "rehearsal.sqlite"
    history = AttemptHistory(path)
    score = RehearsalScore(1.25, 2.5, 0.75, 61.0, 6)
    first = history.add(
        Attempt("Dr A", "phantom1-pos3", "phantom 1", "2026-12-13T10:00:00Z", score, (1.0, 2.0, 3.0, 4.0, 5.0))
    )
    history.add(Attempt("Dr B", "phantom1-pos3", "phantom 1", "2026-12-13T10:05:00Z", score))
    history.add(Attempt("Dr A", "other", "other case", "2026-12-13T10:06:00Z", score))
    second = history.add(
        Attempt(" Dr A ", "phantom1-pos3", "phantom 1", "2026-12-13T10:10:00Z", RehearsalScore(0.5, 0.4, 0.2, 30.0, 4))
    )
    mine = AttemptHistory(path).attempts("Dr A", "phantom1-pos3")  # a fresh handle reads the file
    assert [a.id for a in mine] == [first.id, second.id]
    assert mine[0].score == score and mine[0].joint_angles_deg == (1.0, 2.0, 3.0, 4.0, 5.0)
    assert mine[1].score.target_miss_mm == 0.5 and mine[1].trainee == "Dr A"
    # The file is a plain SQLite database another tool can read.
    with sqlite3.connect(path) as db:
        assert db.execute("SELECT COUNT(*) FROM attempts").fetchone()[0] == 4


def test_history_refuses_an_attempt_without_a_trainee(tmp_path):
    with pytest.raises(PlannerError, match="trainee"):
        AttemptHistory(tmp_path / "h.sqlite").add(Attempt("  ", "c", "t", "now", RehearsalScore(0, 0, 0, 0, 0)))


def test_unwritable_database_path_gives_a_clear_message(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(PlannerError, match="cannot open the rehearsal database"):
        AttemptHistory(blocker / "rehearsal.sqlite")


def test_default_path_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("PLANNER3D_REHEARSAL_DB", raising=False)
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    assert default_database_path() == tmp_path / "planner3d" / "rehearsal.sqlite"
    monkeypatch.setenv("PLANNER3D_REHEARSAL_DB", str(tmp_path / "x.sqlite"))
    assert default_database_path() == tmp_path / "x.sqlite"
