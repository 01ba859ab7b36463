"""The ``case.json`` object of a ``RecordedCase`` (contract fields first, then the optional ones)."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planner3d.io.case.fields import _TRUTH_ARRAYS, FORMAT, VERSION

if TYPE_CHECKING:
    from planner3d.io.case.model import GroundTruth, RecordedCase, ViewTruth


def _as_list(value) -> list | None:
    return None if value is None else np.asarray(value, dtype=np.float64).tolist()


def _view_truth_json(vt: ViewTruth) -> dict:
    out: dict = {}
    for key in _TRUTH_ARRAYS:
        if getattr(vt, key) is not None:
            out[key] = _as_list(getattr(vt, key))
    for key in ("calibration_distortion", "target_distortion"):
        if getattr(vt, key) is not None:
            out[key] = dict(getattr(vt, key))
    return out


def _truth_json(truth: GroundTruth) -> dict:
    out: dict = {}
    if truth.entry_world_mm is not None:
        out["entry_world_mm"] = _as_list(truth.entry_world_mm)
    if truth.target_world_mm is not None:
        out["target_world_mm"] = _as_list(truth.target_world_mm)
    if truth.joint_angles_deg is not None:
        out["joint_angles_deg"] = _as_list(truth.joint_angles_deg)
    if truth.T_world_base is not None:
        out["T_world_base"] = _as_list(truth.T_world_base)
    if truth.views:
        out["views"] = {name: _view_truth_json(vt) for name, vt in truth.views.items()}
    if truth.scene is not None:
        out["scene"] = dict(truth.scene)
    if truth.plan is not None:
        out["plan"] = dict(truth.plan)
    out.update(truth.extra)
    return out


def case_to_json(case: RecordedCase) -> dict:
    """The ``case.json`` object of a case (contract fields first, then the optional ones)."""
    out: dict = {"format": FORMAT, "version": VERSION, "title": case.title}
    for key in ("calibration_object", "wrist_markers"):
        if getattr(case, key) or not case.precalibrated:
            out[key] = getattr(case, key)
    if case.arm is not None:
        out["arm"] = case.arm
    if case.calibration_from is not None:
        out["calibration_from"] = case.calibration_from
    if case.carm is not None:
        carm: dict = {"sid_mm": case.carm.sid_mm, "sod_mm": case.carm.sod_mm, "pixel_mm": case.carm.pixel_mm}
        if case.carm.image_size_px is not None:
            carm["image_size_px"] = list(case.carm.image_size_px)
        out["carm"] = carm
    views = []
    for v in case.views:
        view: dict = {"name": v.name, "orbital_deg": v.orbital_deg, "lateral_mm": v.lateral_mm}
        if v.calibration_image is not None:
            view["calibration_image"] = v.calibration_image
        if v.second_calibration_image is not None:
            view["second_calibration_image"] = v.second_calibration_image
        if v.target_image is not None:
            view["target_image"] = v.target_image
        if v.source is not None:
            view["source"] = dict(v.source)
        if v.calibration is not None:
            view["calibration"] = dict(v.calibration)
        if v.distortion is not None:
            view["distortion"] = dict(v.distortion)
        views.append(view)
    out["views"] = views
    if case.joint_angles_deg is not None:
        out["joint_angles_deg"] = list(case.joint_angles_deg)
    if case.has_arm or not case.precalibrated:
        out["joint_step_deg"] = list(case.joint_step_deg)
    if case.gyro_offset_mm is not None:
        out["gyro_offset_mm"] = case.gyro_offset_mm
    if case.gyro_offset_range_mm is not None:
        out["gyro_offset_range_mm"] = case.gyro_offset_range_mm
    if case.selections is not None:
        out["selections"] = {
            name: {
                "wrist_markers": {k: list(xy) for k, xy in sel.wrist_markers.items()},
                **({"entry": list(sel.entry)} if sel.entry is not None else {}),
                **({"target": list(sel.target)} if sel.target is not None else {}),
            }
            for name, sel in case.selections.items()
        }
    if case.ground_truth is not None:
        out["ground_truth"] = _truth_json(case.ground_truth)
    out.update(case.extra)
    return out
