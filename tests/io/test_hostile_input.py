"""Each concrete hostile-input bug of issue 11: a clean refusal naming the file and the field, no hang."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from planner3d.errors import PlannerError
from planner3d.io.case import CaseError, load_case
from planner3d.io.json_output import dumps_strict
from planner3d.safe_files import read_bytes
from planner3d.simulate.library import library_dir

REPO = Path(__file__).resolve().parents[2]


def _case(tmp_path: Path, name: str = "rep1-run1") -> Path:
    folder = tmp_path / name
    shutil.copytree(library_dir() / name, folder)
    return folder


def _edit(folder: Path, text_of) -> None:
    """Rewrite case.json from its text (``text_of(text) -> text``, for literals json.dumps cannot write)."""
    path = folder / "case.json"
    path.write_text(text_of(json.dumps(json.loads(path.read_text()))))


def _run(*args: str) -> subprocess.CompletedProcess:
    """``planner3d ARGS`` in a subprocess, with a timeout: a hang fails the test instead of blocking it."""
    env = {**os.environ, "PYTHONPATH": str(REPO), "OPENBLAS_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "planner3d", *args], capture_output=True, text=True, timeout=120, env=env
    )


def test_a_100000_deep_array_is_refused_before_parsing(tmp_path: Path) -> None:
    folder = _case(tmp_path)
    _edit(folder, lambda t: t.replace('"title":', '"deep": ' + "[" * 100_000 + "]" * 100_000 + ', "title":'))
    with pytest.raises(CaseError, match=r"case.json, line 1: field 'deep': JSON nested 100001 deep \(at most 64"):
        load_case(folder)


def test_a_5000_digit_integer_names_its_field(tmp_path: Path) -> None:
    folder = _case(tmp_path)
    _edit(folder, lambda t: t.replace('"gyro_offset_mm": 40.0', '"gyro_offset_mm": ' + "9" * 5000))
    with pytest.raises(
        CaseError, match=r"case.json, line 1: field 'gyro_offset_mm': an integer of 5000 digits is out of range"
    ):
        load_case(folder)


@pytest.mark.parametrize("where", ["pick", "angle"])
def test_ten_to_the_400_names_its_field(tmp_path: Path, where: str) -> None:
    folder = _case(tmp_path)
    data = json.loads((folder / "case.json").read_text())
    if where == "pick":
        data["selections"]["0deg"]["entry"] = ["@big@", 500.0]
    else:
        data["joint_angles_deg"][0] = "@big@"
    (folder / "case.json").write_text(json.dumps(data).replace('"@big@"', "1" + "0" * 400))
    field = "entry" if where == "pick" else "joint_angles_deg"
    with pytest.raises(CaseError, match=rf"field '{field}': an integer of 401 digits is out of range"):
        load_case(folder)


@pytest.mark.parametrize("value", ["1e308", "-1e308", "1e300"])
def test_absurd_but_finite_angles_are_out_of_range(tmp_path: Path, value: str) -> None:
    folder = _case(tmp_path)
    _edit(
        folder,
        lambda t: t.replace('"joint_angles_deg": [', f'"joint_angles_deg": [{value}, ', 1).replace("47.7934, ", "", 1),
    )
    with pytest.raises(CaseError, match=r"field 'joint_angles_deg': must hold 5 finite numbers in \[-720, 720\]"):
        load_case(folder)


def test_nan_and_infinity_literals_are_refused_by_field(tmp_path: Path) -> None:
    folder = _case(tmp_path)
    _edit(folder, lambda t: t.replace('"lateral_mm": 40.0', '"lateral_mm": -Infinity'))
    with pytest.raises(CaseError, match=r"field 'lateral_mm': -Infinity is not a number JSON allows"):
        load_case(folder)


def test_random_bytes_in_the_calibration_object_name_the_file_and_line(tmp_path: Path) -> None:
    folder = _case(tmp_path)
    good = (folder / "calibration_object.csv").read_bytes()
    (folder / "calibration_object.csv").write_bytes(good[:200] + bytes(range(128, 256)) + good[200:])
    line = good[:200].count(b"\n") + 1
    with pytest.raises(CaseError, match=rf"calibration_object.csv, line {line}: not UTF-8 text"):
        load_case(folder)
    (folder / "calibration_object.csv").write_bytes(good.replace(b"\n1,", b"\n1\x00,", 1))  # a NUL
    with pytest.raises(CaseError, match=r"calibration_object.csv, line 6: not CSV text \(control character 0x00\)"):
        load_case(folder)


@pytest.mark.parametrize("name", ["case.json", "calibration_object.csv", "tgt_0.png"])
def test_a_fifo_is_refused_by_name_not_waited_on(tmp_path: Path, name: str) -> None:
    folder = _case(tmp_path)
    (folder / name).unlink()
    os.mkfifo(folder / name)
    run = _run("calibrate", str(folder), "--json")  # times out (fails) if it blocks on the FIFO
    assert run.returncode == 2 and run.stdout == ""
    assert f"{name}: is a FIFO (named pipe), not a regular file" in run.stderr and "Traceback" not in run.stderr


def test_a_fifo_swapped_in_after_the_check_cannot_block(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "pipe")
    with pytest.raises(PlannerError, match="is a FIFO"):
        read_bytes(tmp_path / "pipe")  # O_NONBLOCK open + fstat: refused even past the stat check


def test_theta1_1e308_gives_no_infinity_on_stdout(tmp_path: Path) -> None:
    folder = _case(tmp_path)
    _edit(folder, lambda t: t.replace("47.7934", "1e308"))
    run = _run("plan", str(folder), "--json")
    assert "Infinity" not in run.stdout and "NaN" not in run.stdout
    assert run.returncode == 2 and "field 'joint_angles_deg'" in run.stderr and "case.json" in run.stderr


def test_strict_json_output_writes_null_and_says_which_field() -> None:
    text = dumps_strict({"joint_angles_deg": [1.0, float("-inf")], "reasons": ["x"]})
    assert json.loads(text) == {
        "joint_angles_deg": [1.0, None],
        "reasons": ["x", "field 'joint_angles_deg[1]' is not a finite number (written as null)"],
    }


def test_a_borrowed_calibration_image_linked_out_of_the_tree_is_refused(tmp_path: Path) -> None:
    source, borrowing = _case(tmp_path, "rep2-pos1"), _case(tmp_path, "rep2-pos2")
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    shutil.move(source / "cal_0.png", outside / "cal_0.png")
    (source / "cal_0.png").symlink_to(outside / "cal_0.png")
    with pytest.raises(
        CaseError, match=r"rep2-pos1/case.json: field 'calibration_image': path 'cal_0.png' leaves the case folder"
    ):
        load_case(borrowing)


def test_a_borrowed_calibration_fifo_is_refused(tmp_path: Path) -> None:
    source, borrowing = _case(tmp_path, "rep2-pos1"), _case(tmp_path, "rep2-pos2")
    (source / "cal_20.png").unlink()
    os.mkfifo(source / "cal_20.png")
    with pytest.raises(CaseError, match=r"views\[1\].calibration_image': .*rep2-pos1/cal_20.png: is a FIFO"):
        load_case(borrowing)


def test_a_save_killed_with_the_old_case_moved_aside_is_recovered_by_the_command(tmp_path: Path, capsys) -> None:
    """Killed between 'old-moved' and 'new-moved' (io.saves): no case at NAME, only '.NAME.old-PID'.
    The command line refused 'case folder not found' before load_case could put the old case back."""
    from planner3d.cli import main

    folder = _case(tmp_path, "real-wrist-0002")
    files = sorted(p.name for p in folder.iterdir())
    dead = 2**22 + 12345
    shutil.copytree(folder, folder.parent / f".{folder.name}.{dead}.abc.tmp")
    folder.rename(folder.parent / f".{folder.name}.old-{dead}")
    assert main(["markers", str(folder), "--json"]) == 0, capsys.readouterr().err
    assert sorted(p.name for p in folder.iterdir()) == files
    assert not list(folder.parent.glob(f".{folder.name}.*"))
