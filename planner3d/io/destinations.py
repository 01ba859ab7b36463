"""Where the planner may write: never inside a recorded case, never outside the folder asked for.

Recorded cases are never modified in place, so a plot, an export or any other output that
would land in a case folder (a folder holding ``case.json``, at any depth above the output) is
refused before any work (file names made from a case's contents: ``io.file_names``).
"""

from __future__ import annotations

from pathlib import Path

from planner3d.errors import PlannerError
from planner3d.io.case import CASE_FILE


def case_folder_around(path: str | Path) -> Path | None:
    """The nearest folder at or above ``path`` (links resolved) that holds a ``case.json``, or None."""
    try:
        resolved = Path(path).expanduser().resolve()
    except (OSError, RuntimeError, ValueError):
        return None
    for folder in (resolved, *resolved.parents):
        if (folder / CASE_FILE).is_file():
            return folder
    return None


def check_outside_cases(path: str | Path, what: str, *, is_folder: bool = False, option: str | None = None) -> None:
    """Refuse to write ``what`` at ``path`` (a file, or a folder to write into) inside a case folder.

    Args:
        option: the command-line option that named ``path`` (``--plot``), for the message.

    Raises:
        PlannerError: naming the option and the case folder it would land in.
    """
    target = Path(path).expanduser().absolute()
    start = target if is_folder or target.is_dir() else target.parent  # a case folder given as the file too
    case = case_folder_around(start)
    if case is not None:
        named = f"option '{option}': " if option else ""
        raise PlannerError(
            f"{path}: {named}refusing to write {what} inside the recorded case {case} "
            "(cases are never modified); give a file or folder outside it"
        )
