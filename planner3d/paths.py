"""Where the repository's bundled data lives (recorded cases, the prototype arm description)."""

from __future__ import annotations

from pathlib import Path


def repository_root() -> Path:
    """The checkout that holds ``planner3d/`` and ``assets/`` (the package is installed editable)."""
    return Path(__file__).resolve().parents[1]


def assets_dir() -> Path:
    """``assets/`` of the repository: bundled cases, the prototype arm, hardware files."""
    return repository_root() / "assets"
