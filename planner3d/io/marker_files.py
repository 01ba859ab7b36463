"""Marker files: the calibration object's CMM file and the wrist-marker file (``assets/hardware``).

Both are CSV with ``#`` comment lines and a header naming at least ``id``, ``x_mm``, ``y_mm``,
``z_mm`` and ``diameter_mm``; the calibration object adds ``level``, the wrist markers ``line``.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from planner3d.errors import PlannerError
from planner3d.geometry.markers import MarkerSet

_REQUIRED = ("id", "x_mm", "y_mm", "z_mm", "diameter_mm")


def read_marker_file(path: str | Path, group_column: str | None = None) -> MarkerSet:
    """Read a marker CSV file.

    Args:
        path: the CSV file.
        group_column: ``"level"``, ``"line"`` or None: a column that must be present and is kept in
            ``groups``; other columns beyond the required ones are ignored.

    Raises:
        PlannerError: missing file, missing column, a non-numeric or non-finite value, a duplicate
            id, a non-positive diameter, or no rows; the message gives the file, line and field.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise PlannerError(f"{path}: cannot read marker file ({exc.strerror})") from None
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise PlannerError(f"{path}: no header and no markers")
    reader = csv.DictReader([ln for _, ln in lines], skipinitialspace=True)
    needed = _REQUIRED + ((group_column,) if group_column else ())
    missing = [c for c in needed if c not in (reader.fieldnames or [])]
    if missing:
        raise PlannerError(f"{path}: header lacks column(s) {', '.join(missing)} (expected {', '.join(needed)})")
    ids, rows, groups = [], [], []
    for (line_no, _), row in zip(lines[1:], reader):
        ids.append(_field(row, "id", path, line_no))
        rows.append([_number(row, c, path, line_no) for c in ("x_mm", "y_mm", "z_mm", "diameter_mm")])
        groups.append(_field(row, group_column, path, line_no) if group_column else "")
    if not ids:
        raise PlannerError(f"{path}: the file has a header but no markers")
    duplicates = sorted({i for i in ids if ids.count(i) > 1})
    if duplicates:
        raise PlannerError(f"{path}: duplicate marker id(s) {', '.join(duplicates)}")
    table = np.array(rows, dtype=np.float64)
    bad = np.flatnonzero(table[:, 3] <= 0)
    if bad.size:
        raise PlannerError(f"{path}: marker {ids[bad[0]]}: diameter_mm must be > 0, got {table[bad[0], 3]}")
    return MarkerSet(tuple(ids), table[:, :3], table[:, 3], tuple(groups), str(path))


def _field(row: dict, column: str, path: Path, line_no: int) -> str:
    value = (row.get(column) or "").strip()
    if not value:
        raise PlannerError(f"{path}, line {line_no}: field {column!r} is empty")
    return value


def _number(row: dict, column: str, path: Path, line_no: int) -> float:
    text = _field(row, column, path, line_no)
    try:
        value = float(text)
    except ValueError:
        raise PlannerError(f"{path}, line {line_no}: field {column!r} must be a number, got {text!r}") from None
    if not np.isfinite(value):
        raise PlannerError(f"{path}, line {line_no}: field {column!r} must be finite, got {text!r}")
    return value


def read_calibration_object(path: str | Path) -> MarkerSet:
    """The calibration object's CMM file (world frame, mm); groups are the perspex levels."""
    return read_marker_file(path, group_column="level")


def read_wrist_markers(path: str | Path) -> MarkerSet:
    """The wrist-marker file (wrist frame = DH frame 5, mm); groups are the lines l1 / l2."""
    return read_marker_file(path, group_column="line")
