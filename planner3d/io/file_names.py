"""Names of files the planner makes from what it read (a view's name): one plain file name each.

A view name comes from a case (``"../../E04-ESCAPED"``, ``"/etc/x"``): ``safe_stem`` makes it a
plain file name (no folder part, no ``..``, nothing absolute) so that a file named after it stays
in the folder the user gave, and ``file_in`` checks a generated name once more before writing.
"""

from __future__ import annotations

import re
from pathlib import Path

from planner3d.errors import PlannerError

#: Characters a generated file name keeps (others become ``_``).
_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]")
MAX_STEM = 100


def safe_stem(name: str) -> str:
    """``name`` as one plain file name (view names come from the case: "../../x" or "/abs" stay here).

    Every character but letters, digits and ``._+-`` becomes ``_``; a leading dot becomes ``_``
    (no hidden file, no ``..``); empty or over-long names are shortened or made ``view``.
    """
    stem = _UNSAFE.sub("_", name)[:MAX_STEM]
    if stem.startswith("."):
        stem = "_" + stem[1:]
    return stem or "view"


def file_in(folder: str | Path, name: str) -> Path:
    """``folder / name`` once checked to stay directly in ``folder`` (a generated name, ``safe_stem``'d).

    Raises:
        PlannerError: the name has a folder part or is not a plain name.
    """
    folder = Path(folder)
    target = folder / name
    if Path(name).name != name or name in ("", ".", "..") or target.parent != folder:
        raise PlannerError(f"{folder}: {name!r} is not a plain file name (it would leave the folder)")
    return target
