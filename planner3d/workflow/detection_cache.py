"""A target image's detections, computed once: entry/target snaps and marker candidates kept beside
the cached calibration (issue 18: ``planner3d plan`` on a case planned before reads them back).

An entry is keyed by the SHA-256 of the image's pixels (shape, dtype and bytes: its content, not
its file name), of what was asked (the clicks and the snap's feature radius; the markers' imaged
radius range), of the source code the detections run (``code_fingerprint``: the detection and
geometry packages and this module) and of the numerical libraries' versions: a changed detector
computes afresh. It is plain JSON (numbers and strings, never pickle), one small file per
entry in ``cache_dir()/detections``, written atomically and private to the user (it derives from
patient images); read through ``safe_files`` and used only when it holds its own key and every
field has the expected type, shape and a finite value; anything else is ignored, computed again
and stored again.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.detection.snap import SnapResult, snap_entry_target
from planner3d.detection.viewing_circle import find_viewing_circle
from planner3d.detection.wrist_markers import marker_candidates, measure_clicked_marker
from planner3d.errors import PlannerError
from planner3d.io.images import write_bytes_atomic
from planner3d.safe_files import read_json
from planner3d.workflow.calibration_cache import cache_dir

Array = npt.NDArray[np.float64]

#: Changes whenever the entry layout changes (old entries then no longer match their key).
FORMAT = "planner3d-detections 1"
FEATURES = ("marker", "washer", "blob", "none")
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]


def code_fingerprint() -> bytes:
    """SHA-256 over the source of ``planner3d.detection``, ``planner3d.geometry`` and this module."""
    h = hashlib.sha256()
    paths = sorted([*(_PACKAGE_ROOT / "detection").rglob("*.py"), *(_PACKAGE_ROOT / "geometry").rglob("*.py")])
    for path in [*paths, Path(__file__).resolve()]:
        h.update(path.relative_to(_PACKAGE_ROOT).as_posix().encode() + b"\0" + path.read_bytes())
    return h.digest()


def detections_dir() -> Path:
    """``cache_dir()/detections``: where the entries live."""
    return cache_dir() / "detections"


def detection_key(kind: str, image: np.ndarray, asked: object) -> str:
    """The hex SHA-256 of ``kind``, the image's content (shape, dtype, pixels), ``repr(asked)`` and the code."""
    pixels = np.ascontiguousarray(image)
    h = hashlib.sha256(f"{FORMAT}\0{kind}\0{pixels.shape}\0{pixels.dtype.str}\0{asked!r}\0".encode())
    h.update(pixels.tobytes())
    h.update(b"\0code\0" + code_fingerprint() + _library_versions().encode())
    return h.hexdigest()


def _library_versions() -> str:
    """The numerical libraries' versions (a new numpy, scipy or OpenCV may detect differently)."""
    import cv2
    import scipy

    return f"numpy {np.__version__} scipy {scipy.__version__} opencv {cv2.__version__}"


def cached_snap_entry_target(
    image: np.ndarray, entry_px: npt.ArrayLike, target_px: npt.ArrayLike, feature_radius_px: float = 48.0
) -> tuple[SnapResult, SnapResult]:
    """``snap.snap_entry_target``, read from the cache when these clicks were snapped on this image before."""
    entry, target = (tuple(float(v) for v in np.asarray(p, dtype=np.float64).reshape(2)) for p in (entry_px, target_px))
    key = detection_key("snap_entry_target", image, (entry, target, float(feature_radius_px)))
    stored = _read(key)
    snaps = _snaps(stored.get("snaps")) if stored is not None else None
    if snaps is not None and snaps[0].click_px == entry and snaps[1].click_px == target:
        return snaps
    snaps = snap_entry_target(image, entry, target, feature_radius_px)
    _write(key, {"snaps": [_snap_data(s) for s in snaps]})
    return snaps


def cached_marker_candidates(image: np.ndarray, radius_range_px: tuple[float, float], source: str) -> Array:
    """``wrist_markers.marker_candidates`` within the image's viewing circle (``find_viewing_circle``;
    ``source`` names the image in its refusal), read from the cache when computed on this image before."""
    radius = (float(radius_range_px[0]), float(radius_range_px[1]))
    key = detection_key("marker_candidates", image, radius)
    stored = _read(key)
    centres = _points(stored.get("candidates_px")) if stored is not None else None
    if centres is not None:
        return centres
    centres = np.asarray(marker_candidates(image, find_viewing_circle(image, source), radius), dtype=np.float64)
    _write(key, {"candidates_px": centres.reshape(-1, 2).tolist()})
    return centres.reshape(-1, 2)


def cached_measure_clicked_marker(
    image: np.ndarray, candidates: Array, click_px: npt.ArrayLike, radius_range_px: tuple[float, float]
) -> Array | None:
    """``wrist_markers.measure_clicked_marker`` (a marker click with no candidate near it, measured
    by the model fit), read from the cache when measured on this image with these candidates before."""
    click = tuple(float(v) for v in np.asarray(click_px, dtype=np.float64).reshape(2))
    radius = (float(radius_range_px[0]), float(radius_range_px[1]))
    found = np.asarray(candidates, dtype=np.float64).reshape(-1, 2)
    key = detection_key("measure_clicked_marker", image, (click, radius, found.tolist()))
    stored = _read(key)
    if stored is not None and "centre_px" in stored:
        if stored["centre_px"] is None:
            return None
        centre = _finite_pair(stored["centre_px"])
        if centre is not None:
            return np.array(centre)
    centre = measure_clicked_marker(image, found, click, radius)
    _write(key, {"centre_px": None if centre is None else [float(centre[0]), float(centre[1])]})
    return centre


def _read(key: str) -> dict | None:
    """The entry stored under ``key``, or None (absent, unreadable, not ours, or another key's)."""
    try:
        data = read_json(detections_dir() / f"{key}.json")
    except (PlannerError, OSError):
        return None
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("key") != key:
        return None
    return data


def _write(key: str, fields: dict) -> None:
    """Store ``fields`` under ``key``; a cache that cannot be written is no error (computed next time)."""
    folder = detections_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        text = json.dumps({"format": FORMAT, "key": key, **fields}, allow_nan=False)
        write_bytes_atomic(folder / f"{key}.json", text.encode(), mode=0o600)
    except (OSError, ValueError):  # read-only or full disk; a non-finite value is not stored
        pass


def _finite_pair(value: object) -> tuple[float, float] | None:
    if not (isinstance(value, list) and len(value) == 2):
        return None
    if not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        return None
    return float(value[0]), float(value[1])


def _points(value: object) -> Array | None:
    """(K, 2) from a list of finite [x, y] pairs, or None."""
    if not isinstance(value, list):
        return None
    pairs = [_finite_pair(v) for v in value]
    if any(p is None for p in pairs):
        return None
    return np.array(pairs, dtype=np.float64).reshape(-1, 2)


def _snap_data(snap: SnapResult) -> dict:
    return {
        "point_px": list(snap.point_px),
        "click_px": list(snap.click_px),
        "feature": snap.feature,
        "moved_px": snap.moved_px,
        "reason": snap.reason,
    }


def _snaps(value: object) -> tuple[SnapResult, SnapResult] | None:
    """(entry, target) from their stored form, or None unless both are whole and plausible."""
    if not (isinstance(value, list) and len(value) == 2):
        return None
    snaps = []
    for item in value:
        if not isinstance(item, dict):
            return None
        point, click = _finite_pair(item.get("point_px")), _finite_pair(item.get("click_px"))
        feature, moved, reason = item.get("feature"), item.get("moved_px"), item.get("reason")
        if point is None or click is None or feature not in FEATURES or not isinstance(reason, str):
            return None
        if not (isinstance(moved, int | float) and not isinstance(moved, bool) and math.isfinite(moved) and moved >= 0):
            return None
        snaps.append(SnapResult(point, click, feature, float(moved), reason))
    return snaps[0], snaps[1]
