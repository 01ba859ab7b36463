"""``planner3d plan`` on every bundled case gives what it gave before the speed work of issue 18.

The record (``tests/data/plan-record/record.json``) holds, for each bundled case with an arm and
recorded selections, what ``planner3d plan CASE --json`` printed at commit 5436e67 (before the ring
fits, the marker fits and the imports were made fast): the LCD readings, reachability, flags and
every pick's snap (where it went, to what, how far it moved). It was made by

    python tests/workflow/test_plan_record.py --write tests/data/plan-record/record.json

on that commit. Compared here:
- the LCD readings exactly (``joint_angles_display_deg``: rounded to the LCD's step, they only change
  if the plan moved across a rounding boundary), reachability, the flags and the reasons exactly,
  and each pick's snap feature and reason exactly;
- the snapped pick positions (washer centres, marker centres) to ``PICK_TOLERANCE_PX``. The fits
  run as before (same optimiser, same starts, same evaluation budget), so only the order of
  floating-point operations may differ. A different optimiser is not a small change here: many
  washer fits (the 0° views' pair and intruder fits) stop at their evaluation budget before they
  converge, and their checks then judge where they stand, so an optimiser that stops elsewhere
  turns some marginal snaps on or off (a dense Levenberg-Marquardt tried in their place moved
  accepted centres by up to 0.13 px and changed 3 to 9 of the 64 entry/target snaps).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from planner3d.cli import main
from planner3d.paths import assets_dir, bundled_case_names
from planner3d.workflow.detection_cache import detections_dir

RECORD = Path(__file__).resolve().parents[1] / "data" / "plan-record" / "record.json"
#: How far a snapped pick may move (floating-point order only, module docstring), px.
PICK_TOLERANCE_PX = 1e-6
#: Fields of ``plan --json`` compared exactly.
EXACT_FIELDS = ("joint_angles_display_deg", "reachable", "reasons", "flags")


def plannable_cases() -> list[str]:
    """Bundled cases with an arm and recorded selections (what ``planner3d plan`` accepts)."""
    names = []
    for name in bundled_case_names():
        data = json.loads((assets_dir() / "cases" / name / "case.json").read_text())
        if data.get("joint_angles_deg") is not None and data.get("selections"):
            names.append(name)
    return names


def plan_record(name: str, fresh: bool = True) -> dict:
    """What the record keeps of ``planner3d plan NAME --json``: EXACT_FIELDS and every view's picks;
    with ``fresh`` the detections computed afresh (the detection cache emptied first; the
    calibration may come from its cache), else read back from the detection cache where there."""
    if fresh:
        shutil.rmtree(detections_dir(), ignore_errors=True)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["plan", name, "--json"])
    assert status == 0, f"planner3d plan {name} failed: {err.getvalue()}"
    data = json.loads(out.getvalue())
    return {**{k: data[k] for k in EXACT_FIELDS}, "picks": data["picks"]}


@pytest.fixture(scope="module")
def record() -> dict:
    return json.loads(RECORD.read_text())


def test_the_record_covers_every_plannable_case(record) -> None:
    assert sorted(record["cases"]) == plannable_cases()


@pytest.mark.parametrize("name", plannable_cases())
def test_plan_gives_the_recorded_readings_flags_and_snaps(record, name: str) -> None:
    before, now = record["cases"][name], plan_record(name)
    assert plan_record(name, fresh=False) == now  # and the same again from the detection cache
    for field in EXACT_FIELDS:
        assert now[field] == before[field], f"{name}: {field}"
    assert sorted(now["picks"]) == sorted(before["picks"])
    for view, picks in before["picks"].items():
        ours = now["picks"][view]
        for pick, snap in picks["snaps"].items():
            assert ours["snaps"][pick]["feature"] == snap["feature"], f"{name} {view} {pick}"
            assert ours["snaps"][pick]["reason"] == snap["reason"], f"{name} {view} {pick}"
        for marker, point in picks["wrist_markers"].items():
            moved = np.linalg.norm(np.subtract(ours["wrist_markers"][marker], point))
            assert moved <= PICK_TOLERANCE_PX, f"{name} {view} {marker}: {moved:.4f} px from the record"
        for pick in ("entry", "target"):
            moved = np.linalg.norm(np.subtract(ours[pick], picks[pick]))
            assert moved <= PICK_TOLERANCE_PX, f"{name} {view} {pick}: {moved:.4f} px from the record"


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="write the plan record (module docstring)")
    parser.add_argument("--write", type=Path, required=True, help="the record file to write")
    args = parser.parse_args()
    cases = {name: plan_record(name) for name in plannable_cases()}
    args.write.parent.mkdir(parents=True, exist_ok=True)
    args.write.write_text(json.dumps({"commit": "5436e67", "cases": cases}, indent=1) + "\n")
