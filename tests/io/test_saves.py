"""Saves that cannot lose a case: killed (SIGKILL) at every step of a folder replacement (issue 11.6)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from planner3d.io.case import load_case
from planner3d.io.saves import STEPS, recover_folder
from planner3d.simulate.library import library_dir

#: Rewrites the case at argv[1] with a new title through write_case(overwrite=True), killing itself
#: with SIGKILL right after the step named in argv[2] (the production code, hooked at one step).
_SAVE_AND_DIE = """
import functools, os, signal, sys
from dataclasses import replace
import planner3d.io.case as case_io
import planner3d.io.case.write as case_write
from planner3d.io.saves import replace_folder

def die_at(step, name):
    if name == step:
        os.kill(os.getpid(), signal.SIGKILL)

case_write.replace_folder = functools.partial(replace_folder, on_step=functools.partial(die_at, sys.argv[2]))
case = case_io.load_case(sys.argv[1])
case_io.write_case(replace(case, title="NEW"), sys.argv[1], case_io.case_files(case), overwrite=True)
"""


@pytest.fixture()
def case_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "my-case"
    shutil.copytree(library_dir() / "rep1-run1", folder)
    return folder


@pytest.mark.parametrize("step", STEPS)
def test_killed_at_each_step_a_whole_case_remains(case_folder: Path, step: str) -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    run = subprocess.run(
        [sys.executable, "-c", _SAVE_AND_DIE, str(case_folder), step],
        env=env,
        timeout=120,
        capture_output=True,
        text=True,
    )
    assert run.returncode == -signal.SIGKILL, run.stderr
    if step == "old-moved":
        assert not case_folder.exists()  # the instant with no case there: recovery must bring it back
    case = load_case(case_folder)  # the next start: recovery, then a complete case (old or new)
    assert case.title in ("NEW", json.loads((library_dir() / "rep1-run1" / "case.json").read_text())["title"])
    if step in ("new-moved", "parent-synced", "old-removed"):
        assert case.title == "NEW"
    # the load alone removed the leftovers (.my-case.*.tmp, .my-case.old-PID: copies of the images)
    assert sorted(p.name for p in case_folder.parent.iterdir()) == ["my-case"]


def test_not_killed_the_new_case_replaces_the_old(case_folder: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    run = subprocess.run(
        [sys.executable, "-c", _SAVE_AND_DIE, str(case_folder), "no-such-step"],
        env=env,
        timeout=120,
        capture_output=True,
        text=True,
    )
    assert run.returncode == 0, run.stderr
    assert load_case(case_folder).title == "NEW"
    assert sorted(p.name for p in case_folder.parent.iterdir()) == ["my-case"]


def test_recovery_leaves_a_running_save_alone(tmp_path: Path) -> None:
    (tmp_path / f".case.old-{os.getppid()}").mkdir()  # a live process (our parent) mid-save
    assert recover_folder(tmp_path / "case") is None
    assert (tmp_path / f".case.old-{os.getppid()}").is_dir() and not (tmp_path / "case").exists()
