"""A distortion block as written in JSON (the form ``calibrate --json`` prints), checked field by field.

``geometry.distortion.model_from_dict`` rebuilds a model from a trusted ``to_dict`` form; a block
read from a case or a cache is checked here first, so that a centre ``"ab"``, a centre of three
numbers or ``radial_k1_k2_k3`` with two values is refused by its field name at once, never a
TypeError deep in the planner.
"""

from __future__ import annotations

import math

from planner3d.errors import PlannerError
from planner3d.geometry.distortion import DistortionModel, model_from_dict

#: Pixel positions and sizes, px; dimensionless coefficients; the most control points of a spline.
MAX_PX = 1e6
MAX_COEFFICIENT = 1e3
MAX_CONTROL_POINTS = 10_000

_SCALAR, _PAIR = "a number", "a list of 2 numbers"
#: model -> field -> (what, length or None for one number, (low, high)).
_FIELDS: dict[str, dict[str, tuple[int | None, tuple[float, float]]]] = {
    "thesis_radial": {
        "centre_px": (2, (-MAX_PX, MAX_PX)),
        "k1_per_px": (None, (-1.0, 1.0)),
        "k2_per_px2": (None, (-1.0, 1.0)),
    },
    "intensifier": {
        "centre_px": (2, (-MAX_PX, MAX_PX)),
        "radius_px": (None, (1e-3, MAX_PX)),
        "radial_k1_k2_k3": (3, (-MAX_COEFFICIENT, MAX_COEFFICIENT)),
        "s_curve_rad_s1_s2": (2, (-MAX_COEFFICIENT, MAX_COEFFICIENT)),
        "tangential_px_p1_p2": (2, (-MAX_PX, MAX_PX)),
    },
    "local_spline": {
        "origin_px": (2, (-MAX_PX, MAX_PX)),
        "scale_px": (None, (1e-3, MAX_PX)),
        "smoothing": (None, (0.0, 1e12)),
        "loo_rms_px": (None, (0.0, MAX_PX)),
        "loo_rms_base_px": (None, (0.0, MAX_PX)),
    },
}
#: local_spline rows: field -> number of rows (None: as many as control points), each [x, y].
_ROWS = {"control_points_px": None, "weights_px": None, "affine_px": 3}


def _number(value: object, low: float, high: float) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value)) and low <= float(value) <= high
    except OverflowError:
        return False


def distortion_problems(data: object, where: str = "distortion") -> list[tuple[str, str]]:
    """Every field of a distortion block that is missing or not what its model needs: (field, reason)."""
    if not isinstance(data, dict):
        return [(where, f"must be an object in the form `calibrate --json` prints, got {str(data)[:60]!r}")]
    model = data.get("model")
    if model not in _FIELDS:
        return [(f"{where}.model", f"must be one of {', '.join(_FIELDS)}, got {str(model)[:60]!r}")]
    problems = []
    for key, (length, (low, high)) in _FIELDS[model].items():
        value, name = data.get(key), f"{where}.{key}"
        if length is None:
            if not _number(value, low, high):
                problems.append((name, f"must be {_SCALAR} in [{low:g}, {high:g}], got {str(value)[:60]!r}"))
        elif not (isinstance(value, list) and len(value) == length and all(_number(v, low, high) for v in value)):
            what = _PAIR if length == 2 else f"a list of {length} numbers"
            problems.append((name, f"must be {what}, each in [{low:g}, {high:g}], got {str(value)[:60]!r}"))
    if model == "local_spline":
        base = data.get("base")
        if isinstance(base, dict) and base.get("model") == "local_spline":
            problems.append((f"{where}.base", "must be a parametric model, not another local_spline"))
        else:
            problems += distortion_problems(base, f"{where}.base")
        problems += _rows_problems(data, where)
    return problems


def _rows_problems(data: dict, where: str) -> list[tuple[str, str]]:
    problems = []
    points = data.get("control_points_px")
    n = len(points) if isinstance(points, list) else -1
    for key, rows in _ROWS.items():
        value, want = data.get(key), rows if rows is not None else n
        ok = (
            isinstance(value, list)
            and len(value) == want
            and 0 <= len(value) <= MAX_CONTROL_POINTS
            and all(isinstance(r, list) and len(r) == 2 and all(_number(v, -MAX_PX, MAX_PX) for v in r) for r in value)
        )
        if not ok:
            count = f"{want}" if want >= 0 else "N"
            problems.append(
                (
                    f"{where}.{key}",
                    f"must be {count} rows [x, y] of numbers within ±{MAX_PX:g} (one per control point), "
                    f"got {str(value)[:60]!r}",
                )
            )
    return problems


def read_distortion_block(data: object, where: str = "distortion") -> DistortionModel:
    """The model of a checked distortion block.

    Raises:
        PlannerError: every bad field, named ("field 'distortion.centre_px': must be ...").
    """
    problems = distortion_problems(data, where)
    if problems:
        raise PlannerError("; ".join(f"field {name!r}: {reason}" for name, reason in problems))
    return model_from_dict(data)
