"""What every subcommand tells the user on stderr: progress of the steps that take a while, files written."""

from __future__ import annotations

import sys
from pathlib import Path


def progress_on_stderr(stage: str, fraction: float = 0.0) -> None:
    """A ``Progress`` callback (stage, fraction done): one indented line per stage, at once."""
    print(f"  {stage}", file=sys.stderr, flush=True)


def announce_written(path: str | Path, what: str = "") -> None:
    """Say which file was written (its absolute path), and what it holds."""
    print(f"wrote {Path(path).resolve()}" + (f" ({what})" if what else ""), file=sys.stderr, flush=True)
