"""Writing a whole recorded case atomically (a temporary sibling folder, validated, then renamed)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path

import numpy as np

from planner3d.errors import PlannerError
from planner3d.io.case.fields import CASE_FILE
from planner3d.io.case.load import load_case
from planner3d.io.case.model import RecordedCase
from planner3d.io.case.serialise import case_to_json
from planner3d.io.deidentify import copy_without_identifiers
from planner3d.io.images import current_umask, write_bytes_atomic, write_image
from planner3d.io.saves import recover_folder, replace_folder, temp_sibling_prefix

CaseFile = np.ndarray | bytes | str | Path


def write_case(
    case: RecordedCase,
    folder: str | Path,
    files: Mapping[str, CaseFile],
    *,
    overwrite: bool = False,
) -> RecordedCase:
    """Write a whole case atomically and return it as read back.

    Everything goes into a temporary sibling folder, which is then validated with ``load_case``
    and renamed into place (``io.saves.replace_folder``: fsync'ed; killed at any step, the next
    load or write finds the old case or the new one there); on any problem nothing is left behind.
    Copied images carry their pixels and geometry, never patient data (``io.deidentify``).

    Args:
        case: the case (its ``folder`` is ignored).
        folder: the case folder to create.
        files: relative file name -> content: an image array (H, W) uint8/uint16 (encoded from the
            name's suffix), bytes, or a path (str or Path) of a file to copy. ``case.json`` is
            written from ``case`` and must not be in ``files``.
        overwrite: replace an existing case folder (default: refuse).

    Raises:
        PlannerError: the folder exists (and not ``overwrite``), a file name leaves the folder.
        CaseError: the written case does not load (every problem listed).
    """
    folder = Path(folder)
    recover_folder(folder)  # finish an earlier save that was killed (io.saves)
    if folder.exists() and not overwrite:
        raise PlannerError(f"{folder}: a case (or file) already exists there; refusing to overwrite it")
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=temp_sibling_prefix(folder), suffix=".tmp", dir=folder.parent))
    os.chmod(tmp, 0o777 & ~current_umask())  # mkdtemp makes 0700: the case folder gets the user's usual mode
    try:
        for name, content in files.items():
            rel = Path(name)
            if name == CASE_FILE or rel.is_absolute() or ".." in rel.parts:
                raise PlannerError(f"{folder}: cannot write file {name!r} into a case (stays inside, not {CASE_FILE})")
            target = tmp / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, np.ndarray):
                write_image(target, content)
            elif isinstance(content, bytes):
                write_bytes_atomic(target, content)
            else:
                copy_without_identifiers(content, target)
        try:
            text = json.dumps(case_to_json(case), indent=1, allow_nan=False) + "\n"
        except ValueError as exc:
            raise PlannerError(f"{folder}: the case holds a non-finite number, not written ({exc})") from None
        write_bytes_atomic(tmp / CASE_FILE, text.encode("utf-8"))
        load_case(tmp)
        _replace_folder(tmp, folder, overwrite)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return replace(load_case(folder, check_images=False), folder=folder)


def _replace_folder(tmp: Path, folder: Path, overwrite: bool) -> None:
    if folder.exists() and not overwrite:
        raise PlannerError(f"{folder}: appeared while writing; refusing to overwrite it")
    replace_folder(tmp, folder)  # fsync'ed, and never without a case at ``folder`` after recovery


def case_files(case: RecordedCase) -> dict[str, Path]:
    """The files of a loaded case that live in its own folder (relative name -> path), for copying."""
    folder = case._require_folder()
    names = [n for n in (case.calibration_object, case.wrist_markers) if n] + ([case.arm] if case.arm else [])
    for v in case.views:
        names += [n for n in (v.calibration_image, v.second_calibration_image, v.target_image) if n is not None]
        names += [v.calibration["file"]] if v.calibration is not None else []
    verify = case.extra.get("verify")  # workflow.verify's block: its images are the case's files too
    if isinstance(verify, dict) and isinstance(verify.get("views"), dict):
        names += [
            v["target_image"]
            for v in verify["views"].values()
            if isinstance(v, dict) and isinstance(v.get("target_image"), str)
        ]
    return {n: folder / n for n in names}
