"""The detection cache: what it reads back is what was computed, and anything else is computed again."""

from __future__ import annotations

import json
import re
import stat

import numpy as np
import pytest

import planner3d.workflow.detection_cache as cache
from planner3d.io.case import load_case
from planner3d.paths import resolve_case


@pytest.fixture()
def view(tmp_path, monkeypatch):
    """A bundled case's 0° target image and its recorded entry and target clicks; a private cache."""
    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(tmp_path / "cache"))
    case = load_case(resolve_case("rep1-run1"))
    selection = case.selections["0deg"]
    return case.load_image("0deg", "target"), selection.entry, selection.target


@pytest.fixture(scope="module")
def snapped():
    """The real entry and target snaps of ``view``, computed once for the module."""
    case = load_case(resolve_case("rep1-run1"))
    selection = case.selections["0deg"]
    return cache.snap_entry_target(case.load_image("0deg", "target"), selection.entry, selection.target)


def _refuse(*_args, **_kwargs):
    raise AssertionError("computed although cached")


def _entries() -> list:
    return sorted(cache.detections_dir().glob("*.json"))


def test_a_snap_read_back_is_the_snap_computed_and_is_not_computed_again(view, monkeypatch) -> None:
    image, entry, target = view
    computed = cache.snap_entry_target(image, entry, target)
    assert cache.cached_snap_entry_target(image, entry, target) == computed  # computed and stored
    (path,) = _entries()
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert json.loads(path.read_text())["format"] == cache.FORMAT  # plain JSON
    monkeypatch.setattr(cache, "snap_entry_target", _refuse)
    assert cache.cached_snap_entry_target(image, entry, target) == computed  # read back, exactly
    with pytest.raises(AssertionError, match="computed although cached"):
        cache.cached_snap_entry_target(image, np.add(entry, (0.5, 0.0)), target)  # another click: another key


def test_another_image_content_is_another_entry(view, monkeypatch) -> None:
    image, entry, target = view
    cache.cached_snap_entry_target(image, entry, target)
    changed = image.copy()
    changed[0, 0] ^= 1
    monkeypatch.setattr(cache, "snap_entry_target", _refuse)
    with pytest.raises(AssertionError, match="computed although cached"):
        cache.cached_snap_entry_target(changed, entry, target)


@pytest.mark.parametrize(
    "spoil",
    [
        lambda data: "{not json",
        lambda data: json.dumps({**data, "key": "0" * 64}),
        lambda data: json.dumps({**data, "format": "planner3d-detections 0"}),
        lambda data: json.dumps({**data, "snaps": data["snaps"][:1]}),
        lambda data: json.dumps({**data, "snaps": [{**data["snaps"][0], "feature": "ring"}, data["snaps"][1]]}),
        lambda data: json.dumps({**data, "snaps": [{**data["snaps"][0], "point_px": [1.0]}, data["snaps"][1]]}),
        lambda data: json.dumps({**data, "snaps": [{**data["snaps"][0], "moved_px": -1.0}, data["snaps"][1]]}),
        lambda data: re.sub(r'"moved_px": [0-9.e-]+', '"moved_px": 1e999', json.dumps(data), count=1),
        lambda data: json.dumps([data]),
    ],
    ids=[
        "not-json",
        "other-key",
        "other-format",
        "one-snap",
        "bad-feature",
        "short-point",
        "negative",
        "overflow",
        "list",
    ],
)
def test_a_spoilt_entry_is_ignored_and_replaced(view, snapped, monkeypatch, spoil) -> None:
    image, entry, target = view
    calls = []
    monkeypatch.setattr(cache, "snap_entry_target", lambda *a: calls.append(a) or snapped)  # the real snaps, once
    assert cache.cached_snap_entry_target(image, entry, target) == snapped and len(calls) == 1
    (path,) = _entries()
    path.write_text(spoil(json.loads(path.read_text())))
    assert cache.cached_snap_entry_target(image, entry, target) == snapped
    assert len(calls) == 2  # computed again
    assert cache.cached_snap_entry_target(image, entry, target) == snapped and len(calls) == 2  # and stored again


def test_marker_candidates_and_a_missed_marker_are_read_back_exactly(view, monkeypatch) -> None:
    image, _, _ = view
    radius = (4.0, 9.0)
    candidates = cache.cached_marker_candidates(image, radius, "the 0° target image")
    assert candidates.shape[1] == 2 and len(candidates) >= 4
    click = candidates[0] + (30.0, 0.0)  # no marker there
    missed = cache.cached_measure_clicked_marker(image, candidates, click, radius)
    monkeypatch.setattr(cache, "marker_candidates", _refuse)
    monkeypatch.setattr(cache, "measure_clicked_marker", _refuse)
    np.testing.assert_array_equal(cache.cached_marker_candidates(image, radius, "the 0° target image"), candidates)
    again = cache.cached_measure_clicked_marker(image, candidates, click, radius)
    assert (missed is None and again is None) or np.array_equal(missed, again)


def test_an_unwritable_cache_is_no_error(view, tmp_path, monkeypatch) -> None:
    image, entry, target = view
    blocker = tmp_path / "blocker"
    blocker.write_text("a file, not a folder")
    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(blocker))
    assert cache.cached_snap_entry_target(image, entry, target) == cache.snap_entry_target(image, entry, target)


def test_plan_no_cache_leaves_no_detection_entry(tmp_path, monkeypatch, capsys) -> None:
    from planner3d.cli import main

    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(tmp_path / "cache"))
    assert main(["plan", "rep1-run1", "--json", "--no-cache"]) == 0
    assert _entries() == []
    assert main(["plan", "rep1-run1", "--json"]) == 0
    assert len(_entries()) >= 4  # two views' candidates and snaps
