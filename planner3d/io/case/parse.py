"""Parsing ``case.json`` into a ``RecordedCase``: each block checked field by field, every bad field
recorded (file: field: reason) and left at a placeholder so that all problems are reported at once."""

from __future__ import annotations

import os
from pathlib import Path

from planner3d.arm.description import N_JOINTS
from planner3d.arm.readout_mapping import joint_step_deg
from planner3d.errors import PlannerError
from planner3d.geometry.distortion import model_from_dict
from planner3d.io.calibration_files import FORMATS as CALIBRATION_FORMATS
from planner3d.io.case.fields import (
    _TRUTH_ARRAYS,
    _TRUTH_KEYS,
    CASE_FILE,
    FORMAT,
    GYRO_OFFSET_RANGE_MM,
    JOINT_ANGLE_RANGE_DEG,
    JOINT_STEP_RANGE_DEG,
    LATERAL_RANGE_MM,
    MAX_GYRO_OFFSET_RANGE_MM,
    MAX_IMAGE_SIDE_PX,
    MAX_VIEWS,
    ORBITAL_RANGE_DEG,
    PIXEL_SIZE_RANGE_MM,
    SID_RANGE_MM,
    VERSION,
    _array,
    _is_number,
    _pixel,
    _Problems,
    _relative_path,
    _vector,
    parse_per_view,
)
from planner3d.io.case.model import (
    DEFAULT_JOINT_STEP_DEG,
    CArmNominal,
    CaseView,
    GroundTruth,
    RecordedCase,
    ViewSelection,
    ViewTruth,
)
from planner3d.io.distortion_block import distortion_problems
from planner3d.safe_files import check_regular_file

_KNOWN_KEYS = {
    "format",
    "version",
    "title",
    "calibration_object",
    "wrist_markers",
    "arm",
    "carm",
    "views",
    "joint_angles_deg",
    "joint_step_deg",
    "gyro_offset_mm",
    "gyro_offset_range_mm",
    "selections",
    "ground_truth",
    "calibration_from",
}


def _parse_case(data: dict, folder: Path, p: _Problems) -> RecordedCase:
    """The case as far as its fields are valid (each bad field recorded in ``p`` and left at a placeholder)."""
    if data.get("format") != FORMAT:
        p.add("format", f"must be {FORMAT!r}, got {data.get('format')!r}")
    if data.get("version") != VERSION:
        p.add("version", f"must be {VERSION} (the version this planner reads), got {data.get('version')!r}")
    title = data.get("title", "")
    if not isinstance(title, str):
        p.add("title", f"must be a string, got {title!r}")
    calibration_from = _parse_calibration_from(data.get("calibration_from"), folder, p)
    views = _parse_views(data.get("views"), folder, calibration_from is not None, p)
    precalibrated = bool(views) and all(v.calibration is not None for v in views)
    if precalibrated and calibration_from is not None:
        p.add("calibration_from", "must be absent: every view carries its own calibration file")
    # a pre-calibrated case needs no calibration object, and no arm (a picking-and-triangulation case)
    paths = {
        key: _relative_path(data.get(key), key, folder, p) if data.get(key) is not None or not precalibrated else None
        for key in ("calibration_object", "wrist_markers")
    }
    arm = _relative_path(data["arm"], "arm", folder, p) if data.get("arm") is not None else None
    carm = _parse_carm(data.get("carm"), p) if data.get("carm") is not None or not precalibrated else None
    targeting = any(v.target_image is not None for v in views) and not (
        precalibrated and paths["wrist_markers"] is None
    )
    angles = _vector(
        data.get("joint_angles_deg"), N_JOINTS, "joint_angles_deg", p, required=targeting, limits=JOINT_ANGLE_RANGE_DEG
    )
    steps = _vector(
        data.get("joint_step_deg"),
        N_JOINTS,
        "joint_step_deg",
        p,
        required=False,
        positive=True,
        limits=JOINT_STEP_RANGE_DEG,
    )
    gyro = data.get("gyro_offset_mm")
    if gyro is None and targeting:
        p.add("gyro_offset_mm", "missing (a case with target images needs it, mm)")
    elif gyro is not None and not _is_number(gyro, *GYRO_OFFSET_RANGE_MM):
        p.add(
            "gyro_offset_mm",
            f"must be a number in [{GYRO_OFFSET_RANGE_MM[0]:g}, {GYRO_OFFSET_RANGE_MM[1]:g}] (mm), got {gyro!r}",
        )
    gyro_range = data.get("gyro_offset_range_mm")
    if gyro_range is not None and not _is_number(gyro_range, 0.0, MAX_GYRO_OFFSET_RANGE_MM):
        p.add(
            "gyro_offset_range_mm", f"must be a number from 0 to {MAX_GYRO_OFFSET_RANGE_MM:g} (mm), got {gyro_range!r}"
        )
        gyro_range = None
    selections = _parse_selections(data.get("selections"), views, p)
    truth = _parse_truth(data.get("ground_truth"), views, p)
    return RecordedCase(
        title=title if isinstance(title, str) else "",
        carm=carm
        or (None if precalibrated else CArmNominal(1.0, 0.5, 1.0)),  # placeholder: carm's problems are recorded
        views=tuple(views),
        calibration_object=paths["calibration_object"] or "",
        wrist_markers=paths["wrist_markers"] or "",
        arm=arm,
        joint_angles_deg=angles,
        joint_step_deg=steps if steps is not None else _default_joint_step(folder, arm),
        gyro_offset_mm=float(gyro) if _is_number(gyro, *GYRO_OFFSET_RANGE_MM) else None,
        gyro_offset_range_mm=None if gyro_range is None else float(gyro_range),
        selections=selections,
        ground_truth=truth,
        calibration_from=calibration_from,
        extra={k: v for k, v in data.items() if k not in _KNOWN_KEYS},
        folder=folder,
    )


def _default_joint_step(folder: Path, arm: str | None) -> tuple[float, ...]:
    """One 10-bit count of the case's own arm description (its problems are reported by ``_check_files``)."""
    if arm is not None and (folder / arm).is_file():
        try:
            return joint_step_deg(10, folder / arm)
        except PlannerError:
            pass
    return DEFAULT_JOINT_STEP_DEG


def _parse_carm(value: object, p: _Problems) -> CArmNominal | None:
    if not isinstance(value, dict):
        p.add("carm", f"must be an object with sid_mm, sod_mm, pixel_mm, got {value!r}")
        return None
    numbers = {}
    ranges = {"sid_mm": SID_RANGE_MM, "sod_mm": SID_RANGE_MM, "pixel_mm": PIXEL_SIZE_RANGE_MM}
    for key, (low, high) in ranges.items():
        v = value.get(key)
        if not _is_number(v, low, high):
            p.add(f"carm.{key}", f"must be a number > 0, within [{low:g}, {high:g}] mm, got {v!r}")
            v = None
        numbers[key] = v
    if all(v is not None for v in numbers.values()) and numbers["sod_mm"] >= numbers["sid_mm"]:
        p.add("carm.sod_mm", f"must be less than sid_mm ({numbers['sid_mm']}), got {numbers['sod_mm']}")
    size = value.get("image_size_px")
    if size is not None and not (
        isinstance(size, list)
        and len(size) == 2
        and all(isinstance(s, int) and not isinstance(s, bool) and 0 < s <= MAX_IMAGE_SIDE_PX for s in size)
    ):
        p.add("carm.image_size_px", f"must be [width, height] in whole pixels, got {size!r}")
        size = None
    if any(v is None for v in numbers.values()):
        return None
    return CArmNominal(*(float(numbers[k]) for k in ("sid_mm", "sod_mm", "pixel_mm")), tuple(size) if size else None)


def _parse_calibration_from(value: object, folder: Path, p: _Problems) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value or value in (".", "..") or Path(value).name != value:
        p.add("calibration_from", f"must name a sibling case folder (a plain folder name), got {value!r}")
        return None
    if not os.path.lexists(folder.parent / value / CASE_FILE):
        p.add("calibration_from", f"no case {value!r} beside this one ({folder.parent / value / CASE_FILE} not found)")
        return None
    try:
        check_regular_file(folder.parent / value / CASE_FILE, "case")
        inside = (folder.parent / value).resolve().parent == folder.parent.resolve()
    except PlannerError as exc:
        p.add("calibration_from", str(exc))
        return None
    except (OSError, RuntimeError) as exc:
        p.add("calibration_from", f"{value!r} cannot be resolved ({exc})")
        return None
    if not inside:
        p.add(
            "calibration_from", f"{value!r} is a link out of {folder.parent} (the case must be a real sibling folder)"
        )
        return None
    return value


def _parse_views(value: object, folder: Path, shared_calibration: bool, p: _Problems) -> list[CaseView]:
    if not isinstance(value, list) or not 2 <= len(value) <= MAX_VIEWS:
        got = f"{len(value)} views" if isinstance(value, list) else repr(value)
        p.add("views", f"must be a list of at least 2 views (a stereo pair; at most {MAX_VIEWS}), got {got}")
        return []
    views, names, given = [], set(), []
    for i, v in enumerate(value):
        where = f"views[{i}]"
        if not isinstance(v, dict):
            p.add(where, f"must be an object, got {v!r}")
            continue
        name = v.get("name")
        if not isinstance(name, str) or not name:
            p.add(f"{where}.name", f"must be a non-empty string, got {name!r}")
            continue
        if name in names:
            p.add(f"{where}.name", f"duplicate view name {name!r}")
        names.add(name)
        calibration, distortion = _parse_precalibration(v, where, folder, p)
        given.append(v.get("calibration") is not None)
        if given[-1] and calibration is None:
            continue  # its calibration block is refused (recorded): the fields it frees are not missing
        ranges = {"orbital_deg": ORBITAL_RANGE_DEG, "lateral_mm": LATERAL_RANGE_MM}
        for key, (low, high) in ranges.items():
            if calibration is not None and v.get(key) is None:
                v = {**v, key: 0.0}  # nominal pose hints: optional beside another tool's calibration
            if not _is_number(v.get(key), low, high):
                p.add(f"{where}.{key}", f"must be a number in [{low:g}, {high:g}], got {v.get(key)!r}")
        cal = v.get("calibration_image")
        if calibration is not None:
            if cal is not None:
                p.add(f"{where}.calibration_image", "must be absent: the view carries its calibration in 'calibration'")
            cal = None
            if v.get("target_image") is None:
                p.add(f"{where}.target_image", "missing: a pre-calibrated view needs its target image")
        elif shared_calibration and cal is not None:
            p.add(
                f"{where}.calibration_image", "must be absent: the case takes its calibration from 'calibration_from'"
            )
        elif not shared_calibration:
            cal = _relative_path(cal, f"{where}.calibration_image", folder, p)
        second = v.get("second_calibration_image")
        if second is not None and (calibration is not None or shared_calibration):
            p.add(f"{where}.second_calibration_image", "must be absent: the view has no calibration image of its own")
            second = None
        elif second is not None:
            second = _relative_path(second, f"{where}.second_calibration_image", folder, p)
        tgt = v.get("target_image")
        if tgt is not None:
            tgt = _relative_path(tgt, f"{where}.target_image", folder, p)
        elif shared_calibration:
            p.add(f"{where}.target_image", "missing: a case that borrows its calibration must have target images")
        source = v.get("source")
        if source is not None and not isinstance(source, dict):
            p.add(f"{where}.source", f"must be an object, got {source!r}")
        if all(_is_number(v.get(key), *ranges[key]) for key in ranges):
            views.append(
                CaseView(
                    name,
                    float(v["orbital_deg"]),
                    float(v["lateral_mm"]),
                    cal,
                    tgt,
                    source,
                    calibration,
                    distortion,
                    second,
                )
            )
    if any(given) and not all(given):
        p.add("views", "either every view carries a 'calibration' file (pre-calibrated) or none does")
    return views


def _parse_precalibration(v: dict, where: str, folder: Path, p: _Problems) -> tuple[dict | None, dict | None]:
    """A view's ``calibration`` {"format", "file"} and ``distortion`` blocks (spec: pre-calibrated views)."""
    block, distortion = v.get("calibration"), v.get("distortion")
    calibration = None
    if block is not None:
        if not isinstance(block, dict):
            p.add(f"{where}.calibration", f'must be an object {{"format": ..., "file": ...}}, got {block!r}')
        elif block.get("format") not in CALIBRATION_FORMATS:
            p.add(
                f"{where}.calibration.format",
                f"must be one of {', '.join(map(repr, CALIBRATION_FORMATS))}, got {block.get('format')!r}",
            )
        else:
            name = _relative_path(block.get("file"), f"{where}.calibration.file", folder, p)
            calibration = {"format": block["format"], "file": name} if name is not None else None
    if distortion is None:
        return calibration, None
    if block is None:
        p.add(f"{where}.distortion", "only a pre-calibrated view (with 'calibration') carries a distortion block")
        return calibration, None
    if not isinstance(distortion, dict):
        p.add(f"{where}.distortion", f"must be an object in the form `calibrate --json` prints, got {distortion!r}")
        return calibration, None
    problems = distortion_problems(distortion, f"{where}.distortion")
    for name, reason in problems:
        p.add(name, reason)
    if problems:
        return calibration, None
    try:
        model_from_dict(distortion)
    except PlannerError as exc:
        p.add(f"{where}.distortion", str(exc))
        return calibration, None
    return calibration, distortion


def _parse_selections(
    value: object, views: list[CaseView], p: _Problems, prefix: str = "selections."
) -> dict[str, ViewSelection] | None:
    if value is None:
        return None
    per_view = parse_per_view(value, prefix.rstrip("."), [v.name for v in views], p)
    if per_view is None:
        return None
    out = {}
    for view_name, sel in per_view.items():
        selection = parse_selection(sel, f"{prefix}{view_name}", p)
        if selection is not None:
            out[view_name] = selection
    return out


def parse_selection(
    value: object, where: str, p: _Problems, required_markers: tuple[str, ...] | None = None, paired: bool = False
) -> ViewSelection | None:
    """One view's picks, ``{"wrist_markers": {id: [x, y]}, "entry": [x, y], "target": [x, y]}``.

    Args:
        value: the JSON value.
        where: its field name for messages (``selections.0deg``).
        p: collects the problems.
        required_markers: if given, exactly these marker ids (all of them, no others).
        paired: entry and target must come together (both or neither).

    Returns:
        the selection (bad pixels left out), or None if ``value`` is not an object.
    """
    if not isinstance(value, dict):
        p.add(where, f"must be an object with 'wrist_markers' (and optionally 'entry', 'target'), got {value!r}")
        return None
    markers_in = value.get("wrist_markers", None if required_markers else {})
    markers = {}
    if not isinstance(markers_in, dict):
        p.add(f"{where}.wrist_markers", f"must be an object marker id -> [x, y], got {markers_in!r}")
    else:
        absent = [m for m in required_markers or () if m not in markers_in]
        if absent:
            p.add(
                f"{where}.wrist_markers",
                f"missing {', '.join(absent)} (all {len(required_markers)} markers are needed)",
            )
        for marker_id, px in markers_in.items():
            if required_markers and marker_id not in required_markers:
                p.add(f"{where}.wrist_markers.{marker_id}", f"unknown marker (expected {', '.join(required_markers)})")
                continue
            xy = _pixel(px, f"{where}.wrist_markers.{marker_id}", p)
            if xy is not None:
                markers[marker_id] = xy
    entry = _pixel(value["entry"], f"{where}.entry", p) if value.get("entry") is not None else None
    target = _pixel(value["target"], f"{where}.target", p) if value.get("target") is not None else None
    if paired and (value.get("entry") is None) != (value.get("target") is None):
        p.add(where, "give both 'entry' and 'target' or neither")
    return ViewSelection(markers, entry, target)


def _parse_truth(value: object, views: list[CaseView], p: _Problems) -> GroundTruth | None:
    targeting = any(v.target_image is not None for v in views)
    if value is None:
        return None
    if not isinstance(value, dict):
        p.add("ground_truth", f"must be an object, got {value!r}")
        return None
    entry = target = None
    if value.get("entry_world_mm") is not None or targeting:
        entry = _array(value.get("entry_world_mm"), (3,), "ground_truth.entry_world_mm", p)
    if value.get("target_world_mm") is not None or targeting:
        target = _array(value.get("target_world_mm"), (3,), "ground_truth.target_world_mm", p)
    angles = value.get("joint_angles_deg")
    angles = _array(angles, (N_JOINTS,), "ground_truth.joint_angles_deg", p) if angles is not None else None
    T = value.get("T_world_base")
    T = _array(T, (4, 4), "ground_truth.T_world_base", p) if T is not None else None
    truth_views = {}
    names = {v.name for v in views}
    views_in = value.get("views", {})
    if not isinstance(views_in, dict):
        p.add("ground_truth.views", f"must be an object keyed by view name, got {views_in!r}")
        views_in = {}
    for view_name, vt in views_in.items():
        where = f"ground_truth.views.{view_name}"
        if view_name not in names or not isinstance(vt, dict):
            p.add(where, "must be an object for one of the case's views")
            continue
        fields = {}
        for key, shape in _TRUTH_ARRAYS.items():
            if vt.get(key) is not None:
                fields[key] = _array(vt[key], shape, f"{where}.{key}", p)
        for key in ("calibration_distortion", "target_distortion"):
            if vt.get(key) is not None:
                if isinstance(vt[key], dict):
                    fields[key] = vt[key]
                else:
                    p.add(f"{where}.{key}", f"must be an object, got {vt[key]!r}")
        truth_views[view_name] = ViewTruth(**fields)
    scene, plan = value.get("scene"), value.get("plan")
    for key, block in (("scene", scene), ("plan", plan)):
        if block is not None and not isinstance(block, dict):
            p.add(f"ground_truth.{key}", f"must be an object, got {block!r}")
    if targeting and (entry is None or target is None):
        return None
    extra = {k: v for k, v in value.items() if k not in _TRUTH_KEYS}
    return GroundTruth(entry, target, angles, T, truth_views, scene, plan, extra)
