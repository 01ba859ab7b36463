"""Marker files: the calibration object's CMM file and the wrist-marker file (``assets/hardware``).

Both are CSV with ``#`` comment lines and a header naming at least ``id``, ``x_mm``, ``y_mm``,
``z_mm`` and ``diameter_mm``; the calibration object adds ``level``, the wrist markers ``line``.
"""

from __future__ import annotations

import csv
import re
from collections import Counter
from itertools import combinations
from pathlib import Path

import numpy as np

from planner3d.errors import PlannerError
from planner3d.geometry.markers import MarkerSet
from planner3d.safe_files import read_text

_REQUIRED = ("id", "x_mm", "y_mm", "z_mm", "diameter_mm")
#: Largest coordinate or diameter accepted, mm (an object or a wrist is well under a metre).
MAX_MM = 10_000.0
_CONTROL = re.compile("[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]")


#: Wrist markers closer to one line than this (RMS) define no frame, mm.
MIN_OFF_LINE_MM = 0.5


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
    text = read_text(path, "csv")  # a regular file, at most 1 MiB, UTF-8 (else the line is named)
    control = _CONTROL.search(text)
    if control:
        line = text.count("\n", 0, control.start()) + 1
        raise PlannerError(f"{path}, line {line}: not CSV text (control character 0x{ord(control.group()):02x})")
    lines = [(n, ln) for n, ln in enumerate(text.splitlines(), 1) if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise PlannerError(f"{path}: no header and no markers")
    reader = csv.DictReader([ln for _, ln in lines], skipinitialspace=True)
    needed = _REQUIRED + ((group_column,) if group_column else ())
    try:
        missing = [c for c in needed if c not in (reader.fieldnames or [])]
    except csv.Error as exc:
        raise PlannerError(f"{path}, line {lines[0][0]}: not a CSV header ({exc})") from None
    if missing:
        raise PlannerError(f"{path}: header lacks column(s) {', '.join(missing)} (expected {', '.join(needed)})")
    ids, rows, groups = [], [], []
    row_iter = iter(reader)
    for line_no, _ in lines[1:]:
        try:
            row = next(row_iter)
        except StopIteration:
            break
        except csv.Error as exc:  # a NUL byte, a field over the csv module's size limit
            raise PlannerError(f"{path}, line {line_no}: not a CSV row ({exc})") from None
        ids.append(_field(row, "id", path, line_no))
        rows.append([_number(row, c, path, line_no) for c in ("x_mm", "y_mm", "z_mm", "diameter_mm")])
        groups.append(_field(row, group_column, path, line_no) if group_column else "")
    if not ids:
        raise PlannerError(f"{path}: the file has a header but no markers")
    duplicates = sorted(i for i, n in Counter(ids).items() if n > 1)
    if duplicates:
        raise PlannerError(f"{path}: duplicate marker id(s) {', '.join(duplicates)}")
    table = np.array(rows, dtype=np.float64)
    bad = np.flatnonzero(table[:, 3] <= 0)
    if bad.size:
        raise PlannerError(f"{path}: marker {ids[bad[0]]}: diameter_mm must be > 0, got {table[bad[0], 3]}")
    return MarkerSet(tuple(ids), table[:, :3], table[:, 3], tuple(groups), str(path))


def _field(row: dict, column: str, path: Path, line_no: int) -> str:
    value = row.get(column) or ""
    if not isinstance(value, str):  # DictReader puts a short row's missing fields as None, extras as a list
        value = ""
    value = value.strip()
    if not value:
        raise PlannerError(f"{path}, line {line_no}: field {column!r} is empty")
    return value


def _number(row: dict, column: str, path: Path, line_no: int) -> float:
    text = _field(row, column, path, line_no)
    try:
        value = float(text)
    except ValueError:
        raise PlannerError(f"{path}, line {line_no}: field {column!r} must be a number, got {text!r}") from None
    if not np.isfinite(value) or abs(value) > MAX_MM:
        raise PlannerError(
            f"{path}, line {line_no}: field {column!r} must be a finite number within ±{MAX_MM:g} mm, got {text[:40]!r}"
        )
    return value


def read_calibration_object(path: str | Path) -> MarkerSet:
    """The calibration object's CMM file (world frame, mm); groups are the perspex levels."""
    return read_marker_file(path, group_column="level")


def _off_line_mm(points: np.ndarray) -> float:
    """RMS distance of ``points`` (N, 3) from their best-fit line, mm."""
    centred = points - points.mean(axis=0)
    spread = np.linalg.svd(centred, compute_uv=False) if len(points) >= 2 else np.zeros(1)
    return float(spread[1]) / np.sqrt(len(points)) if len(spread) > 1 else 0.0


def read_wrist_markers(path: str | Path) -> MarkerSet:
    """The wrist-marker file (wrist frame, mm); refused if its markers lie on one line (no frame),
    or if any three of them do (a marker missed in an image leaves the other three to fix the
    frame: ``detection.wrist_markers`` fits them alone)."""
    markers = read_marker_file(path, group_column="line")
    off_line = _off_line_mm(markers.centres_mm)
    if off_line < MIN_OFF_LINE_MM:
        raise PlannerError(
            f"{path}: the markers {', '.join(markers.ids)} are collinear (RMS {off_line:.3g} mm off one line): "
            "the wrist frame needs markers off a line"
        )
    if len(markers) > 3:
        for triple in combinations(range(len(markers)), 3):
            off_line = _off_line_mm(markers.centres_mm[list(triple)])
            if off_line < MIN_OFF_LINE_MM:
                ids = ", ".join(markers.ids[k] for k in triple)
                raise PlannerError(
                    f"{path}: field 'x_mm, y_mm, z_mm': the markers {ids} are collinear (RMS {off_line:.3g} mm off "
                    "one line): expected every three markers off a line (with one marker missed in an image, the "
                    "other three fix the wrist frame)"
                )
    return markers
