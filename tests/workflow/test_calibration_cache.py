"""The calibration cache: computed once, read back only when every input is the same and the entry checks out."""

from __future__ import annotations

import hashlib
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

import planner3d.workflow.calibration_cache as cache
from planner3d.errors import PlannerError
from planner3d.io.case import load_case
from planner3d.io.images import read_image, write_image
from planner3d.paths import assets_dir


@pytest.fixture()
def private_cache(tmp_path: Path, monkeypatch) -> Path:
    folder = tmp_path / "cache"
    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(folder))
    return folder


@pytest.fixture()
def case_copy(tmp_path: Path) -> Path:
    folder = tmp_path / "case"
    shutil.copytree(assets_dir() / "cases" / "rep1-run1", folder)
    return folder


@pytest.fixture()
def counted(monkeypatch) -> list:
    """Every real calibration run through the cache module is recorded here."""
    calls: list = []
    real = cache.calibrate_case

    def counting(case, **kwargs):
        calls.append(case.folder)
        return real(case, **kwargs)

    monkeypatch.setattr(cache, "calibrate_case", counting)
    return calls


def _entries(folder: Path) -> list[Path]:
    return sorted(folder.glob("*" + cache.SUFFIX))


def test_cache_directory_follows_the_environment(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(tmp_path / "a"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "x"))
    assert cache.cache_dir() == tmp_path / "a"
    monkeypatch.delenv("PLANNER3D_CACHE_DIR")
    assert cache.cache_dir() == tmp_path / "x" / "planner3d"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache.cache_dir() == tmp_path / "home" / ".cache" / "planner3d"


def test_second_calibration_is_read_back_equal_and_the_case_is_untouched(private_cache, case_copy, counted) -> None:
    before = sorted((p.name, p.read_bytes()) for p in case_copy.iterdir())
    first = cache.cached_calibrate_case(load_case(case_copy))
    second = cache.cached_calibrate_case(load_case(case_copy))
    assert len(counted) == 1 and len(_entries(private_cache)) == 1
    for name in first.views:
        np.testing.assert_array_equal(first.views[name].P, second.views[name].P)
        np.testing.assert_array_equal(first.detections_raw[name], second.detections_raw[name])
    assert first.to_dict() == second.to_dict()
    assert sorted((p.name, p.read_bytes()) for p in case_copy.iterdir()) == before
    assert (
        oct(private_cache.stat().st_mode & 0o777) == "0o700"
        and oct(_entries(private_cache)[0].stat().st_mode & 0o777) == "0o600"
    )


def test_a_changed_image_or_object_file_means_a_new_calibration(private_cache, case_copy, counted) -> None:
    case = load_case(case_copy)
    key = cache.calibration_key(case, "intensifier", cache.AcceptanceThresholds())
    cache.cached_calibrate_case(case)
    image_path = case.image_path("0deg", "calibration")
    image = read_image(image_path)
    image[0, 0] ^= 1  # one grey level of one corner pixel
    write_image(image_path, image)
    changed = load_case(case_copy)
    assert cache.calibration_key(changed, "intensifier", cache.AcceptanceThresholds()) != key
    cache.cached_calibrate_case(changed)
    assert len(counted) == 2
    objects = case_copy / case.calibration_object
    objects.write_text(objects.read_text() + "\n")
    assert cache.calibration_key(load_case(case_copy), "intensifier", cache.AcceptanceThresholds()) != key
    assert cache.calibration_key(changed, "thesis_radial", cache.AcceptanceThresholds()) != cache.calibration_key(
        changed, "intensifier", cache.AcceptanceThresholds()
    )


def _tamper(path: Path, payload: bytes) -> None:
    path.write_bytes(cache.FORMAT + hashlib.sha256(payload).digest() + payload)


class _Boom:
    """Unpickling this would call ``print`` with a marker: a cache entry must never do so."""

    def __reduce__(self):
        return (print, ("UNPICKLED-CODE-RAN",))


@pytest.mark.parametrize(
    "damage", ["truncated", "flipped byte", "foreign code", "wrong key", "not a calibration", "empty"]
)
def test_a_bad_entry_is_ignored_and_rebuilt(private_cache, case_copy, counted, damage, capsys) -> None:
    case = load_case(case_copy)
    good = cache.cached_calibrate_case(case)
    (entry,) = _entries(private_cache)
    data = entry.read_bytes()
    key = entry.name.removesuffix(cache.SUFFIX)
    if damage == "truncated":
        entry.write_bytes(data[: len(data) // 2])
    elif damage == "flipped byte":
        entry.write_bytes(data[:-10] + bytes([data[-10] ^ 0xFF]) + data[-9:])
    elif damage == "foreign code":
        _tamper(entry, pickle.dumps((key, _Boom())))
    elif damage == "wrong key":
        _tamper(entry, pickle.dumps(("0" * 64, good)))
    elif damage == "not a calibration":
        _tamper(entry, pickle.dumps((key, {"views": {}})))
    else:
        entry.write_bytes(b"")
    again = cache.cached_calibrate_case(load_case(case_copy))
    assert len(counted) == 2, "the bad entry was trusted"
    assert "UNPICKLED-CODE-RAN" not in capsys.readouterr().out
    assert again.to_dict() == good.to_dict()
    assert cache.read_entry(entry, key, case) is not None, "the rebuilt entry is valid again"


def test_no_cache_neither_reads_nor_writes(private_cache, case_copy, counted) -> None:
    cache.cached_calibrate_case(load_case(case_copy), use_cache=False)
    assert not private_cache.exists()
    cache.cached_calibrate_case(load_case(case_copy))
    cache.cached_calibrate_case(load_case(case_copy), use_cache=False)
    assert len(counted) == 3


def test_an_unwritable_cache_still_gives_the_calibration(tmp_path: Path, monkeypatch, case_copy) -> None:
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where the cache folder would be")
    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(blocker / "cache"))
    said: list[str] = []
    result = cache.cached_calibrate_case(load_case(case_copy), progress=lambda stage, _: said.append(stage))
    assert result.accepted and any(s.startswith("calibration not cached") for s in said)


def test_a_case_without_image_files_to_key_on_is_calibrated_without_the_cache(
    private_cache, case_copy, counted
) -> None:
    case = load_case(case_copy)
    object.__setattr__(case, "folder", None)  # an in-memory case: nothing on disk to hash
    with pytest.raises(PlannerError):
        cache.calibration_key(case, "intensifier", cache.AcceptanceThresholds())
    with pytest.raises(PlannerError):  # calibrate_case itself needs the files: its own error comes through
        cache.cached_calibrate_case(case)
    assert len(counted) == 1 and not private_cache.exists()
