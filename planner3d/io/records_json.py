"""Frozen records as plain JSON data and back, driven by the record's declared field types.

``to_plain(record)`` writes a dataclass as a JSON object of its fields, recursively: numpy arrays
as ``{"shape": [...], "values": [...]}`` (row-major, NaN written as null), tuples and lists as
lists, str-keyed dicts as objects, a distortion model as its ``to_dict`` form. ``from_plain(cls,
data)`` rebuilds a ``cls`` from such data by walking ``cls``'s own type hints: the class of every
value comes from the code, never from the data (no class or function is named in a file, so a
file can hold numbers and strings, never objects to construct). A value that does not fit its
declared type is refused with its dotted field path. New fields of a record are carried without
changes here; a field whose type this module does not know is refused loudly (a TypeError when
writing: a programming error, not bad input).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping

import numpy as np

from planner3d.errors import PlannerError
from planner3d.geometry.distortion import DistortionModel
from planner3d.io.distortion_block import read_distortion_block

#: Most dimensions of an array in a record.
MAX_NDIM = 4


def to_plain(value: object, hint: object | None = None) -> object:
    """``value`` (of declared type ``hint``, or a dataclass instance) as plain JSON data."""
    if hint is None:
        if not dataclasses.is_dataclass(value):
            raise TypeError(f"to_plain needs a dataclass instance or a type hint, got {type(value).__name__}")
        hint = type(value)
    return _encode(value, hint, "")


def from_plain(cls: type, data: object, where: str = "") -> object:
    """A ``cls`` rebuilt from ``to_plain`` data.

    Raises:
        PlannerError: a field missing, unknown, or not of its declared type (its dotted path named).
    """
    return _decode(data, cls, where)


def _union_args(hint: object) -> tuple | None:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return typing.get_args(hint)
    return None


def _array_dtype(hint: object) -> np.dtype | None:
    """The dtype of an ``npt.NDArray[...]`` / ``np.ndarray`` hint, or None if ``hint`` is no array."""
    if hint is np.ndarray:
        return np.dtype(np.float64)
    if typing.get_origin(hint) is not np.ndarray:
        return None
    args = typing.get_args(hint)
    scalar = typing.get_args(args[1])[0] if len(args) == 2 and typing.get_args(args[1]) else np.float64
    return np.dtype(scalar)


def _hints(cls: type) -> dict[str, object]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _encode(value: object, hint: object, where: str) -> object:
    args = _union_args(hint)
    if args is not None:
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _encode(value, inner, where)
    if value is None:
        return None  # a field declared without None whose default is None (checked when read)
    dtype = _array_dtype(hint)
    if dtype is not None:
        array = np.asarray(value, dtype=dtype)
        flat = array.reshape(-1).tolist()
        if dtype.kind == "f":
            flat = [v if math.isfinite(v) else None for v in flat]
        return {"shape": list(array.shape), "values": flat}
    if hint is DistortionModel:
        return value.to_dict()
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return {name: _encode(getattr(value, name), h, f"{where}.{name}") for name, h in _hints(hint).items()}
    origin, items = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:
        hints = [items[0]] * len(value) if len(items) == 2 and items[1] is Ellipsis else items
        return [_encode(v, h, f"{where}[{i}]") for i, (v, h) in enumerate(zip(value, hints, strict=True))]
    if origin is list:
        return [_encode(v, items[0], f"{where}[{i}]") for i, v in enumerate(value)]
    if origin in (dict, Mapping):
        return {str(k): _encode(v, items[1], f"{where}.{k}") for k, v in value.items()}
    if hint is float:
        number = float(value)
        return number if math.isfinite(number) else None
    if hint in (int, bool, str):
        return hint(value)
    raise TypeError(f"{where or 'record'}: type {hint!r} cannot be written as plain JSON")


def _refuse(where: str, expected: str, data: object) -> PlannerError:
    shown = repr(data)
    return PlannerError(f"field {where or '(top level)'!r}: expected {expected}, got {shown[:80]}")


def _decode(data: object, hint: object, where: str) -> object:
    args = _union_args(hint)
    if args is not None:
        if data is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _decode(data, inner, where)
    dtype = _array_dtype(hint)
    if dtype is not None:
        return _decode_array(data, dtype, where)
    if hint is DistortionModel:
        return read_distortion_block(data, where)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _decode_record(data, hint, where)
    origin, items = typing.get_origin(hint), typing.get_args(hint)
    if origin in (tuple, list):
        if not isinstance(data, list):
            raise _refuse(where, "a list", data)
        if origin is tuple and not (len(items) == 2 and items[1] is Ellipsis):
            if len(data) != len(items):
                raise _refuse(where, f"a list of {len(items)} values", data)
            hints = items
        else:
            hints = [items[0]] * len(data)
        values = [_decode(v, h, f"{where}[{i}]") for i, (v, h) in enumerate(zip(data, hints))]
        return tuple(values) if origin is tuple else values
    if origin in (dict, Mapping):
        if not isinstance(data, dict):
            raise _refuse(where, "an object", data)
        return {k: _decode(v, items[1], f"{where}.{k}") for k, v in data.items()}
    if hint is float:
        if data is None:
            return math.nan
        if isinstance(data, bool) or not isinstance(data, (int, float)):
            raise _refuse(where, "a number", data)
        return float(data)
    if hint is int:
        if isinstance(data, bool) or not isinstance(data, int):
            raise _refuse(where, "a whole number", data)
        return data
    if hint is bool:
        if not isinstance(data, bool):
            raise _refuse(where, "true or false", data)
        return data
    if hint is str:
        if not isinstance(data, str):
            raise _refuse(where, "a string", data)
        return data
    raise PlannerError(f"field {where!r}: type {hint!r} cannot be read from plain JSON")


def _decode_record(data: object, cls: type, where: str) -> object:
    if not isinstance(data, dict):
        raise _refuse(where, f"an object (a {cls.__name__})", data)
    hints = _hints(cls)
    unknown = sorted(set(data) - set(hints))
    missing = sorted(set(hints) - set(data))
    if unknown or missing:
        raise PlannerError(
            f"field {where or '(top level)'!r}: a {cls.__name__} has the fields {', '.join(hints)}"
            + (f"; unknown: {', '.join(map(str, unknown))[:200]}" if unknown else "")
            + (f"; missing: {', '.join(missing)}" if missing else "")
        )
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    values = {}
    for name, h in hints.items():
        path = f"{where}.{name}" if where else name
        values[name] = None if data[name] is None and defaults[name] is None else _decode(data[name], h, path)
    try:
        return cls(**values)
    except (TypeError, ValueError, PlannerError) as exc:
        raise PlannerError(f"field {where or '(top level)'!r}: not a valid {cls.__name__} ({exc})") from None


def _decode_array(data: object, dtype: np.dtype, where: str) -> np.ndarray:
    if not isinstance(data, dict) or set(data) != {"shape", "values"}:
        raise _refuse(where, 'an array {"shape": [...], "values": [...]}', data)
    shape, values = data["shape"], data["values"]
    if (
        not isinstance(shape, list)
        or len(shape) > MAX_NDIM
        or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)
        or not isinstance(values, list)
        or math.prod(shape) != len(values)
    ):
        raise _refuse(where, f"an array whose shape (at most {MAX_NDIM} sizes) matches its values", shape)
    if dtype.kind == "f":
        ok = all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)) for v in values)
        values = [math.nan if v is None else v for v in values]
    elif dtype.kind == "b":
        ok = all(isinstance(v, bool) for v in values)
    elif dtype.kind in "iu":
        ok = all(isinstance(v, int) and not isinstance(v, bool) and abs(v) < 2**62 for v in values)
    else:
        ok = all(isinstance(v, str) for v in values)
    if not ok:
        raise _refuse(where, f"array values of type {dtype.name}", values[:4])
    return np.asarray(values, dtype=dtype).reshape(shape)
