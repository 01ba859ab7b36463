"""Rehearsal scoring (against hand-made geometry) and the SQLite attempt history."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.rehearsal.history import Attempt, AttemptHistory, default_database_path, history_series
from planner3d.rehearsal.scoring import WHY_NOT_ADDITIVE, RehearsalScore, score_attempt, score_lines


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


#: The attempts table as schema 1 made it (before the split was stored).
SCHEMA_1 = """
CREATE TABLE attempts (
    id INTEGER PRIMARY KEY AUTOINCREMENT, trainee TEXT NOT NULL, case_name TEXT NOT NULL,
    case_title TEXT NOT NULL, finished_utc TEXT NOT NULL, target_miss_mm REAL NOT NULL,
    entry_miss_mm REAL NOT NULL, angle_error_deg REAL NOT NULL, time_s REAL NOT NULL,
    picks INTEGER NOT NULL, joint_angles_deg TEXT NOT NULL
);
CREATE INDEX attempts_by_trainee_case ON attempts (trainee, case_name, id);
PRAGMA user_version = 1;
"""


def test_history_migrates_schema_1_rows_and_stores_the_split(tmp_path):
    path = tmp_path / "old.sqlite"
    with sqlite3.connect(path) as db:
        db.executescript(SCHEMA_1)
        db.execute(
            "INSERT INTO attempts (trainee, case_name, case_title, finished_utc, target_miss_mm, entry_miss_mm,"
            " angle_error_deg, time_s, picks, joint_angles_deg) VALUES"
            " ('Dr A', 'c', 't', '2026-12-01T10:00:00Z', 0.81, 0.7, 0.3, 50.0, 8, '[1, 2, 3, 4, 5]')"
        )
    db.close()
    history = AttemptHistory(path)
    (old,) = history.attempts("Dr A", "c")  # kept, the split unknown
    assert (old.score.target_miss_mm, old.score.picks, old.joint_angles_deg) == (0.81, 8, (1, 2, 3, 4, 5))
    assert np.isnan(old.score.floor_target_miss_mm) and np.isnan(old.score.picks_target_miss_mm)
    assert old.score.reachable and not old.score.has_split
    split = RehearsalScore(
        0.9,
        0.8,
        0.3,
        40.0,
        6,
        floor_target_miss_mm=0.85,
        floor_entry_miss_mm=0.75,
        picks_target_miss_mm=0.1,
        picks_entry_miss_mm=0.2,
    )
    unsettable = RehearsalScore(3.5, 2.0, 4.0, 30.0, 6, reachable=False, reasons=("needs theta5 = 55.3 deg",))
    history.add(Attempt("Dr A", "c", "t", "2026-12-02T10:00:00Z", split))
    history.add(Attempt("Dr A", "c", "t", "2026-12-03T10:00:00Z", unsettable))
    old_again, new, bad = AttemptHistory(path).attempts("Dr A", "c")
    assert old_again == old and new.score == split and bad.score == unsettable
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == 2
    db.close()
    series = history_series([old_again, new, bad])
    np.testing.assert_array_equal(series.reachable, [True, True, False])
    assert series.picks_target_miss_mm[1] == 0.1 and series.floor_target_miss_mm[1] == 0.85
    assert np.isnan(series.target_miss_mm[2]) and np.isnan(series.picks_target_miss_mm[0])  # no miss to plot


def test_score_lines_put_the_own_part_first_and_say_not_settable_instead_of_a_miss():
    split = RehearsalScore(
        0.81,
        0.7,
        0.3,
        40.0,
        6,
        floor_target_miss_mm=0.80,
        floor_entry_miss_mm=0.7,
        picks_target_miss_mm=0.05,
        picks_entry_miss_mm=0.04,
    )
    first, second, why = score_lines(split)
    assert first.startswith("your picks' own part: target 0.05 mm") and "system's floor" in first
    assert "0.80 mm" in first and "target miss 0.81 mm" in second and why == WHY_NOT_ADDITIVE
    (line,) = score_lines(
        RehearsalScore(3.47, 2.0, 4.0, 30.0, 6, reachable=False, reasons=("needs theta5 = 55.3 deg",))
    )
    assert line.startswith("not settable: needs theta5 = 55.3 deg") and "3.47" not in line
    (plain,) = score_lines(RehearsalScore(1.2, 1.0, 0.5, 30.0, 6))  # no true pixels: no split to show
    assert "target miss 1.20 mm" in plain and "no split" in plain
