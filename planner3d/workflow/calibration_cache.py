"""A case's calibration, computed once: ``calibrate_case`` results kept in the user's cache directory.

``planner3d plan`` on a case whose calibration was computed before (by ``calibrate``, ``plan`` or
the viewer) reads it back instead of detecting and fitting the spheres again. An entry is keyed by
the SHA-256 of everything the calibration depends on: the bytes of both calibration images and of
the calibration-object file, the case's nominal C-arm values and view poses, the model and
acceptance thresholds, and the planner's own source code (a new planner recalibrates). A changed
image or file is a new key, hence a new calibration.

Entries live in ``$PLANNER3D_CACHE_DIR``, else ``$XDG_CACHE_HOME/planner3d``, else
``~/.cache/planner3d`` (never in the case folder: recorded cases are not modified), in files
private to the user (they derive from patient images), written atomically. An entry is trusted
only after checks: its header and its payload's SHA-256, its key, the classes it unpickles
(planner3d's records, numpy arrays, plain Python values), and the result's shape against the case;
anything else is ignored and the calibration is computed and stored again.
"""

from __future__ import annotations

import hashlib
import io
import os
import pickle
from pathlib import Path

import numpy as np

from planner3d.errors import PlannerError
from planner3d.geometry.quality import AcceptanceThresholds
from planner3d.io.case import RecordedCase
from planner3d.io.images import write_bytes_atomic
from planner3d.workflow.calibrate import CaseCalibration, Progress, calibrate_case, require_calibration_images

#: Changes whenever the entry layout changes (old entries are then ignored).
FORMAT = b"planner3d-calibration-cache 1\n"
SUFFIX = ".calibration"
#: numpy names an entry may use (arrays, dtypes and scalars).
_NUMPY_NAMES = frozenset(
    {"_reconstruct", "_frombuffer", "ndarray", "dtype", "scalar", "float64", "int64", "bool_", "str_"}
)
_PACKAGE_ROOT = Path(__file__).resolve().parents[1]
#: builtins an entry may name (pickle's reconstruction of dataclasses and containers).
_SAFE_BUILTINS = frozenset(
    {
        "object",
        "tuple",
        "list",
        "dict",
        "set",
        "frozenset",
        "str",
        "bytes",
        "int",
        "float",
        "bool",
        "complex",
        "slice",
        "range",
    }
)


def cache_dir() -> Path:
    """``$PLANNER3D_CACHE_DIR``, else ``$XDG_CACHE_HOME/planner3d``, else ``~/.cache/planner3d``."""
    if os.environ.get("PLANNER3D_CACHE_DIR"):
        return Path(os.environ["PLANNER3D_CACHE_DIR"]).expanduser()
    if os.environ.get("XDG_CACHE_HOME"):
        return Path(os.environ["XDG_CACHE_HOME"]).expanduser() / "planner3d"
    return Path.home() / ".cache" / "planner3d"


def calibration_key(case: RecordedCase, model: str, thresholds: AcceptanceThresholds) -> str:
    """The hex SHA-256 of everything ``calibrate_case`` reads for this case (see the module doc)."""
    h = hashlib.sha256(FORMAT)
    h.update(repr((model, thresholds, case.carm, [(v.name, v.orbital_deg, v.lateral_mm) for v in case.views])).encode())
    files = [case.image_path(v.name, "calibration") for v in case.views] + [case.folder / case.calibration_object]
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


def cached_calibrate_case(
    case: RecordedCase,
    model: str = "intensifier",
    thresholds: AcceptanceThresholds = AcceptanceThresholds(),
    progress: Progress | None = None,
    *,
    use_cache: bool = True,
) -> CaseCalibration:
    """``calibrate_case``, read from the cache when this exact calibration was computed before.

    With ``use_cache=False`` the cache is neither read nor written; a case without calibration
    image files to key on is calibrated without the cache. A cache that cannot be written
    (read-only home, full disk) is reported through ``progress`` and the result returned anyway.
    """
    report = progress or (lambda stage, fraction: None)
    require_calibration_images(case)  # before hashing files a pre-calibrated case does not have
    if not use_cache:
        return calibrate_case(case, model=model, thresholds=thresholds, progress=progress)
    try:
        key = calibration_key(case, model, thresholds)
    except (PlannerError, OSError):  # no calibration images to key on (an in-memory or pre-calibrated case)
        return calibrate_case(case, model=model, thresholds=thresholds, progress=progress)
    path = cache_dir() / (key + SUFFIX)
    cached = read_entry(path, key, case)
    if cached is not None:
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


def write_entry(path: Path, key: str, result: CaseCalibration) -> None:
    """Store ``result`` under ``key`` at ``path``, atomically and private to the user (mode 0600)."""
    payload = pickle.dumps((key, result), protocol=pickle.HIGHEST_PROTOCOL)
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    write_bytes_atomic(path, FORMAT + hashlib.sha256(payload).digest() + payload, mode=0o600)


def read_entry(path: Path, key: str, case: RecordedCase) -> CaseCalibration | None:
    """The entry at ``path`` if it passes every check (module doc), else None."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    head, digest, payload = data[: len(FORMAT)], data[len(FORMAT) : len(FORMAT) + 32], data[len(FORMAT) + 32 :]
    if head != FORMAT or hashlib.sha256(payload).digest() != digest:
        return None
    try:
        stored_key, result = _RecordsOnly(io.BytesIO(payload)).load()
    except Exception:  # noqa: BLE001 - any failure to rebuild the entry means: compute again
        return None
    if stored_key != key or not _plausible(result, case):
        return None
    return result


def _plausible(result: object, case: RecordedCase) -> bool:
    """The entry is a calibration of this case's views, with finite cameras."""
    if not isinstance(result, CaseCalibration):
        return False
    names = [v.name for v in case.views]
    if list(result.views) != names or list(result.results) != names or list(result.detections_raw) != names:
        return False
    for name in names:
        P = np.asarray(result.views[name].P)
        if P.shape != (3, 4) or not np.all(np.isfinite(P)):
            return False
        if np.shape(result.detections_raw[name]) != (len(result.sphere_ids), 2):
            return False
    return set(result.sphere_ids) <= set(result.object.ids)


class _RecordsOnly(pickle.Unpickler):
    """An unpickler that rebuilds only planner3d's records, numpy arrays and plain Python values."""

    def find_class(self, module: str, name: str):
        top = module.split(".")[0]
        allowed = (module == "builtins" and name in _SAFE_BUILTINS) or (module, name) == ("copyreg", "_reconstructor")
        if allowed or (top == "numpy" and name in _NUMPY_NAMES):
            return super().find_class(module, name)
        if top == "planner3d":
            found = super().find_class(module, name)
            if isinstance(found, type):  # a record's class, never a function
                return found
        raise pickle.UnpicklingError(f"{module}.{name} is not allowed in a calibration cache entry")


def _file_digest(path: Path) -> bytes:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").digest()
