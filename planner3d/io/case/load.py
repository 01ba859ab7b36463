"""Loading a recorded case: its fields parsed (``parse``), then the files it names checked (they exist,
are regular files and parse; images decode and agree in size; picks lie inside them; pre-calibrated
views' files fit their images and share a field). ``read_selections`` checks a trainee's saved picks
by the same rules."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.errors import PlannerError
from planner3d.geometry.markers import MarkerSet
from planner3d.io.calibration_files import read_calibration_file
from planner3d.io.case.fields import CASE_FILE, IMAGE_KINDS, _Problems, load_case_json
from planner3d.io.case.model import CaseError, RecordedCase, ViewSelection
from planner3d.io.case.parse import _parse_case, _parse_selections
from planner3d.io.images import read_image
from planner3d.io.marker_files import read_calibration_object, read_wrist_markers
from planner3d.io.saves import recover_folder
from planner3d.safe_files import check_regular_file, read_json


def load_case(folder: str | Path, *, check_images: bool = True) -> RecordedCase:
    """Read and validate a recorded case.

    Args:
        folder: the case folder (holding ``case.json``).
        check_images: read every image to check it decodes and that sizes agree (default).

    Returns:
        the case, with ``folder`` set.

    Raises:
        CaseError: with every problem found (missing file, unreadable image, unexpected size, wrong
            number of joint angles, a selection naming an unknown marker or view, a path leaving the
            case folder, bad types...), each as "file: field 'name': reason".
    """
    folder = Path(folder)
    recover_folder(folder)  # a killed save: the case back in place, its leftovers removed (io.saves)
    if not folder.is_dir():
        raise CaseError(folder, [f"{folder}: case folder not found"])
    try:
        data = load_case_json(folder)
    except PlannerError as exc:
        raise CaseError(folder, [str(exc)]) from None
    problems = _Problems(str(folder / CASE_FILE))
    case = _parse_case(data, folder, problems)
    _check_files(case, folder, problems, check_images)  # also when fields were bad: report everything at once
    if problems.items:
        raise CaseError(folder, problems.items)
    return case


def _check_files(case: RecordedCase, folder: Path, p: _Problems, check_images: bool) -> None:
    """The files a parsed case names exist and parse; images decode and agree in size; picks are inside."""
    markers = None
    if case.calibration_object:
        try:
            read_calibration_object(folder / case.calibration_object)
        except PlannerError as exc:
            p.add("calibration_object", str(exc))
    if case.wrist_markers:
        try:
            markers = read_wrist_markers(folder / case.wrist_markers)
        except PlannerError as exc:
            p.add("wrist_markers", str(exc))
    if case.arm is not None:
        try:
            read_json(folder / case.arm, "json")
            load_readout_mapping(folder / case.arm)
        except PlannerError as exc:
            p.add("arm", str(exc))
    sizes: dict[str, tuple[int, int]] = {}
    for i, view in enumerate(case.views):
        for kind in (*IMAGE_KINDS, "second_calibration"):
            if kind == "target" and view.target_image is None:
                continue
            if kind == "calibration" and view.calibration_image is None and case.calibration_from is None:
                continue  # a bad or missing name: already reported
            if kind == "second_calibration" and view.second_calibration_image is None:
                continue  # optional (issue 21.3)
            field_name = f"views[{i}].{kind}_image"
            try:
                path = (
                    case.image_path(view.name, kind) if kind in IMAGE_KINDS else case.second_calibration_path(view.name)
                )
            except PlannerError as exc:
                p.add(field_name, str(exc))
                continue
            if not os.path.lexists(path):
                p.add(field_name, f"file {str(path.relative_to(folder.parent))!r} not found")
                continue
            try:
                check_regular_file(path, "image")  # a FIFO, a device, a dangling link: refused by name
            except PlannerError as exc:
                p.add(field_name, str(exc))
                continue
            if check_images:
                try:
                    image = read_image(path)
                except PlannerError as exc:
                    p.add(field_name, f"unreadable image ({exc})")
                    continue
                sizes[f"{view.name} {kind}"] = (image.shape[1], image.shape[0])
    stated = case.carm.image_size_px if case.carm is not None else None
    expected = stated or (next(iter(sizes.values())) if sizes else None)
    for label, size in sizes.items():
        if size != expected:
            p.add(
                "views",
                f"{label} image is {size[0]}x{size[1]} px, expected {expected[0]}x{expected[1]} px "
                f"({'carm.image_size_px' if stated else 'the size of the first image'})",
            )
    _check_calibration_files(case, folder, sizes, p)
    _check_selections(case, markers, expected, p)


def _check_calibration_files(case: RecordedCase, folder: Path, sizes: dict[str, tuple[int, int]], p: _Problems) -> None:
    """Pre-calibrated views: each file parses, fits its image's size, and the views share a field."""
    from planner3d.geometry.frusta import check_common_field  # scipy: only for cases that need it

    cameras = {}
    for i, view in enumerate(case.views):
        if view.calibration is None:
            continue
        size = sizes.get(f"{view.name} target") or (case.carm.image_size_px if case.carm is not None else None)
        if size is None and view.calibration["format"] == "dlt11":
            try:  # images not read: check the file's form only (a DLT's y axis needs the image height)
                read_calibration_file(folder / view.calibration["file"], "dlt11", (1, 1))
            except PlannerError as exc:
                p.add(f"views[{i}].calibration.file", str(exc))
            continue
        try:
            P, file_size = read_calibration_file(folder / view.calibration["file"], view.calibration["format"], size)
        except PlannerError as exc:
            p.add(f"views[{i}].calibration.file", str(exc))
            continue
        if file_size is not None and size is not None and tuple(file_size) != tuple(size):
            p.add(
                f"views[{i}].calibration.file",
                f"{view.calibration['file']} is for {file_size[0]}x{file_size[1]} px images, "
                f"but the target image {view.target_image} is {size[0]}x{size[1]} px",
            )
            continue
        if file_size or size:
            cameras[view.name] = (P, tuple(file_size or size))
    names = list(cameras)
    for a, b in zip(names, names[1:]):
        try:
            check_common_field(cameras[a][0], cameras[a][1], cameras[b][0], cameras[b][1], (a, b))
        except PlannerError as exc:
            p.add("views", str(exc))


def _check_selections(
    case: RecordedCase, markers: MarkerSet | None, size, p: _Problems, prefix: str = "selections."
) -> None:
    views = {v.name: v for v in case.views}
    for view_name, sel in (case.selections or {}).items():
        where = f"{prefix}{view_name}"
        if view_name not in views:
            continue  # the views themselves were refused
        if views[view_name].target_image is None:
            p.add(where, "the view has no target image to pick in")
        points = dict(sel.wrist_markers)
        if markers is not None:
            for marker_id in sel.wrist_markers:
                if marker_id not in markers.ids:
                    p.add(
                        f"{where}.wrist_markers.{marker_id}",
                        f"names no marker of {case.wrist_markers} (markers: {', '.join(markers.ids)})",
                    )
        points.update({k: v for k, v in (("entry", sel.entry), ("target", sel.target)) if v is not None})
        if size is None:
            continue
        for key, (x, y) in points.items():
            if not (-0.5 <= x <= size[0] - 0.5 and -0.5 <= y <= size[1] - 0.5):
                p.add(f"{where}.{key}", f"pixel ({x}, {y}) lies outside the {size[0]}x{size[1]} image")


def read_selections(path: str | Path, case: RecordedCase) -> dict[str, ViewSelection]:
    """Picks for ``case`` from a JSON file holding one object in the form of ``case.json``'s
    ``selections`` (a trainee's saved picks), checked as the case's own are: known views with
    target images, known marker ids, pixels of two finite numbers inside the image.

    Raises:
        PlannerError: unreadable file, invalid JSON, or every bad field listed
            ("PICKS.json: field '0deg.entry': reason").
    """
    path = Path(path)
    if not case.has_arm:
        raise PlannerError(
            f"{case._where()}: field 'joint_angles_deg': absent, as is 'wrist_markers': a picking-and-triangulation "
            "case (no arm), its picks cannot be planned or scored; use `planner3d markers` or `planner3d view`"
        )
    data = read_json(path, "json")  # a regular file, size-capped, bounded JSON
    problems = _Problems(str(path))
    if not isinstance(data, dict):
        raise PlannerError(
            f"{path}: must hold one JSON object keyed by view name (the form of case.json's selections), got "
            f"{type(data).__name__}"
        )
    selections = _parse_selections(data, list(case.views), problems, prefix="") or {}
    markers = case.load_wrist_markers() if case.folder is not None else None
    size = case.carm.image_size_px if case.carm is not None else None
    if size is None and case.folder is not None and case.views and case.views[0].target_image is not None:
        shape = case.load_image(case.views[0].name, "target").shape
        size = (shape[1], shape[0])
    _check_selections(replace(case, selections=selections), markers, size, problems, prefix="")
    for view in (v for v in case.views if v.target_image is not None):  # a plan needs every pick of every view
        selection = selections.get(view.name)
        lacking = (
            []
            if selection is None
            else [m for m in (markers.ids if markers else ()) if m not in selection.wrist_markers]
        )
        lacking += [] if selection is None else [k for k in ("entry", "target") if getattr(selection, k) is None]
        if selection is None and view.name not in data:
            problems.add(view.name, "missing: every view's picks are needed (the four wrist markers, entry and target)")
        elif lacking:
            problems.add(view.name, f"picks missing: {', '.join(lacking)} (a plan needs all of them)")
    if problems.items:
        raise PlannerError(f"{path}: picks refused, {len(problems.items)} problem(s): " + "; ".join(problems.items))
    return selections
