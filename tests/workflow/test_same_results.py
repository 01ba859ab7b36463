"""The targeting pipeline gives what the planner gave before it (issue 18.1): on every bundled case
with recorded picks, the same LCD readings, flags, snap results and plan as ``planner3d plan``
computed on main before the pipeline existed; the target views from the expert's markers; and the
rehearsal score of the expert's picks on a few cases.

The record ``tests/data/targeting-record.json`` was first made from main's code (commit 5436e67,
before the pipeline) with::

    python tests/workflow/test_same_results.py --write

and the merged pipeline, detection cache, hostile-input checks, second placement and predicted miss
reproduced it on all 16 cases with the calibration's and the registration's former defaults
(``local_distortion.DEFAULT_CRITERION = "loo"``, ``DEFAULT_REGISTRATION = "refined-fixed"``). It was
then re-made once for the intended change of those two defaults (issue 21: chosen on the worst
simulated family). Re-make it only for an intended change of results, and say so in the commit.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

RECORD = Path(__file__).resolve().parents[1] / "data" / "targeting-record.json"
#: cases whose rehearsal score (two plans each) is recorded too
SCORED = ("rep1-run1", "phantom2-calyx1", "accuracy-7mm")


def expert_cases() -> list[str]:
    from planner3d.io.case import load_case
    from planner3d.paths import bundled_case_names, resolve_case

    return [n for n in bundled_case_names() if load_case(resolve_case(n), check_images=False).selections]


def record_of(name: str) -> dict:
    """What the record keeps of one bundled case: the plan's JSON (as ``planner3d plan --json``),
    the target views from its refined markers, and (``SCORED``) the score of its own picks."""
    from planner3d.arm.description import load_arm
    from planner3d.io.case import load_case
    from planner3d.paths import resolve_case
    from planner3d.workflow.calibration_cache import cached_calibrate_case
    from planner3d.workflow.case_plan import plan_case
    from planner3d.workflow.score import score_selections
    from planner3d.workflow.target_views import target_views

    case = load_case(resolve_case(name))
    calibration = cached_calibrate_case(case)
    plan = plan_case(case, calibration)
    out = {"plan": plan.to_dict()}
    markers = {n: plan.picks[n].wrist_markers for n in calibration.views}
    found = target_views(
        calibration.views, markers, case.load_wrist_markers(), case.joint_angles_deg, load_arm(case.arm_path())
    )
    out["target_views"] = [found.rotation_deg, found.translation_mm, found.marker_rms_px]
    if name in SCORED:
        score = score_selections(case, case.selections, calibration)
        out["score"] = [
            score.target_miss_mm,
            score.entry_miss_mm,
            list(score.joint_angles_deg),
            score.floor_target_miss_mm,
            score.picks_target_miss_mm,
        ]
    return json.loads(json.dumps(out))


def assert_same(new, old, where: str = "") -> None:
    """Equal structure; strings and booleans exact; numbers within 1e-6 (relative or absolute). A
    dict may have gained keys (the JSON contract grows only backward-compatibly), never lost one."""
    if isinstance(old, dict):
        assert isinstance(new, dict) and set(old) <= set(new), (
            f"{where}: keys {sorted(new)} lack {sorted(set(old) - set(new))}"
        )
        for k in old:
            assert_same(new[k], old[k], f"{where}.{k}")
    elif isinstance(old, list):
        assert isinstance(new, list) and len(new) == len(old), f"{where}: {new!r} != {old!r}"
        for i, (a, b) in enumerate(zip(new, old)):
            assert_same(a, b, f"{where}[{i}]")
    elif isinstance(old, bool) or isinstance(old, str) or old is None:
        assert new == old, f"{where}: {new!r} != {old!r}"
    else:
        assert isinstance(new, int | float), f"{where}: {new!r} is not a number"
        if math.isnan(old):
            assert math.isnan(new), f"{where}: {new!r} != nan"
        else:
            assert math.isclose(new, old, rel_tol=1e-6, abs_tol=1e-6), f"{where}: {new!r} != {old!r}"


@pytest.fixture(scope="module")
def record() -> dict:
    return json.loads(RECORD.read_text())


def test_the_record_covers_every_bundled_case_with_picks(record):
    assert sorted(record) == sorted(expert_cases())


@pytest.mark.parametrize("name", sorted(json.loads(RECORD.read_text())) if RECORD.exists() else [])
def test_the_same_plan_as_before_the_pipeline(record, name):
    new = record_of(name)
    assert_same(new, record[name], name)
    # the LCD readings exactly (whole counts on the read-out's grid), not only within tolerance
    assert np.array_equal(new["plan"]["joint_angles_display_deg"], record[name]["plan"]["joint_angles_display_deg"])


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: python tests/workflow/test_same_results.py --write")
    RECORD.write_text(json.dumps({n: record_of(n) for n in expert_cases()}, indent=1) + "\n")
    print(f"wrote {RECORD}")
