"""A case's calibration, computed once: ``calibrate_case`` results kept in the user's cache directory.

``planner3d plan`` on a case whose calibration was computed before (by ``calibrate``, ``plan`` or
the viewer) reads it back instead of detecting and fitting the spheres again. An entry is keyed by
the SHA-256 of everything the calibration depends on: the bytes of both calibration images and of
the calibration-object file, the case's nominal C-arm values and view poses, the model and
acceptance thresholds, and the planner's own source code (a new planner recalibrates). A changed
image or file is a new key, hence a new calibration.

Entries live in ``$PLANNER3D_CACHE_DIR``, else ``$XDG_CACHE_HOME/planner3d``, else
``~/.cache/planner3d`` (never in the case folder: recorded cases are not modified), in files
private to the user (they derive from patient images), written atomically. A folder that is not
the user's own, or that others may write, is not used (said through ``progress``).

An entry is plain JSON data (``io.records_json``: numbers and strings, rebuilt from the record
classes' own declared types, never an object named in the file), read through ``safe_files``
(a regular file of bounded size). Whoever can write an entry could also recompute any checksum
of it, so it is trusted only for what can be recomputed from it: it must be a calibration of
this case's views and object (same sphere ids, the object file's own centres); the matched
detections must be the stored blobs; each view's stored residuals must be what its stored
camera and distortion give for those detections; and the quality report, the plausibility
checks (coverage, nominal SID and poses, swapped views) and the acceptance verdict are
recomputed from the stored detections and cameras with today's thresholds and must agree with
the stored ones. Anything else is reported and the calibration computed and stored again.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
from dataclasses import replace
from pathlib import Path

import numpy as np

from planner3d.errors import PlannerError
from planner3d.geometry.camera import decompose_projection
from planner3d.geometry.plausibility import GeometryTolerances
from planner3d.geometry.quality import AcceptanceThresholds, QualityReport
from planner3d.io.case import RecordedCase
from planner3d.io.images import image_size, write_bytes_atomic
from planner3d.io.records_json import from_plain, to_plain
from planner3d.safe_files import read_json
from planner3d.workflow.calibrate import (
    CaseCalibration,
    Progress,
    calibrate_case,
    check_not_swapped,
    judge_calibration,
)
from planner3d.workflow.precalibrated import check_distortion_maps_image, precalibrated_calibration

#: Changes whenever the entry layout changes (old entries are then ignored).
FORMAT = "planner3d-calibration-cache"
VERSION = 2
SUFFIX = ".calibration.json"
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]
#: A stored residual and its recomputation may differ by this much (floating point only), px.
RESIDUAL_TOLERANCE_PX = 1e-6
#: Recomputed report figures agree with the stored ones to this (relative, and absolute in mm/px).
FIGURE_TOLERANCE = 1e-6


def cache_dir() -> Path:
    """``$PLANNER3D_CACHE_DIR``, else ``$XDG_CACHE_HOME/planner3d``, else ``~/.cache/planner3d``."""
    if os.environ.get("PLANNER3D_CACHE_DIR"):
        return Path(os.environ["PLANNER3D_CACHE_DIR"]).expanduser()
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]).expanduser() / "planner3d"
    return Path.home() / ".cache" / "planner3d"


def calibration_key(case: RecordedCase, model: str, thresholds: AcceptanceThresholds) -> str:
    """The hex SHA-256 of everything ``calibrate_case`` reads for this case (see the module doc)."""
    h = hashlib.sha256(f"{FORMAT} {VERSION}\n".encode())
    h.update(repr((model, thresholds, case.carm, [(v.name, v.orbital_deg, v.lateral_mm) for v in case.views])).encode())
    files = [case.image_path(v.name, "calibration") for v in case.views] + [case.folder / case.calibration_object]
    files += [p for p in (case.second_calibration_path(v.name) for v in case.views) if p is not None]  # issue 21.3
    for path in files:
        h.update(b"\0file\0" + _file_digest(path))
    h.update(b"\0code\0" + code_fingerprint())
    return h.hexdigest()


def code_fingerprint() -> bytes:
    """SHA-256 over the planner's source files (a changed planner never reads an old calibration)."""
    h = hashlib.sha256()
    for path in sorted(_PACKAGE_ROOT.rglob("*.py")):
        h.update(path.relative_to(_PACKAGE_ROOT).as_posix().encode() + b"\0" + path.read_bytes())
    return h.digest()


def folder_problem(folder: Path) -> str | None:
    """Why ``folder`` may not hold calibration entries (not ours, writable by others), or None."""
    try:
        st = os.stat(folder)
    except (FileNotFoundError, NotADirectoryError):
        return None  # created private when the first entry is written
    except OSError as exc:
        return f"{folder} cannot be read ({exc.strerror or exc})"
    if not stat.S_ISDIR(st.st_mode):
        return f"{folder} is not a folder"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return f"{folder} belongs to another user (uid {st.st_uid}): anyone who owns it could forge entries"
    if st.st_mode & 0o022:
        return (
            f"{folder} is writable by others (mode {oct(st.st_mode & 0o777)}): "
            f"anyone could forge entries; `chmod go-w {folder}` to use it"
        )
    return None


def cached_calibrate_case(
    case: RecordedCase,
    model: str = "intensifier",
    thresholds: AcceptanceThresholds = AcceptanceThresholds(),
    progress: Progress | None = None,
    *,
    use_cache: bool = True,
) -> CaseCalibration:
    """``calibrate_case``, read from the cache when this exact calibration was computed before.

    A pre-calibrated case gives its calibration files' cameras (``precalibrated_calibration``:
    nothing to detect, nothing cached). With ``use_cache=False`` the cache is neither read nor
    written; a case without calibration image files to key on is calibrated without the cache. A
    cache that cannot be written (read-only home, full disk) or may not be trusted (another
    user's, writable by others) is reported through ``progress`` and the result returned anyway.
    """
    report = progress or (lambda stage, fraction: None)
    if case.precalibrated:
        return precalibrated_calibration(case)
    if not use_cache:
        return calibrate_case(case, model=model, thresholds=thresholds, progress=progress)
    try:
        key = calibration_key(case, model, thresholds)
    except (PlannerError, OSError):  # no calibration images to key on (an in-memory case)
        return calibrate_case(case, model=model, thresholds=thresholds, progress=progress)
    folder = cache_dir()
    problem = folder_problem(folder)
    if problem is not None:
        report(f"calibration cache not used: {problem}", 0.0)
        return calibrate_case(case, model=model, thresholds=thresholds, progress=progress)
    path = folder / (key + SUFFIX)
    if os.path.lexists(path):
        try:
            cached = read_entry(path, key, case, thresholds)
        except PlannerError as exc:
            report(f"calibration cache entry ignored, calibrating again: {exc}", 0.0)
        else:
            report(f"calibration read from the cache ({path})", 1.0)
            return cached
    result = calibrate_case(case, model=model, thresholds=thresholds, progress=progress)
    try:
        write_entry(path, key, result)
    except OSError as exc:
        report(f"calibration not cached: cannot write {path} ({exc.strerror or exc})", 1.0)
    else:
        report(f"calibration cached in {path}", 1.0)
    return result


def entry_json(key: str, result: CaseCalibration) -> dict:
    """The JSON object of an entry: its format, its key and the calibration as plain data."""
    return {"format": FORMAT, "version": VERSION, "key": key, "calibration": to_plain(result)}


def write_entry(path: Path, key: str, result: CaseCalibration) -> None:
    """Store ``result`` under ``key`` at ``path``, atomically and private to the user (mode 0600)."""
    text = json.dumps(entry_json(key, result), allow_nan=False, separators=(",", ":"))
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    write_bytes_atomic(path, text.encode("utf-8"), mode=0o600)


def read_entry(
    path: Path, key: str, case: RecordedCase, thresholds: AcceptanceThresholds = AcceptanceThresholds()
) -> CaseCalibration:
    """The entry at ``path`` once it passes every check of the module doc.

    Raises:
        PlannerError: the first check it fails (the file, the field or the figure named).
    """
    try:
        st = os.stat(path)
    except OSError as exc:
        raise PlannerError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if hasattr(os, "getuid") and stat.S_ISREG(st.st_mode) and (st.st_uid != os.getuid() or st.st_mode & 0o022):
        raise PlannerError(f"{path}: not the user's own private file (uid {st.st_uid}, mode {oct(st.st_mode & 0o777)})")
    data = read_json(path, "cache")  # a regular file (no FIFO, no device), size-capped, bounded JSON
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("version") != VERSION:
        raise PlannerError(f"{path}: not a calibration cache entry of this planner ({FORMAT} {VERSION})")
    if data.get("key") != key:
        raise PlannerError(f"{path}: field 'key': the entry is for another case or planner")
    try:
        result = from_plain(CaseCalibration, data.get("calibration"), "calibration")
    except PlannerError as exc:
        raise PlannerError(f"{path}: {exc}") from None
    problem, report = entry_problem(result, case, thresholds)
    if problem is not None:
        raise PlannerError(f"{path}: {problem}")
    return replace(result, report=report)  # the recomputed report (its per-sphere arrays too)


def entry_problem(
    result: CaseCalibration,
    case: RecordedCase,
    thresholds: AcceptanceThresholds = AcceptanceThresholds(),
    tolerances: GeometryTolerances = GeometryTolerances(),
) -> tuple[str | None, QualityReport | None]:
    """The first way a stored calibration does not hold against this case (module doc), or None;
    and the report recomputed from its detections and cameras (None when it could not be)."""
    names = [v.name for v in case.views]
    parts = {"views": result.views, "results": result.results, "detections_raw": result.detections_raw}
    parts["missing"] = result.missing
    for label, part in parts.items():
        if list(part) != names:
            return f"field 'calibration.{label}': views {list(part)[:4]}, the case has {names}", None
    objects = case.load_calibration_object()
    if result.object != objects:
        return "field 'calibration.object': not the case's calibration-object file", None
    ids = np.array(objects.ids)
    size = image_size(case.image_path(names[0], "calibration"))
    found = {}
    for name in names:
        problem = _view_problem(name, result, objects) or _camera_problem(name, result.views[name], size)
        if problem is not None:
            return problem, None
        found[name] = result.results[name].match.found
        if tuple(result.missing[name]) != tuple(ids[~found[name]]):
            return f"field 'calibration.missing.{name}': not the spheres left unmatched", None
    both = found[names[0]] & found[names[1]]
    if tuple(result.sphere_ids) != tuple(ids[both]):
        return "field 'calibration.sphere_ids': not the spheres matched in both views", None
    for name in names:
        if not np.array_equal(result.detections_raw[name], result.results[name].centres_raw_px[both], equal_nan=True):
            return f"field 'calibration.detections_raw.{name}': not the view's matched detections", None
    shape = image_size(case.image_path(names[0], "calibration"))[::-1]
    try:
        with np.errstate(all="ignore"):  # a forged camera's rays may be parallel: said below, not warned
            check_not_swapped(case, names, result.results, shape)
            report, _ = judge_calibration(case, objects, result.results, shape, thresholds, tolerances)
    except (PlannerError, ValueError, np.linalg.LinAlgError) as exc:
        return f"its cameras do not give a quality report ({exc})", None
    return _report_problem(result.report, report), report


def _view_problem(name: str, result: CaseCalibration, objects) -> str | None:
    where = f"field 'calibration.results.{name}"
    view = result.results[name]
    calibration = result.views[name]
    if to_plain(view.calibration) != to_plain(calibration):
        return f"{where}.calibration': not the view's calibration in 'views'"
    P = np.asarray(calibration.P)
    if P.shape != (3, 4) or not np.all(np.isfinite(P)):
        return f"field 'calibration.views.{name}.P': not a finite 3 x 4 camera"
    index = view.match.detection_of_sphere
    centres = view.centres_raw_px
    blobs = view.detections.centres_px
    if index.shape != (len(objects),) or centres.shape != (len(objects), 2) or blobs.ndim != 2 or blobs.shape[1] != 2:
        return f"{where}.match': not one entry per sphere of the object"
    if np.any(index < -1) or np.any(index >= len(blobs)):
        return f"{where}.match.detection_of_sphere': names blobs that were not detected"
    found = index >= 0
    if not np.array_equal(centres[found], blobs[index[found]]) or not np.all(np.isnan(centres[~found])):
        return f"{where}.centres_raw_px': not the detected blobs the match names"
    residuals = np.asarray(calibration.residuals_px)
    if residuals.shape != (int(found.sum()), 2):
        return f"field 'calibration.views.{name}.residuals_px': not one residual per matched sphere"
    with np.errstate(all="ignore"):
        again = calibration.project_raw(objects.centres_mm[found]) - centres[found]
    if not np.allclose(again, residuals, rtol=0.0, atol=RESIDUAL_TOLERANCE_PX):
        worst = float(np.nanmax(np.abs(again - residuals))) if np.isfinite(again).any() else float("inf")
        return (
            f"field 'calibration.views.{name}': its camera and distortion do not give its stored residuals "
            f"for its detections (up to {worst:.3g} px apart)"
        )
    return None


def _camera_problem(name: str, view, size: tuple[int, int]) -> str | None:
    """Why a stored view is no camera the planner can use over the image (its source at infinity, a
    distortion that sends pixels to non-finite positions), or None: said before the report is
    recomputed, so that no deeper check meets it."""
    try:
        with np.errstate(all="ignore"):  # entries of 1e300 overflow: no camera, said below
            decompose_projection(view.P)
    except (PlannerError, np.linalg.LinAlgError):
        return f"field 'calibration.views.{name}.P': expected a finite camera, got one whose source is at infinity"
    try:
        check_distortion_maps_image(view.distortion, size, f"field 'calibration.views.{name}.distortion'")
    except PlannerError as exc:
        return str(exc)
    return None


def _report_problem(stored, recomputed) -> str | None:
    if stored.accepted != recomputed.accepted or tuple(stored.reasons) != tuple(recomputed.reasons):
        verdict = "accepted" if recomputed.accepted else "rejected: " + "; ".join(recomputed.reasons)
        return (
            f"field 'calibration.report': the stored verdict ({'accepted' if stored.accepted else 'rejected'}) "
            f"is not what its detections and cameras give today ({verdict[:300]})"
        )
    a, b = stored.to_dict(), recomputed.to_dict()
    if _figures(a) != _figures(b) or not np.allclose(
        _numbers(a), _numbers(b), rtol=FIGURE_TOLERANCE, atol=FIGURE_TOLERANCE, equal_nan=True
    ):
        return "field 'calibration.report': its figures are not what its detections and cameras give"
    return None


def _figures(data: object, path: str = "") -> list[str]:
    """The paths of the numbers of a JSON object (its shape, for comparing two reports)."""
    if isinstance(data, dict):
        return [p for k, v in data.items() for p in _figures(v, f"{path}.{k}")]
    if isinstance(data, list):
        return [p for i, v in enumerate(data) for p in _figures(v, f"{path}[{i}]")]
    return [path] if isinstance(data, (int, float)) and not isinstance(data, bool) else []


def _numbers(data: object) -> list[float]:
    if isinstance(data, dict):
        return [x for v in data.values() for x in _numbers(v)]
    if isinstance(data, list):
        return [x for v in data for x in _numbers(v)]
    return [float(data)] if isinstance(data, (int, float)) and not isinstance(data, bool) else []


def _file_digest(path: Path) -> bytes:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").digest()
