"""The bundled case the viewer opens when it is given none (``planner3d view``, ``bench viewer``)."""

from __future__ import annotations

from pathlib import Path

from planner3d.errors import PlannerError

#: The bundled case opened without an argument: the thesis's first full calibrate-and-target run.
DEFAULT_CASE = "rep1-run1"


def default_case_folder() -> Path:
    """The bundled case the viewer opens without an argument (``DEFAULT_CASE``, else the first with picks)."""
    from planner3d.simulate.library import library_dir, list_cases

    cases = list_cases()
    preferred = [c for c in cases if c.name == DEFAULT_CASE] or [
        c for c in cases if c.has_selections and c.calibration_from is None
    ]
    if not preferred:
        raise PlannerError(f"{library_dir()}: no bundled case with expert picks found; give a case folder")
    return library_dir() / preferred[0].name
