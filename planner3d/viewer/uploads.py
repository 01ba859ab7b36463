"""Calibration images uploaded in the viewer become a new case (recorded cases are never modified).

``case_with_calibration_image`` writes a copy of the case, with one view's calibration image
replaced, into a new folder (atomically, ``write_case``) and returns it as read back. The copy
carries its own calibration images (a ``calibration_from`` reference is resolved and copied).
"""

from __future__ import annotations

import os
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np

from planner3d.errors import PlannerError
from planner3d.io.case import RecordedCase, case_files, write_case
from planner3d.io.images import to_grey


def uploads_dir() -> Path:
    """Where uploaded cases go: ``$XDG_DATA_HOME`` (or ~/.local/share) ``/planner3d/uploaded-cases``."""
    data_home = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(data_home) / "planner3d" / "uploaded-cases"


def decode_image(content: bytes, name: str) -> np.ndarray:
    """An uploaded PNG / JPEG / BMP / TIFF file as a grey image (H, W), 8 or 16 bit."""
    image = cv2.imdecode(np.frombuffer(content, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise PlannerError(f"{name}: not a readable image (PNG, JPEG, BMP or TIFF expected)")
    return to_grey(image, name)


def case_with_calibration_image(case: RecordedCase, view: str, image: np.ndarray, folder: str | Path | None = None) -> RecordedCase:
    """A new case: ``case`` with view ``view``'s calibration image replaced by ``image`` (H, W).

    Args:
        case: a loaded case.
        view: the view whose calibration image is replaced.
        image: the new image, grey, uint8 or uint16, the size of the case's other images.
        folder: the new case folder (default: a time-stamped folder in ``uploads_dir()``).
    """
    case.view(view)  # a clear error for an unknown view
    files: dict = case_files(case)
    views = []
    for v in case.views:
        name = v.calibration_image or f"cal_{v.name}.png"
        if v.name == view:
            name = f"cal_{v.name}_uploaded.png"
            files.pop(v.calibration_image, None)
            files[name] = image
        elif v.calibration_image is None:
            files[name] = case.image_path(v.name, "calibration")
        views.append(replace(v, calibration_image=name))
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%S%fZ")
    folder = Path(folder) if folder is not None else uploads_dir() / f"{case.name or 'case'}-{view}-{stamp}"
    copy = replace(case, views=tuple(views), calibration_from=None, folder=None)
    return write_case(copy, folder, files)
