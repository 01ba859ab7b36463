"""The one JSON writer of every ``--json`` command: strict JSON, never ``NaN`` or ``Infinity``.

Python's ``json.dumps`` writes ``NaN``/``Infinity``/``-Infinity`` for non-finite floats, which no
JSON reader has to accept. ``dumps_strict`` writes each non-finite number as ``null`` and says so:
the field (a dotted path such as ``views.0deg.P[2][3]``) is appended to the object's top-level
``reasons`` list (created if absent), so a reader never takes a null for a value.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping

import numpy as np


def finite_or_null(value: object, path: str = "", nulled: list[str] | None = None) -> object:
    """``value`` as plain JSON types, every non-finite float replaced by None (its path in ``nulled``).

    Args:
        value: dicts, lists, tuples, numpy arrays and scalars, numbers, strings, bools, None.
        path: the dotted path of ``value`` (for ``nulled``).
        nulled: a list that receives the path of each replaced number.
    """
    nulled = nulled if nulled is not None else []
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool) or value is None or isinstance(value, (str, int)):
        return value
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        nulled.append(path or "(top level)")
        return None
    if isinstance(value, Mapping):
        return {str(k): finite_or_null(v, f"{path}.{k}" if path else str(k), nulled) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_or_null(v, f"{path}[{i}]", nulled) for i, v in enumerate(value)]
    raise TypeError(f"{path or 'value'}: {type(value).__name__} is not JSON")


def dumps_strict(data: object, indent: int | None = None) -> str:
    """JSON text of ``data``, non-finite numbers written as null and, for an object, named in its ``reasons``."""
    nulled: list[str] = []
    out = finite_or_null(data, "", nulled)
    if nulled and isinstance(out, dict):
        reasons = out.get("reasons") if isinstance(out.get("reasons"), list) else []
        out["reasons"] = reasons + [f"field {p!r} is not a finite number (written as null)" for p in nulled]
    return json.dumps(out, allow_nan=False, indent=indent)
