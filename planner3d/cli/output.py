"""What every subcommand tells the user on stderr: progress of the steps that take a while, files written."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from planner3d.errors import PlannerError


def progress_on_stderr(stage: str, fraction: float = 0.0) -> None:
    """A ``Progress`` callback (stage, fraction done): one indented line per stage, at once."""
    print(f"  {stage}", file=sys.stderr, flush=True)


def announce_written(path: str | Path, what: str = "") -> None:
    """Say which file was written (its absolute path), and what it holds."""
    print(f"wrote {Path(path).resolve()}" + (f" ({what})" if what else ""), file=sys.stderr, flush=True)


def check_writable_destination(path: Path, what: str) -> None:
    """Refuse, before any work, a destination whose folder cannot be written (or made, for a missing one)."""
    folder = path.absolute().parent
    while not folder.exists():
        folder = folder.parent
    if not folder.is_dir() or not os.access(folder, os.W_OK | os.X_OK):
        raise PlannerError(f"{path}: cannot write {what} there ({folder} is not a writable folder)")
