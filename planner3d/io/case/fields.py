"""The field rules of ``case.json``: the format's constants and ranges, the problem collector, and the
parsers of one field (numbers, vectors, pixels, paths inside the case folder, arrays) that every
block of a case (and ``workflow.verify``'s) is read with."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from planner3d.arm.description import N_JOINTS
from planner3d.errors import PlannerError
from planner3d.safe_files import read_json

FORMAT = "planner3d-case"
VERSION = 1
CASE_FILE = "case.json"
IMAGE_KINDS = ("calibration", "target")
#: Sane ranges of the numbers of a case (beyond them a value is a typo or an attack, never data).
#: Joint angles: two turns either way at most (the arm's own joint limits are checked when planning).
JOINT_ANGLE_RANGE_DEG = (-720.0, 720.0)
#: One read-out count: [0.0001, 45] degrees (a 10-bit pot counts 0.26°; the arm's read-out is checked when planning).
JOINT_STEP_RANGE_DEG = (1e-4, 45.0)
GYRO_OFFSET_RANGE_MM = (0.0, 2000.0)
#: Source-to-image and source-to-isocentre distances, mm; detector pixel size, mm.
SID_RANGE_MM = (10.0, 10000.0)
PIXEL_SIZE_RANGE_MM = (0.001, 10.0)
ORBITAL_RANGE_DEG = (-360.0, 360.0)
LATERAL_RANGE_MM = (-5000.0, 5000.0)
#: Picks: raw pixels, within a million pixels of the image (then checked against its size).
PIXEL_RANGE_PX = (-1e6, 1e6)
#: Any other number of a case (ground truth, P matrices): magnitude at most 1e12.
MAX_MAGNITUDE = 1e12
MAX_IMAGE_SIDE_PX = 100_000
MAX_VIEWS = 16

#: The largest ``gyro_offset_range_mm`` accepted: beyond it the gyro-centre could leave the
#: needle guide's travel before the entry (an assumption of the set-up, mm).
MAX_GYRO_OFFSET_RANGE_MM = 50.0


_TRUTH_ARRAYS = {
    "calibration_P": (3, 4),
    "target_P": (3, 4),
    "sphere_centres_px": (-1, 2),
    "sphere_blob_centres_px": (-1, 2),
    "marker_centres_px": (-1, 2),
    "marker_blob_centres_px": (-1, 2),
    "entry_px": (2,),
    "target_px": (2,),
}


_TRUTH_KEYS = {"entry_world_mm", "target_world_mm", "joint_angles_deg", "T_world_base", "views", "scene", "plan"}


class _Problems:
    """Collects every problem found while reading a case (file: field: reason)."""

    def __init__(self, where: str):
        self.where = where
        self.items: list[str] = []

    def add(self, field_name: str, reason: str, where: str | None = None) -> None:
        if len(reason) > 400:  # a huge value quoted back is no help
            reason = reason[:400] + "…"
        self.items.append(f"{where or self.where}: field {field_name[:200]!r}: {reason}")


#: The problem collector the public field parsers below report into (``add(field, reason)``,
#: ``items``): other blocks of ``case.json`` (``workflow.verify``) are parsed with the same rules.
FieldProblems = _Problems


def load_case_json(folder: str | Path) -> dict:
    """The raw ``case.json`` object of a folder (no validation beyond JSON).

    Raises:
        PlannerError: missing folder or file, invalid JSON, not an object.
    """
    path = Path(folder) / CASE_FILE
    if not os.path.lexists(path):
        raise PlannerError(f"{path}: not found (a case folder holds a {CASE_FILE})")
    data = read_json(path, "case")  # regular file, size cap, bounded depth and numbers
    if not isinstance(data, dict):
        raise PlannerError(f"{path}: expected a JSON object at the top level, got {type(data).__name__}")
    return data


def _is_number(value: object, low: float = -MAX_MAGNITUDE, high: float = MAX_MAGNITUDE) -> bool:
    """A JSON number (not a bool), finite, within [low, high] (a huge int is out of range, not an error)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        number = float(value)
    except OverflowError:
        return False
    return math.isfinite(number) and low <= number <= high


def _relative_path(value: object, name: str, folder: Path, p: _Problems) -> str | None:
    """A path inside the case folder (checked lexically and after resolving links)."""
    if not isinstance(value, str) or not value:
        p.add(name, f"must be a file name relative to the case folder, got {value!r}")
        return None
    if "\0" in value or len(value) > 1024:
        p.add(name, f"must be a file name relative to the case folder, got {value[:80]!r}")
        return None
    rel = Path(value)
    try:
        root = folder.resolve()
        inside = not rel.is_absolute() and ".." not in rel.parts and (root / rel).resolve().is_relative_to(root)
    except (OSError, RuntimeError, ValueError) as exc:  # a link loop, a name too long
        p.add(name, f"path {value!r} cannot be resolved ({getattr(exc, 'strerror', None) or exc})")
        return None
    if not inside:
        p.add(name, f"path {value!r} leaves the case folder (paths must stay inside it)")
        return None
    return value


def _vector(
    value,
    n: int,
    name: str,
    p: _Problems,
    required: bool,
    positive: bool = False,
    limits: tuple[float, float] = (-MAX_MAGNITUDE, MAX_MAGNITUDE),
):
    if value is None:
        if required:
            p.add(name, f"missing (expected {n} numbers)")
        return None
    if not isinstance(value, list) or len(value) != n:
        got = f"{len(value)} values" if isinstance(value, list) else repr(value)
        p.add(name, f"must be a list of {n} numbers (θ1…θ5), got {got}")
        return None
    if not all(_is_number(v, *limits) and (v > 0 or not positive) for v in value):
        bounds = f"{'> 0, ' if positive else ''}in [{limits[0]:g}, {limits[1]:g}]"
        p.add(name, f"must hold {n} finite numbers {bounds} (degrees), got {value!r}")
        return None
    return tuple(float(v) for v in value)


def _pixel(value: object, name: str, p: _Problems) -> tuple[float, float] | None:
    if isinstance(value, list) and len(value) == 2 and all(_is_number(v, *PIXEL_RANGE_PX) for v in value):
        return (float(value[0]), float(value[1]))
    p.add(name, f"must be a pixel [x, y] of two finite numbers within ±{PIXEL_RANGE_PX[1]:g} px, got {value!r}")
    return None


def parse_per_view(
    value: object, where: str, view_names: list[str], p: _Problems, required: str | None = None
) -> dict | None:
    """A JSON object keyed by view name: its entries that name a view of the case.

    Args:
        value: the JSON value.
        where: its field name for messages (``selections``).
        view_names: the case's views (none known: every name is taken).
        p: collects the problems (not an object; a name that is no view; a view left out).
        required: what every view must have (``"verify image"``), or None if views may be left out.

    Returns:
        view name -> the raw entry, or None if ``value`` is not an object.
    """
    if not isinstance(value, dict):
        p.add(where or "(top level)", f"must be an object keyed by view name, got {value!r}")
        return None
    listed = ", ".join(sorted(view_names))
    for name in view_names if required else ():
        if name not in value:
            p.add(where, f"no {required} for view {name!r} (views: {listed})")
    out = {}
    for name, entry in value.items():
        if view_names and name not in view_names:
            p.add(f"{where}.{name}" if where else name, f"names no view of the case (views: {listed})")
            continue
        out[name] = entry
    return out


def parse_image_path(value: object, name: str, folder: Path, p: _Problems) -> str | None:
    """An image file inside the case folder (``_relative_path``) that exists.

    Returns:
        the path as written (relative to ``folder``), or None (the problem recorded in ``p``).
    """
    path = _relative_path(value, name, folder, p)
    if path is not None and not (folder / path).is_file():
        p.add(name, f"file {value!r} not found in the case folder")
        return None
    return path


def parse_joint_angles(value: object, name: str, p: _Problems, required: bool = True) -> tuple[float, ...] | None:
    """θ1…θ5 in degrees: a list of ``N_JOINTS`` finite numbers (None if absent and not required)."""
    return _vector(value, N_JOINTS, name, p, required=required)


def _array(value: object, shape: tuple[int, ...], name: str, p: _Problems) -> np.ndarray | None:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        arr = None
    ok = (
        arr is not None
        and arr.ndim == len(shape)
        and all(s == -1 or s == t for s, t in zip(shape, arr.shape))
        and np.all(np.isfinite(arr))
        and np.all(np.abs(arr) <= MAX_MAGNITUDE)
    )
    if not ok:
        want = " x ".join("N" if s == -1 else str(s) for s in shape)
        p.add(name, f"must be a {want} array of finite numbers, got {str(value)[:60]!r}")
        return None
    return arr
