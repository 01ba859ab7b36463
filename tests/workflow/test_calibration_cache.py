"""The calibration cache: computed once, read back only when every input is the same and the entry checks out."""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

import planner3d.workflow.calibration_cache as cache
from planner3d.errors import PlannerError
from planner3d.geometry.camera import decompose_projection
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


def _forge(entry: Path, change) -> None:
    """Rewrite the entry's JSON through ``change(data)`` (the forger knows the format; no checksum stops them)."""
    data = json.loads(entry.read_text())
    change(data)
    entry.write_text(json.dumps(data))


def _moved_camera(data: dict, factor: float) -> None:
    """The 20deg camera moved ``factor`` x along the baseline from the 0deg one (K and R kept)."""
    cal = data["calibration"]
    P = {n: np.reshape(cal["views"][n]["P"]["values"], (3, 4)) for n in ("0deg", "20deg")}
    C0 = decompose_projection(P["0deg"])[2]
    K, R, C = decompose_projection(P["20deg"])
    moved = K @ R @ np.hstack([np.eye(3), -(C0 + factor * (C - C0))[:, None]])
    moved *= np.linalg.norm(P["20deg"]) / np.linalg.norm(moved)
    for block in (cal["views"]["20deg"], cal["results"]["20deg"]["calibration"]):
        block["P"]["values"] = moved.reshape(-1).tolist()
    match = cal["results"]["20deg"]["match"]
    if match["calibration"] is not None:
        match["calibration"]["P"]["values"] = moved.reshape(-1).tolist()


def _residuals_recomputed(data: dict, case) -> None:
    """A careful forger also rewrites each view's residuals to match the moved camera."""
    cal = data["calibration"]
    result = cache.from_plain(cache.CaseCalibration, cal, "calibration")
    objects = case.load_calibration_object()
    for name, view in result.results.items():
        found = view.match.found
        residuals = view.calibration.project_raw(objects.centres_mm[found]) - view.centres_raw_px[found]
        for block in (cal["views"][name], cal["results"][name]["calibration"]):
            block["residuals_px"]["values"] = residuals.reshape(-1).tolist()


@pytest.mark.parametrize(
    "forgery",
    [
        "camera x1.3 along the baseline",
        "camera x1.15, residuals recomputed",
        "camera x0.8, residuals recomputed",
        "rejected re-written as accepted",
        "object constructor",
        "old pickle entry",
        "one detection moved",
        "another object file",
        "truncated",
        "not JSON",
        "wrong key",
    ],
)
def test_a_forged_or_damaged_entry_is_recomputed_not_trusted(
    private_cache, case_copy, counted, forgery, tmp_path, capsys
) -> None:
    case = load_case(case_copy)
    strict = cache.AcceptanceThresholds(1e-9, 1e-9, 1e-9) if "rejected" in forgery else None
    thresholds = strict or cache.AcceptanceThresholds()
    good = cache.cached_calibrate_case(case, thresholds=thresholds)
    (entry,) = _entries(private_cache)
    planted = tmp_path / "planted-by-the-entry"
    if forgery == "camera x1.3 along the baseline":
        _forge(entry, lambda d: _moved_camera(d, 1.3))
    elif forgery.startswith("camera x1.15"):
        _forge(entry, lambda d: (_moved_camera(d, 1.15), _residuals_recomputed(d, case)))
    elif forgery.startswith("camera x0.8"):
        _forge(entry, lambda d: (_moved_camera(d, 0.8), _residuals_recomputed(d, case)))
    elif forgery == "rejected re-written as accepted":
        assert not good.accepted

        def accept(d):
            d["calibration"]["report"]["accepted"] = True
            d["calibration"]["report"]["reasons"] = []

        _forge(entry, accept)
    elif forgery == "object constructor":  # what the pickle loader used to build and run
        constructor = {"__class__": "planner3d.rehearsal.history.AttemptHistory", "args": [str(planted)]}
        _forge(entry, lambda d: d["calibration"].update(report=constructor))
    elif forgery == "old pickle entry":
        entry.write_bytes(b"planner3d-calibration-cache 1\n" + bytes(32) + pickle.dumps((planted, print)))
    elif forgery == "one detection moved":

        def move(d):
            d["calibration"]["detections_raw"]["0deg"]["values"][0] += 3.0

        _forge(entry, move)
    elif forgery == "another object file":

        def shift(d):
            d["calibration"]["object"]["centres_mm"]["values"][0] += 1.0

        _forge(entry, shift)
    elif forgery == "truncated":
        entry.write_bytes(entry.read_bytes()[:-100])
    elif forgery == "not JSON":
        entry.write_bytes(b"\x80\x04not json")
    else:
        _forge(entry, lambda d: d.update(key="0" * 64))
    said: list[str] = []
    again = cache.cached_calibrate_case(
        load_case(case_copy), thresholds=thresholds, progress=lambda stage, _: said.append(stage)
    )
    assert len(counted) == 2, "the forged entry was trusted"
    assert any(s.startswith("calibration cache entry ignored") and str(entry) in s for s in said), said
    assert not planted.exists() and "planted" not in capsys.readouterr().out
    assert again.to_dict() == good.to_dict() and again.accepted == good.accepted
    assert cache.read_entry(entry, entry.name.removesuffix(cache.SUFFIX), case, thresholds) is not None


def test_an_entry_holds_only_plain_data(private_cache, case_copy) -> None:
    cache.cached_calibrate_case(load_case(case_copy))
    (entry,) = _entries(private_cache)
    data = json.loads(entry.read_text())

    def kinds(value):
        if isinstance(value, dict):
            return set().union(*(kinds(v) for v in value.values()), {dict})
        if isinstance(value, list):
            return set().union(*(kinds(v) for v in value), {list})
        return {type(value)}

    assert kinds(data) <= {dict, list, str, int, float, bool, type(None)}
    assert data["format"] == cache.FORMAT and set(data["calibration"]) == {
        "views",
        "results",
        "sphere_ids",
        "detections_raw",
        "missing",
        "report",
        "object",
    }


@pytest.mark.parametrize("kind", ["fifo", "dev zero link", "3 GiB", "folder"])
def test_an_entry_that_is_no_regular_small_file_is_refused_at_once(
    private_cache, case_copy, counted, kind, monkeypatch
) -> None:
    case = load_case(case_copy)
    good = cache.cached_calibrate_case(case)
    (entry,) = _entries(private_cache)
    entry.unlink()
    if kind == "fifo":
        os.mkfifo(entry)
    elif kind == "dev zero link":
        entry.symlink_to("/dev/zero")
    elif kind == "3 GiB":
        with open(entry, "wb") as f:
            f.truncate(3 << 30)  # sparse: no disk used
    else:
        entry.mkdir()
    monkeypatch.setattr(cache, "write_entry", lambda *a: None)  # keep the planted entry in place
    said: list[str] = []
    again = cache.cached_calibrate_case(load_case(case_copy), progress=lambda stage, _: said.append(stage))
    assert len(counted) == 2 and again.to_dict() == good.to_dict()
    assert any("ignored" in s and ("not a regular file" in s or "MiB allowed" in s) for s in said), said


@pytest.mark.parametrize("kind", ["writable by others", "another user's"])
def test_a_cache_folder_others_could_write_is_not_used(tmp_path, monkeypatch, case_copy, counted, kind) -> None:
    folder = tmp_path / "shared-cache"
    folder.mkdir()
    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(folder))
    if kind == "writable by others":
        folder.chmod(0o777)
    else:
        monkeypatch.setattr(os, "getuid", lambda: os.stat(folder).st_uid + 1)
    said: list[str] = []
    for _ in range(2):
        cache.cached_calibrate_case(load_case(case_copy), progress=lambda stage, _: said.append(stage))
    assert len(counted) == 2 and not any(folder.iterdir()), "the untrusted folder was read or written"
    expected = "writable by others" if kind == "writable by others" else "belongs to another user"
    assert sum(s.startswith("calibration cache not used") and expected in s for s in said) == 2, said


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
