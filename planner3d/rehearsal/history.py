"""Rehearsal attempts kept in a local SQLite database (standard library ``sqlite3``).

One table, one row per scored attempt. The default file is
``$XDG_DATA_HOME/planner3d/rehearsal.sqlite`` (``~/.local/share/planner3d/rehearsal.sqlite``);
the environment variable ``PLANNER3D_REHEARSAL_DB`` or an explicit path overrides it. Every call
opens its own connection (the viewer calls from several threads), and each write is one
transaction, so a crash never leaves half an attempt.

Schema 2 (issue 19.3) keeps what makes a score fair: the trainee's own part and the system's
floor (``RehearsalScore.picks_*`` and ``floor_*``), and whether the plan was settable with its
reasons. A schema-1 file is migrated in place on opening, in one transaction: its rows are kept
and get NULL (unknown) for the new columns, which read back as NaN and "reachable".
"""

from __future__ import annotations

import contextlib
import json
import os
import sqlite3
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from planner3d.errors import PlannerError
from planner3d.rehearsal.scoring import RehearsalScore

ENVIRONMENT_VARIABLE = "PLANNER3D_REHEARSAL_DB"
SCHEMA_VERSION = 2

_SCHEMA = """
CREATE TABLE IF NOT EXISTS attempts (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    trainee TEXT NOT NULL,
    case_name TEXT NOT NULL,
    case_title TEXT NOT NULL,
    finished_utc TEXT NOT NULL,
    target_miss_mm REAL NOT NULL,
    entry_miss_mm REAL NOT NULL,
    angle_error_deg REAL NOT NULL,
    time_s REAL NOT NULL,
    picks INTEGER NOT NULL,
    joint_angles_deg TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS attempts_by_trainee_case ON attempts (trainee, case_name, id);
"""
#: Schema 2's columns (name, SQL type), added to a schema-1 table by ``ALTER TABLE``; NULL is unknown.
_SPLIT_COLUMNS = (
    ("floor_target_miss_mm", "REAL"),
    ("floor_entry_miss_mm", "REAL"),
    ("picks_target_miss_mm", "REAL"),
    ("picks_entry_miss_mm", "REAL"),
    ("reachable", "INTEGER"),
    ("reasons", "TEXT"),
)
_COLUMNS = (
    "id, trainee, case_name, case_title, finished_utc, target_miss_mm, entry_miss_mm, angle_error_deg, time_s,"
    " picks, joint_angles_deg, " + ", ".join(name for name, _ in _SPLIT_COLUMNS)
)


@dataclass(frozen=True)
class Attempt:
    """One scored attempt.

    Attributes:
        trainee: who made it (free text, as typed).
        case_name: the case folder's name.  case_title: the case's title.
        finished_utc: ISO 8601 time the attempt was scored, UTC.
        score: the score.
        joint_angles_deg: the trainee's planned θ1…θ5, degrees (empty if no plan was made).
        id: the database row id (None before it is stored).
    """

    trainee: str
    case_name: str
    case_title: str
    finished_utc: str
    score: RehearsalScore
    joint_angles_deg: tuple[float, ...] = ()
    id: int | None = None


def default_database_path() -> Path:
    """``$PLANNER3D_REHEARSAL_DB``, else ``$XDG_DATA_HOME`` (or ~/.local/share) ``/planner3d/rehearsal.sqlite``."""
    override = os.environ.get(ENVIRONMENT_VARIABLE)
    if override:
        return Path(override)
    data_home = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data_home) / "planner3d" / "rehearsal.sqlite"


class AttemptHistory:
    """The attempt database at ``path``, created (with its parent folder) when the first attempt is stored.

    Opening checks the path at once but writes nothing: a viewer that never scores an attempt
    leaves no file behind.

    Args:
        path: the SQLite file (default ``default_database_path()``).
    """

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = Path(path) if path is not None else default_database_path()
        if self.path.exists():
            self._create()
            return
        folder = self.path.parent
        while not folder.exists():
            folder = folder.parent
        if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
            raise PlannerError(f"{self.path}: cannot open the rehearsal database ({folder} is not a writable folder)")

    def _create(self) -> None:
        """Make the file and its table if they are not there yet."""
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self._connect() as db:
                db.executescript(_SCHEMA)
                have = {row[1] for row in db.execute("PRAGMA table_info(attempts)")}
                for name, kind in _SPLIT_COLUMNS:
                    if name not in have:  # a schema-1 file: its rows stay, the new columns NULL
                        db.execute(f"ALTER TABLE attempts ADD COLUMN {name} {kind}")
                db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")
        except (OSError, sqlite3.Error) as exc:
            raise PlannerError(f"{self.path}: cannot open the rehearsal database ({exc})") from None

    def add(self, attempt: Attempt) -> Attempt:
        """Store an attempt; returns it with its row ``id``."""
        if not attempt.trainee.strip():
            raise PlannerError("a rehearsal attempt needs the trainee's name")
        s = attempt.score
        row = (
            attempt.trainee.strip(),
            attempt.case_name,
            attempt.case_title,
            attempt.finished_utc,
            s.target_miss_mm,
            s.entry_miss_mm,
            s.angle_error_deg,
            s.time_s,
            s.picks,
            json.dumps([float(v) for v in attempt.joint_angles_deg]),
            *(None if v != v else v for v in (s.floor_target_miss_mm, s.floor_entry_miss_mm)),
            *(None if v != v else v for v in (s.picks_target_miss_mm, s.picks_entry_miss_mm)),
            int(bool(s.reachable)),
            json.dumps(list(s.reasons)),
        )
        self._create()
        try:
            with self._connect() as db:
                names = _COLUMNS.removeprefix("id, ")
                cursor = db.execute(
                    f"INSERT INTO attempts ({names}) VALUES ({', '.join('?' * len(row))})",
                    row,
                )
                row_id = cursor.lastrowid
        except sqlite3.Error as exc:
            raise PlannerError(f"{self.path}: cannot store the attempt ({exc})") from None
        return Attempt(
            attempt.trainee.strip(),
            attempt.case_name,
            attempt.case_title,
            attempt.finished_utc,
            s,
            attempt.joint_angles_deg,
            row_id,
        )

    def attempts(self, trainee: str, case_name: str) -> list[Attempt]:
        """Every attempt of one trainee on one case, oldest first."""
        if not self.path.exists():
            return []
        self._create()  # migrates a schema-1 file
        try:
            with self._connect() as db:
                rows = db.execute(
                    f"SELECT {_COLUMNS} FROM attempts WHERE trainee = ? AND case_name = ? ORDER BY id",
                    (trainee.strip(), case_name),
                ).fetchall()
        except sqlite3.Error as exc:
            raise PlannerError(f"{self.path}: cannot read the attempts ({exc})") from None
        return [_attempt_of_row(r) for r in rows]

    @contextlib.contextmanager
    def _connect(self) -> Iterator[sqlite3.Connection]:
        """A connection that commits on success, rolls back on error, and is always closed."""
        db = sqlite3.connect(self.path, timeout=5.0)
        try:
            with db:
                yield db
        finally:
            db.close()


def _attempt_of_row(r: tuple) -> Attempt:
    """An attempt from a row selected as ``_COLUMNS``: NULL (a migrated schema-1 row) is unknown,
    left at ``RehearsalScore``'s default (NaN, reachable, no reasons)."""
    split = {name: value for (name, _), value in zip(_SPLIT_COLUMNS, r[11:]) if value is not None}
    if "reachable" in split:
        split["reachable"] = bool(split["reachable"])
    if "reasons" in split:
        split["reasons"] = tuple(json.loads(split["reasons"]))
    return Attempt(r[1], r[2], r[3], r[4], RehearsalScore(*r[5:10], **split), tuple(json.loads(r[10])), r[0])


@dataclass(frozen=True, eq=False)
class HistorySeries:
    """A trainee's attempts on one case as plot data, oldest first.

    Attributes:
        attempt: (N,) attempt numbers 1…N.  finished_utc: (N,) ISO 8601 times.
        elapsed_days: (N,) days since the first attempt (NaN where a time does not parse).
        target_miss_mm, entry_miss_mm, angle_error_deg, time_s: (N,) the scores (the misses NaN
            where the plan was not settable: it has no miss).
        picks_target_miss_mm, floor_target_miss_mm: (N,) the trainee's own part and the system's
            floor at the target (NaN where unknown or not settable).
        reachable: (N,) bool, whether each attempt's plan was settable.
    """

    attempt: np.ndarray
    finished_utc: tuple[str, ...]
    elapsed_days: np.ndarray
    target_miss_mm: np.ndarray
    entry_miss_mm: np.ndarray
    angle_error_deg: np.ndarray
    time_s: np.ndarray
    picks_target_miss_mm: np.ndarray
    floor_target_miss_mm: np.ndarray
    reachable: np.ndarray


def history_series(attempts: list[Attempt]) -> HistorySeries:
    """The plot data of attempts (``AttemptHistory.attempts``), in the order given (pure)."""
    times = []
    for a in attempts:
        try:
            times.append(datetime.fromisoformat(a.finished_utc.replace("Z", "+00:00")).timestamp())
        except ValueError:
            times.append(np.nan)
    t = np.array(times, dtype=np.float64)
    first = t[np.isfinite(t)][0] if np.isfinite(t).any() else np.nan
    reachable = np.array([bool(a.score.reachable) for a in attempts], dtype=bool)
    column = lambda name: np.array([getattr(a.score, name) for a in attempts], dtype=np.float64)
    settable = lambda name: np.where(reachable, column(name), np.nan)
    return HistorySeries(
        attempt=np.arange(1, len(attempts) + 1),
        finished_utc=tuple(a.finished_utc for a in attempts),
        elapsed_days=(t - first) / 86400.0,
        target_miss_mm=settable("target_miss_mm"),
        entry_miss_mm=settable("entry_miss_mm"),
        angle_error_deg=settable("angle_error_deg"),
        time_s=column("time_s"),
        picks_target_miss_mm=settable("picks_target_miss_mm"),
        floor_target_miss_mm=settable("floor_target_miss_mm"),
        reachable=reachable,
    )
