"""Reading untrusted files without a hang, a traceback or a blown memory: the primitives io uses.

A recorded case comes from a USB stick, another tool or a hand edit, so every file it names is
read the same careful way:

- only regular files: ``os.stat`` (following links) must say S_ISREG before anything is opened,
  and the file is opened with ``O_NONBLOCK`` (a FIFO swapped in after the check cannot block
  the open) and checked again with ``fstat`` on the open descriptor; FIFOs, devices, sockets and
  directories are refused by name;
- a size cap per kind of file (``SIZE_CAPS``): case.json 8 MiB, CSV marker files 1 MiB, arm
  descriptions (and other small JSON) 1 MiB, images 256 MiB (a 16-bit 8k x 8k frame is 128 MiB),
  other tools' calibration files 1 MiB, calibration cache entries 64 MiB;
- text must be UTF-8 (the refusal gives the line of the first bad byte);
- JSON is parsed with a bounded nesting depth (``MAX_JSON_DEPTH``, checked by a linear scan
  *before* ``json.loads`` recurses) and bounded numbers: integers of more than
  ``MAX_INT_DIGITS`` digits, the literals ``NaN``/``Infinity``/``-Infinity`` and floats that
  overflow to infinity are refused, naming the line and the field (the nearest key before it).

Every refusal is a ``PlannerError`` whose message starts with the file.
"""

from __future__ import annotations

import json
import os
import re
import stat
from pathlib import Path

from planner3d.errors import PlannerError

MiB = 1 << 20
#: Largest file read per kind, bytes.
SIZE_CAPS = {
    "case": 8 * MiB,
    "csv": 1 * MiB,
    "json": 1 * MiB,
    "image": 256 * MiB,
    "calibration": 1 * MiB,  # another tool's calibration file (MayaCam 2.0, DLT11: a few hundred bytes)
    "cache": 64 * MiB,  # a calibration cache entry (plain JSON: detections, cameras, the report)
}
#: Deepest JSON nesting accepted (case.json needs about 6; json.loads would recurse ~1000 deep).
MAX_JSON_DEPTH = 64
#: Longest integer literal accepted (a float holds about 1e308).
MAX_INT_DIGITS = 300

_FILE_TYPES = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO (named pipe)"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def _kind_of(mode: int) -> str:
    return next((name for test, name in _FILE_TYPES if test(mode)), "not a regular file")


def check_regular_file(path: str | Path, kind: str = "json") -> int:
    """Check that ``path`` is a regular file within the cap of ``kind``; its size in bytes.

    Raises:
        PlannerError: missing, not a regular file (FIFO, device, folder...), too large.
    """
    path = Path(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise PlannerError(f"{path}: file not found") from None
    except (OSError, ValueError) as exc:
        raise PlannerError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    _check_stat(path, st, kind)
    return st.st_size


def _check_stat(path: Path, st: os.stat_result, kind: str) -> None:
    if not stat.S_ISREG(st.st_mode):
        raise PlannerError(f"{path}: is {_kind_of(st.st_mode)}, not a regular file (refused)")
    cap = SIZE_CAPS[kind]
    if st.st_size > cap:
        raise PlannerError(
            f"{path}: {st.st_size} bytes is larger than the {cap // MiB} MiB allowed for this kind of file"
        )


def read_bytes(path: str | Path, kind: str = "json", limit: int | None = None) -> bytes:
    """The bytes of a regular file (the first ``limit`` bytes if given), refusing anything else.

    Args:
        path: the file.
        kind: a key of ``SIZE_CAPS`` ("case", "csv", "json", "image").
        limit: read at most this many bytes (e.g. a header), or None for the whole file.

    Raises:
        PlannerError: missing, not a regular file, larger than the cap, unreadable.
    """
    path = Path(path)
    check_regular_file(path, kind)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except (OSError, ValueError) as exc:
        raise PlannerError(f"{path}: cannot open ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        _check_stat(path, os.fstat(fd), kind)  # the file opened is the file checked
        want = SIZE_CAPS[kind] + 1 if limit is None else limit
        chunks, total = [], 0
        while total < want:
            chunk = os.read(fd, min(want - total, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
    except OSError as exc:
        raise PlannerError(f"{path}: cannot read ({exc.strerror})") from None
    finally:
        os.close(fd)
    data = b"".join(chunks)
    if limit is None and len(data) > SIZE_CAPS[kind]:
        raise PlannerError(f"{path}: larger than the {SIZE_CAPS[kind] // MiB} MiB allowed for this kind of file")
    return data


def read_text(path: str | Path, kind: str = "json") -> str:
    """A regular file's text, which must be UTF-8 (an optional BOM is dropped).

    Raises:
        PlannerError: as ``read_bytes``, or not UTF-8 (the line of the first bad byte is named).
    """
    data = read_bytes(path, kind)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise PlannerError(
            f"{path}, line {line}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})"
        ) from None


class _BadNumber(ValueError):
    def __init__(self, literal: str, reason: str):
        super().__init__(reason)
        self.literal, self.reason = literal, reason


def _parse_int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _BadNumber(
            text, f"an integer of {len(text.lstrip('-'))} digits is out of range (at most {MAX_INT_DIGITS})"
        )
    return int(text)


def _parse_float(text: str) -> float:
    value = float(text)
    if value in (float("inf"), float("-inf")):
        raise _BadNumber(text, f"the number {text[:40]} is out of range (overflows a float)")
    return value


def _parse_constant(text: str) -> float:
    raise _BadNumber(text, f"{text} is not a number JSON allows (a finite number is expected)")


#: A string (to its closing quote, or to the end if unterminated: never re-scanned) or a bracket.
_TOKENS = re.compile(r'"[^"\\]*(?:\\[\s\S][^"\\]*)*(?:"|\\?\Z)|[\[\]{}]')


def json_depth(text: str, limit: int = MAX_JSON_DEPTH) -> tuple[int, int | None]:
    """The deepest ``[``/``{`` nesting of a JSON text (brackets in strings ignored), in linear time.

    Returns:
        (depth, position): the deepest nesting and where it first went beyond ``limit`` (or None).
    """
    depth = deepest = 0
    beyond = None
    for match in _TOKENS.finditer(text):
        token = match.group()
        if token in "[{":
            depth += 1
            deepest = max(deepest, depth)
            if depth > limit and beyond is None:
                beyond = match.start()
        elif token in "]}":
            depth -= 1
    return deepest, beyond


def _field_before(text: str, position: int) -> str | None:
    keys = re.findall(r'"((?:[^"\\]|\\.){1,80})"\s*:', text[max(0, position - 4000) : position])
    return keys[-1] if keys else None


def _where(text: str, position: int) -> str:
    """``line N: field 'key':`` of a position in a JSON text (the nearest key before it)."""
    key = _field_before(text, position)
    return f"line {text.count(chr(10), 0, position) + 1}:" + (f" field {key!r}:" if key else "")


def parse_json(text: str, source: str | Path) -> object:
    """Parse JSON text with bounded depth and numbers (module docstring).

    Args:
        text: the JSON text.
        source: the file, for messages.

    Raises:
        PlannerError: invalid JSON, nested deeper than ``MAX_JSON_DEPTH``, an absurd number (the
            message gives the line and the field).
    """
    depth, beyond = json_depth(text)
    if beyond is not None:
        raise PlannerError(
            f"{source}, {_where(text, beyond)} JSON nested {depth} deep (at most {MAX_JSON_DEPTH} levels accepted)"
        )
    try:
        return json.loads(text, parse_int=_parse_int, parse_float=_parse_float, parse_constant=_parse_constant)
    except _BadNumber as exc:
        found = re.search(r"(?<![\w.])" + re.escape(exc.literal) + r"(?![\w.])", text)
        raise PlannerError(f"{source}, {_where(text, found.start() if found else 0)} {exc.reason}") from None
    except json.JSONDecodeError as exc:
        raise PlannerError(f"{source}: not valid JSON (line {exc.lineno}, column {exc.colno}: {exc.msg})") from None
    except (RecursionError, ValueError) as exc:  # defence in depth: the scan above bounds both
        raise PlannerError(f"{source}: not valid JSON ({exc})") from None


def read_json(path: str | Path, kind: str = "json") -> object:
    """A regular file's JSON (``read_text`` then ``parse_json``)."""
    return parse_json(read_text(path, kind), path)
