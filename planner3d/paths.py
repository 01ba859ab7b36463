"""Where the planner's bundled data lives: recorded cases, the prototype arm, hardware files, its URDF.

The data is package data (``importlib.resources``): an installed wheel holds it inside the package
as ``planner3d/assets``, ``planner3d/urdf`` and ``planner3d/meshes``; a source checkout (editable
install, or ``PYTHONPATH`` on the checkout) keeps ``assets/``, ``urdf/`` and ``meshes/`` at the top of
the repository, beside ``planner3d/``. The mapping is in ``pyproject.toml``.
"""

from __future__ import annotations

import difflib
import glob
from importlib.resources import files
from pathlib import Path

from planner3d.errors import PlannerError


def repository_root() -> Path:
    """The folder that holds ``assets/``, ``urdf/`` and ``meshes/``: the installed package, or the checkout."""
    package = Path(str(files("planner3d")))
    return package if (package / "assets").is_dir() else package.parent


def assets_dir() -> Path:
    """``assets/``: bundled cases, the prototype arm, hardware files, the case-format spec."""
    return repository_root() / "assets"


def bundled_case_names() -> list[str]:
    """The names of the bundled recorded cases (``assets/cases/NAME/case.json``), sorted."""
    return sorted(p.parent.name for p in (assets_dir() / "cases").glob("*/case.json"))


def _killed_save_beside(path: Path) -> bool:
    """Whether a save of ``path`` was killed with its old case moved aside (``.NAME.old-PID`` beside it)."""
    return (
        path.name not in ("", ".", "..")
        and path.parent.is_dir()
        and any(path.parent.glob(f".{glob.escape(path.name)}.old-*"))
    )


def resolve_case(text: str | Path) -> Path:
    """The case folder a user means: ``text`` as a path if it exists, else the bundled case of that name.

    Raises:
        PlannerError: neither an existing path nor a bundled case's name; the message suggests the
            nearest bundled names.
    """
    path = Path(text).expanduser()
    if path.exists() or _killed_save_beside(path):
        return path  # a killed save's old case beside it: ``load_case`` puts it back (io.saves)
    name = str(text)
    names = bundled_case_names()
    if name in names:
        return assets_dir() / "cases" / name
    near = difflib.get_close_matches(path.name, names, n=3, cutoff=0.5)
    hint = f"did you mean {', '.join(near)}? " if near else ""
    raise PlannerError(
        f"{name}: case folder not found, nor the name of a bundled case ({hint}`planner3d cases` lists them)"
    )
