"""The arm description file (``assets/arm/*.json``, format ``planner3d-arm``), read as data.

The file carries the Denavit-Hartenberg table (thesis Table B.4), the joint limits, link sizes for
the meshes and a ``readout`` section (the joint potentiometers' calibration, read by the firmware
and the host's read-out code, not by this loader).
"""

from __future__ import annotations

import math
import os
import types
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.errors import PlannerError
from planner3d.paths import assets_dir
from planner3d.safe_files import read_json

FORMAT = "planner3d-arm"
VERSION = 1
N_JOINTS = 5
_DH_FIELDS = ("d_mm", "a_mm", "alpha_deg", "theta_offset_deg")


@dataclass(frozen=True, eq=False)
class ArmDescription:
    """A 5-joint revolute arm in DH form, T_i = Rot_z(θ_i + offset_i) Trans_z(d_i) Trans_x(a_i) Rot_x(α_i).

    Attributes:
        name: the arm's name from the file.
        joint_names: shape (5,), ``"theta1"``…``"theta5"`` (the DH joint variables a user sets).
        d_mm: shape (5,), DH offsets along z_{i-1}, mm.
        a_mm: shape (5,), DH lengths along x_i, mm.
        alpha_deg: shape (5,), DH twists about x_i, degrees.
        theta_offset_deg: shape (5,), constant added to each joint variable (90 for θ3), degrees.
        joint_limits_deg: shape (5, 2), [lower, upper] of each joint variable, degrees.
        links: read-only mapping of mesh sizes (mm, ``*_mm`` keys) used only for the URDF meshes.
        source: the file it was read from (for messages).
    """

    name: str
    joint_names: tuple[str, ...]
    d_mm: npt.NDArray[np.float64]
    a_mm: npt.NDArray[np.float64]
    alpha_deg: npt.NDArray[np.float64]
    theta_offset_deg: npt.NDArray[np.float64]
    joint_limits_deg: npt.NDArray[np.float64]
    links: Mapping[str, float]
    source: str = ""

    def link(self, key: str) -> float:
        """A mesh size from ``links`` (mm); PlannerError naming the file if absent."""
        try:
            return self.links[key]
        except KeyError:
            raise PlannerError(f"{self.source}: field 'links.{key}' is missing (expected a number > 0, mm)") from None


def prototype_arm_path() -> Path:
    """The bundled description of the thesis prototype (``assets/arm/prototype_arm.json``)."""
    return assets_dir() / "arm" / "prototype_arm.json"


def load_arm(path: str | Path | None = None) -> ArmDescription:
    """Read an arm description file.

    Args:
        path: the JSON file; None reads the bundled thesis prototype.

    Returns:
        The description, with every number checked finite and the limits ordered.

    Raises:
        PlannerError: unreadable file, bad JSON, wrong format/version, a missing or non-numeric
            field, not exactly 5 DH rows, a limit with lower > upper; the message gives the file
            and the field and says what was expected.
    """
    path = Path(path) if path is not None else prototype_arm_path()
    if not os.path.lexists(path):
        raise PlannerError(f"{path}: cannot read arm description (file not found)")
    data = read_json(path, "json")  # a regular file, size-capped, bounded JSON (safe_files)
    if not isinstance(data, dict):
        raise PlannerError(f"{path}: expected a JSON object at the top level")
    if data.get("format") != FORMAT:
        raise PlannerError(f"{path}: field 'format' must be {FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != VERSION:
        raise PlannerError(f"{path}: field 'version' must be {VERSION}, got {data.get('version')!r}")
    names, table = _dh_table(data.get("dh"), path)
    return ArmDescription(
        name=str(data.get("name", path.stem)),
        joint_names=names,
        d_mm=table[:, 0],
        a_mm=table[:, 1],
        alpha_deg=table[:, 2],
        theta_offset_deg=table[:, 3],
        joint_limits_deg=_limits(data.get("joint_limits_deg"), path),
        links=_links(data.get("links"), path),
        source=str(path),
    )


def _number(value: object, field: str, path: Path) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PlannerError(f"{path}: field {field!r} must be a finite number, got {value!r}")
    return float(value)


def _dh_table(rows: object, path: Path) -> tuple[tuple[str, ...], npt.NDArray[np.float64]]:
    if not isinstance(rows, list) or len(rows) != N_JOINTS:
        got = f"{len(rows)} rows" if isinstance(rows, list) else repr(rows)
        raise PlannerError(f"{path}: field 'dh' must be a list of {N_JOINTS} rows (one per joint), got {got}")
    names, table = [], []
    for i, row in enumerate(rows):
        if not isinstance(row, dict):
            raise PlannerError(f"{path}: field 'dh[{i}]' must be an object with {', '.join(_DH_FIELDS)}")
        names.append(str(row.get("joint", f"theta{i + 1}")))
        table.append([_number(row.get(f), f"dh[{i}].{f}", path) for f in _DH_FIELDS])
    return tuple(names), np.array(table, dtype=np.float64)


def _limits(limits: object, path: Path) -> npt.NDArray[np.float64]:
    if not isinstance(limits, list) or len(limits) != N_JOINTS:
        raise PlannerError(f"{path}: field 'joint_limits_deg' must be {N_JOINTS} [lower, upper] pairs, got {limits!r}")
    out = np.empty((N_JOINTS, 2))
    for i, pair in enumerate(limits):
        if not isinstance(pair, list) or len(pair) != 2:
            raise PlannerError(f"{path}: field 'joint_limits_deg[{i}]' must be [lower, upper], got {pair!r}")
        out[i] = [_number(v, f"joint_limits_deg[{i}]", path) for v in pair]
        if out[i, 0] > out[i, 1]:
            raise PlannerError(f"{path}: field 'joint_limits_deg[{i}]' must have lower <= upper, got {pair!r}")
    return out


def _links(links: object, path: Path) -> Mapping[str, float]:
    if not isinstance(links, dict):
        raise PlannerError(f"{path}: field 'links' must be an object of mesh sizes in mm")
    sizes = {}
    for key, value in links.items():
        if key == "comment":
            continue
        sizes[key] = _number(value, f"links.{key}", path)
        if sizes[key] <= 0:
            raise PlannerError(f"{path}: field 'links.{key}' must be > 0 mm, got {value!r}")
    return types.MappingProxyType(sizes)
