"""`calibrate` writes nothing inside a case folder and nothing outside the folder asked for (issue 20.2)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from planner3d.cli import main
from planner3d.io.calibration_files import export_calibrations
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.workflow.calibration_cache import cached_calibrate_case


@pytest.fixture()
def case_copy(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv("PLANNER3D_CACHE_DIR", str(tmp_path / "cache"))
    folder = tmp_path / "work" / "case"
    shutil.copytree(assets_dir() / "cases" / "rep1-run1", folder)
    return folder


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(
    "option",
    [
        ["--plot", "CASE/tgt_0.png"],
        ["--plot", "CASE/sub/plot.png"],
        ["--plot", "CASE"],  # the case folder itself as the plot file: refused as inside, by its option
        ["--export-mayacam", "CASE"],
        ["--export-dlt11", "CASE/exports"],
    ],
)
def test_nothing_is_written_into_a_case_folder(case_copy, option, capsys) -> None:
    before = _snapshot(case_copy)
    args = [option[0], option[1].replace("CASE", str(case_copy))]
    assert main(["calibrate", str(case_copy), "--json", *args]) == 2
    err = capsys.readouterr().err
    assert "inside the recorded case" in err and str(case_copy) in err and "Traceback" not in err
    assert f"option '{option[0]}'" in err
    assert _snapshot(case_copy) == before
    load_case(case_copy)  # still loads


@pytest.mark.parametrize("view_name", ["../../E04-ESCAPED", "/tmp/E04-ABSOLUTE", "a/b", "..", ".hidden"])
def test_export_names_stay_in_the_folder_asked_for(tmp_path, case_copy, view_name) -> None:
    calibration = cached_calibrate_case(load_case(case_copy))
    views = {view_name: calibration.views["0deg"], "20deg": calibration.views["20deg"]}
    out = tmp_path / "deep" / "er" / "exports"
    outside_before = {p for p in tmp_path.rglob("*") if out not in p.parents}
    written = export_calibrations(out, views, (1280, 1024))
    assert all(p.parent == out for p in written) and all(p.is_file() for p in written)
    assert {p for p in tmp_path.rglob("*") if out not in p.parents and p != out} <= outside_before | {
        out.parent,
        out.parent.parent,
    }
    assert not Path("/tmp/E04-ABSOLUTE_mayacam2.txt").exists()
    index = json.loads((out / "views.json").read_text())["views"]
    assert index[0]["name"] == view_name and (out / index[0]["calibration"]["file"]).is_file()


def test_acceptance_limits_must_be_finite_and_positive(case_copy, capsys) -> None:
    for bad in ("inf", "nan", "-1", "0", "1e308", "x"):
        with pytest.raises(SystemExit) as exit_:
            main(["calibrate", str(case_copy), "--max-ground-truth-std-mm", bad])
        assert exit_.value.code == 2
        assert "--max-ground-truth-std-mm" in capsys.readouterr().err
