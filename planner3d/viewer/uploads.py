"""New cases written from the viewer (recorded cases are never modified in place).

``write_case_copy`` writes a copy of a case, with changed fields (picks, joint angles) and
optionally replaced calibration images, into a new folder (atomically, ``write_case``) and returns
it as read back. The copy carries its own calibration images (a ``calibration_from`` reference is
resolved and its images copied). ``case_with_calibration_image`` is the upload button's use of it.
"""

from __future__ import annotations

import os
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from planner3d.io.case import RecordedCase, case_files, write_case


def viewer_cases_dir() -> Path:
    """Where the viewer writes cases: ``$XDG_DATA_HOME`` (or ~/.local/share) ``/planner3d/cases``."""
    data_home = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data_home) / "planner3d" / "cases"


def default_copy_folder(case: RecordedCase, what: str) -> Path:
    """A new, time-stamped folder for a copy of ``case`` in ``viewer_cases_dir()``."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%fZ")
    return viewer_cases_dir() / f"{case.name or 'case'}-{what}-{stamp}"


def write_case_copy(
    case: RecordedCase,
    folder: str | Path,
    *,
    calibration_images: dict[str, np.ndarray] | None = None,
    **changes: object,
) -> RecordedCase:
    """Write a copy of ``case`` with ``changes`` (``RecordedCase`` fields) into a new folder.

    Args:
        case: a loaded case.
        folder: the new case folder (must not exist).
        calibration_images: view name -> a replacement calibration image (H, W), grey.
        changes: fields to replace, e.g. ``selections=...``, ``joint_angles_deg=...``.
    """
    replaced = calibration_images or {}
    for view in replaced:
        case.view(view)  # a clear error for an unknown view
    files: dict = case_files(case)
    views = []
    for v in case.views:
        if v.name in replaced:
            files.pop(v.calibration_image, None)
            name = f"cal_{v.name}_uploaded.png"
            files[name] = replaced[v.name]
        elif v.calibration_image is None:  # borrowed: copied in its own format (write_case drops identifiers)
            borrowed = case.image_path(v.name, "calibration")
            name = f"cal_{v.name}{borrowed.suffix}"
            files[name] = borrowed
        else:
            name = v.calibration_image
        views.append(replace(v, calibration_image=name))
    copy = replace(case, views=tuple(views), calibration_from=None, folder=None, **changes)
    return write_case(copy, folder, files)


def case_with_calibration_image(
    case: RecordedCase, view: str, image: np.ndarray, folder: str | Path | None = None
) -> RecordedCase:
    """A new case: ``case`` with view ``view``'s calibration image replaced by ``image`` (H, W)."""
    folder = folder if folder is not None else default_copy_folder(case, f"{view}-upload")
    return write_case_copy(case, folder, calibration_images={view: image})
