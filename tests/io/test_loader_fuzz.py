"""Property-based fuzz of the case loader (issue 11.8): structured mutations of real bundled cases.

Whatever is done to a case (fields dropped, duplicated, retyped; huge, deep or non-finite numbers;
wrong or escaping paths; random bytes in its files; FIFOs, folders and links where files belong,
also in a borrowed calibration), ``load_case`` either returns a case or raises the project's
error with a message: never another exception, never a hang (an alarm guards each example).
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner3d.arm.description import load_arm, prototype_arm_path
from planner3d.bench.malformed import HOSTILE_KINDS, put_hostile_file
from planner3d.errors import PlannerError
from planner3d.io.case import load_case
from planner3d.simulate.library import library_dir

#: Bundled cases mutated: own calibration, a trainee's (no picks), a borrowing case and its source.
BASES = ("rep1-run1", "rep1-run1-trainee", "rep2-pos1", "rep2-pos2")
ALARM_S = 10
_RAW = "@@raw@@"  # placeholder for a literal JSON cannot express through json.dumps

ABSURD_LITERALS = (
    "1e308",
    "-1e308",
    "1e999",
    "NaN",
    "Infinity",
    "-Infinity",
    "1" + "0" * 400,
    "9" * 5000,
    "-" + "7" * 320,
    "1e-400",
)
WRONG_PATHS = (
    "",
    ".",
    "..",
    "../rep1-run1/cal_0.png",
    "/etc/passwd",
    "nope.png",
    "a\u0000b.png",
    "x" * 5000,
    "cal_0.png/",
    "outside-link.png",
    "fifo.png",
    "dir.png",
    "loop.png",
    "wrist_markers.csv",
    "case.json",
)

any_json = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**30), 10**30)
    | st.floats(allow_nan=False, allow_infinity=False)
    | st.text(max_size=20),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4),
    max_leaves=10,
)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    """Private copies of the bundled cases (examples hard-link their files), an outside file, a FIFO, a loop."""
    root = tmp_path_factory.mktemp("fuzz")
    for name in BASES:
        shutil.copytree(library_dir() / name, root / "bases" / name)
    (root / "outside.png").write_bytes((root / "bases" / "rep1-run1" / "cal_0.png").read_bytes())
    return root


def _paths(value, prefix=()):
    """Every (path, value) of a JSON tree."""
    yield prefix, value
    items = value.items() if isinstance(value, dict) else enumerate(value) if isinstance(value, list) else ()
    for key, child in items:
        yield from _paths(child, prefix + (key,))


def _set(data, path, value):
    for key in path[:-1]:
        data = data[key]
    data[path[-1]] = value


def _get(data, path):
    for key in path:
        data = data[key]
    return data


def _mutate_json(data: dict, draw, raws: list[str]) -> None:
    """One structured mutation of a case.json object, in place (literals JSON cannot say go to ``raws``)."""
    paths = [p for p, _ in _paths(data) if p]
    path = draw(st.sampled_from(paths))
    op = draw(st.sampled_from(("drop", "duplicate", "retype", "absurd", "deep", "path", "swap")))
    parent = _get(data, path[:-1])
    if op == "drop":
        del parent[path[-1]]
    elif op == "duplicate":
        if isinstance(parent, list):
            parent.append(parent[path[-1]])
        else:
            parent[draw(st.text(max_size=6))] = parent[path[-1]]
    elif op == "retype":
        _set(data, path, draw(any_json))
    elif op == "absurd":
        raws.append(draw(st.sampled_from(ABSURD_LITERALS)))
        _set(data, path, _RAW)
    elif op == "deep":
        depth = draw(st.sampled_from((10, 63, 65, 1000, 100_000)))
        raws.append("[" * depth + "1" + "]" * depth)
        _set(data, path, _RAW)
    elif op == "path":
        _set(data, path, draw(st.sampled_from(WRONG_PATHS)))
    else:  # swap with another field's value
        other = draw(st.sampled_from(paths))
        a, b = _get(data, path), _get(data, other)
        try:
            _set(data, path, b)
            _set(data, other, a)
        except (KeyError, IndexError, TypeError):
            pass  # one was inside the other


def _mutate_file(folder: Path, work: Path, draw) -> None:
    """Replace one file of a case folder by bytes, nothing, a FIFO, a folder or a link
    (never writing through a link)."""
    names = sorted(p.name for p in folder.iterdir()) + [
        "fifo.png",
        "dir.png",
        "loop.png",
        "outside-link.png",
        "arm.json",
    ]
    kind = draw(st.sampled_from(HOSTILE_KINDS + ("text",)))
    target = folder / draw(st.sampled_from(names))
    if kind == "text":
        put_hostile_file(target, "bytes", content=draw(st.text(max_size=200)).encode("utf-8", "surrogatepass"))
    else:
        put_hostile_file(target, kind, outside=work / "outside.png", content=draw(st.binary(min_size=1, max_size=300)))


def _copy_case(base: Path, folder: Path) -> None:
    folder.mkdir()
    for path in base.iterdir():
        os.link(path, folder / path.name)


def _alarm(signum, frame):
    raise TimeoutError(f"load_case did not return within {ALARM_S} s (a hang)")


_counter = itertools.count()


@settings(
    max_examples=500, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow], deadline=None
)
@given(data=st.data())
def test_loading_a_mutated_case_succeeds_or_says_why(work: Path, data) -> None:
    draw = data.draw
    n = next(_counter)
    base_name = draw(st.sampled_from(BASES))
    folder = work / f"ex{n}"
    _copy_case(work / "bases" / base_name, folder)
    text = (folder / "case.json").read_text()
    case_json = json.loads(text)
    if base_name == "rep2-pos2":  # borrows its calibration: from a private copy, which may be mutated too
        _copy_case(work / "bases" / "rep2-pos1", work / f"ex{n}-cal")
        case_json["calibration_from"] = f"ex{n}-cal"
        if draw(st.booleans()):
            _mutate_file(work / f"ex{n}-cal", work, draw)
    if draw(st.booleans()):
        shutil.copy(prototype_arm_path(), folder / "arm.json.new")
        os.replace(folder / "arm.json.new", folder / "arm.json")
        case_json["arm"] = "arm.json"
    raws: list[str] = []
    for _ in range(draw(st.integers(0, 3))):
        _mutate_json(case_json, draw, raws)
    text = json.dumps(case_json)
    for raw in raws:
        text = text.replace(json.dumps(_RAW), raw, 1)
    (folder / "case.json").unlink()
    (folder / "case.json").write_text(text)
    for _ in range(draw(st.integers(0, 2))):
        _mutate_file(folder, work, draw)
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(ALARM_S)
    try:
        case = load_case(folder, check_images=draw(st.booleans()))
        if case.arm is not None:
            load_arm(case.arm_path())
    except PlannerError as exc:
        assert str(exc).strip(), "a refusal without a message"
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
        shutil.rmtree(folder, ignore_errors=True)
        shutil.rmtree(work / f"ex{n}-cal", ignore_errors=True)
