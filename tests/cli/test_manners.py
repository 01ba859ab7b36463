"""The command line's manners: help everywhere, case names, one-line errors, closed pipes, files written."""

from __future__ import annotations

import argparse
import json
import os
import socket
import stat
import subprocess
import sys
from pathlib import Path

import pytest

import planner3d.cli.cases
from planner3d.cli import EXIT_BROKEN_PIPE, build_parser, main
from planner3d.errors import PlannerError
from planner3d.paths import assets_dir, bundled_case_names, resolve_case


def _walk(parser: argparse.ArgumentParser, where: str):
    for action in parser._actions:
        yield where, action
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, f"{where} {name}")


def test_every_option_and_argument_has_help_text() -> None:
    missing = [
        f"{where}: {action.dest}"
        for where, action in _walk(build_parser(), "planner3d")
        if not isinstance(action, argparse._SubParsersAction) and not (action.help or "").strip()
    ]
    assert missing == []
    subcommands = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert all(choice.help for choice in subcommands._choices_actions)


def test_top_level_help_loads_no_heavy_library() -> None:
    code = (
        "import sys\nfrom planner3d.cli import main\ntry:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('numpy', 'scipy', 'trimesh', 'viser', 'cv2') if m in sys.modules))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert run.stdout.splitlines()[-1] == "[]"
    assert "calibrate" in run.stdout and "cases" in run.stdout


def test_a_bundled_name_and_a_path_both_resolve(tmp_path: Path, monkeypatch) -> None:
    names = bundled_case_names()
    assert "rep1-run1" in names and len(names) >= 10
    assert resolve_case("rep1-run1") == assets_dir() / "cases" / "rep1-run1"
    (tmp_path / "rep1-run1").mkdir()
    monkeypatch.chdir(tmp_path)
    assert resolve_case("rep1-run1") == Path("rep1-run1")  # a folder that exists wins over the bundled name


@pytest.mark.parametrize(
    ("typed", "suggested"),
    [("rep1-run", "rep1-run1"), ("porcine-kidny", "porcine-kidney"), ("acuracy-3mm", "accuracy-3mm")],
)
def test_an_unknown_name_suggests_the_nearest(typed: str, suggested: str) -> None:
    with pytest.raises(PlannerError, match="planner3d cases") as caught:
        resolve_case(typed)
    assert suggested in str(caught.value) and "did you mean" in str(caught.value)


def test_a_name_far_from_every_case_suggests_nothing() -> None:
    with pytest.raises(PlannerError) as caught:
        resolve_case("zzzz-qqqq")
    assert "did you mean" not in str(caught.value)


@pytest.mark.parametrize("command", ["calibrate", "plan", "view"])
def test_commands_name_the_unknown_case_in_one_line(command: str, capsys) -> None:
    assert main([command, "rep1-runn1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"planner3d {command}: rep1-runn1: ") and "rep1-run1" in err[0]


def test_calibrate_accepts_a_bundled_name(capsys) -> None:
    assert main(["calibrate", "rep1-run1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data["views"]) == {"0deg", "20deg"} and data["accepted"] is True


def test_an_unexpected_error_is_one_line_and_debug_shows_the_traceback(monkeypatch, capsys) -> None:
    def broken(args):
        raise KeyError("spheres")

    monkeypatch.setattr(planner3d.cli.cases, "run", broken)
    assert main(["cases"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("planner3d cases: unexpected KeyError") and "--debug" in err[0]
    assert main(["--debug", "cases"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" in err and "KeyError: 'spheres'" in err


def test_a_planner_error_on_several_lines_is_printed_on_one(monkeypatch, capsys) -> None:
    def refuses(args):
        raise PlannerError("first reason\nsecond reason")

    monkeypatch.setattr(planner3d.cli.cases, "run", refuses)
    assert main(["cases"]) == 2
    assert capsys.readouterr().err == "planner3d cases: first reason; second reason\n"


@pytest.mark.parametrize("argv", [["cases"], ["cases", "--json"], ["calibrate", "rep1-run1", "--json"]])
def test_a_closed_output_pipe_ends_quietly(argv: list[str]) -> None:
    if argv[0] == "calibrate":
        assert main(argv) == 0  # fills the tests' calibration cache: the subprocess below reads it, quickly
    process = subprocess.Popen(
        [sys.executable, "-m", "planner3d", *argv], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    process.stdout.close()  # the reader is gone before the first line: every write fails with EPIPE
    err = process.stderr.read().decode()
    assert process.wait(timeout=120) == EXIT_BROKEN_PIPE
    assert "Traceback" not in err and "BrokenPipeError" not in err and "Exception ignored" not in err


def test_calibrate_plot_is_announced_and_made_with_the_users_umask(tmp_path: Path, capsys) -> None:
    out = tmp_path / "plot.png"
    old = os.umask(0o022)
    try:
        assert main(["calibrate", "rep1-run1", "--plot", str(out)]) == 0
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == 0o644
    assert f"wrote {out}" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["plot.png"]  # no temporary file left behind


def test_simulate_refuses_an_existing_folder_before_any_work(tmp_path: Path, monkeypatch, capsys) -> None:
    import planner3d.simulate.library

    def must_not_run(*args, **kwargs):
        raise AssertionError("simulated before checking the destination")

    monkeypatch.setattr(planner3d.simulate.library, "simulate_case", must_not_run)
    assert main(["simulate", str(tmp_path)]) == 2
    assert "already exists" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["simulate", str(blocker / "case")]) == 2
    assert "not a writable folder" in capsys.readouterr().err


def test_plain_view_writes_nothing_under_the_data_folder(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    monkeypatch.delenv("PLANNER3D_REHEARSAL_DB", raising=False)
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    assert main(["view", "rep1-run1", "--port", str(port), "--duration", "0.2"]) == 0
    assert not (tmp_path / "data").exists()
    assert "planner3d view:" in capsys.readouterr().err


def test_a_plot_that_cannot_be_written_is_refused_before_calibrating(tmp_path: Path, monkeypatch, capsys) -> None:
    import planner3d.workflow.calibration_cache

    def must_not_run(*args, **kwargs):
        raise AssertionError("calibrated before checking where the plot goes")

    monkeypatch.setattr(planner3d.workflow.calibration_cache, "cached_calibrate_case", must_not_run)
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    assert main(["calibrate", "rep1-run1", "--plot", str(blocker / "plot.png")]) == 2
    assert "cannot write the plot there" in capsys.readouterr().err


def test_every_subcommand_module_is_cheap_to_import_and_names_its_summary() -> None:
    from planner3d.cli import SUBCOMMANDS

    code = (
        "import importlib, sys\n"
        f"for name in {SUBCOMMANDS!r}:\n"
        "    module = importlib.import_module('planner3d.cli.' + name)\n"
        "    assert isinstance(module.HELP, str) and module.HELP, name\n"
        "print(sorted(m for m in ('numpy', 'scipy', 'trimesh', 'viser', 'cv2', 'yourdfpy', 'serial') "
        "if m in sys.modules))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "[]"


#: Libraries of the viewer, the arm's URDF and meshes, the serial read-out and the plots: no part of
#: planning or calibrating a recorded case.
EDGE_LIBRARIES = ("viser", "trimesh", "yourdfpy", "serial", "playwright", "websockets", "matplotlib")


@pytest.mark.parametrize("argv", [["calibrate", "rep1-run1", "--json"], ["plan", "rep1-run1", "--json"]])
def test_plan_and_calibrate_load_no_viewer_urdf_or_serial_library(argv: list[str]) -> None:
    """The command runs in full (in a fresh interpreter) and what it imported is listed afterwards."""
    code = (
        "import contextlib, io, sys\nfrom planner3d.cli import main\n"
        f"with contextlib.redirect_stdout(io.StringIO()):\n    status = main({argv!r})\n"
        f"print(status, sorted(m for m in {EDGE_LIBRARIES!r} if m in sys.modules))"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "0 []", run.stdout  # exit status 0, and none of them loaded
