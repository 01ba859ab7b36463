"""Degenerate geometries (issue 11 item 8): each refused or flagged with the expected reason.

Each variant is a mutated copy of a bundled case (``bench.degenerate.KINDS``), calibrated and
planned as ``planner3d plan`` does (``bench degenerate`` runs them all with the feature snap; here
without it, which is most of the time, and with the recorded calibration where the variant leaves
its inputs alone); the expected reasons are the causes in words.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.bench.degenerate import CALIBRATION_KINDS, KINDS, make_variant, run_variant
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.workflow.calibrate import calibrate_case

CASE = assets_dir() / "cases" / "rep1-run1"

#: kind -> (how it must end, a phrase that must be among the reasons).
EXPECTED = {
    "orbital hints swapped": (
        "refused",
        "the two views appear swapped",
    ),  # the images then match the other view's nominal pose
    "orbital+lateral hints swapped": ("refused", "the two views appear swapped"),
    "M1/M2 swapped (both views)": ("flagged", "M1 and M2 look swapped: relabelled"),
    "M3/M4 swapped (both views)": ("flagged", "M3 and M4 look swapped: relabelled"),
    "target images swapped": (
        "flagged",
        "the target images of views 0deg and 20deg look swapped: "
        "their wrist markers fit the marker file with the views exchanged",
    ),
    "joint angles all zero": ("flagged", "the joint angles look unread: all zero"),
    "theta2 = 720 deg": ("refused", "θ2 = 720° is outside the joint's range [-45, 105]°"),
    "joint_step 5 deg": (
        "refused",
        "joint_step_deg [0] = 5°, [1] = 5°, [2] = 5°, [3] = 5°, [4] = 5° does not match the arm's read-out",
    ),
    "joint_step 1e300 deg": (
        "refused",
        "'joint_step_deg': must hold 5 finite numbers > 0, in [0.0001, 45]",
    ),  # the loader's sane range
    "a level hidden (view 1)": ("flagged", "view 0deg: too few spheres matched on level(s) top 0/9"),
    "collinear marker picks": ("flagged", "check the marker picks"),
    "collinear marker file": ("refused", "collinear"),
    "entry = target": ("refused", "entry and target are only 0.0 mm apart"),
}
#: Corrections: the plan is made (reachable) after relabelling, and equals the recorded one.
CORRECTED = ("M1/M2 swapped (both views)", "M3/M4 swapped (both views)")


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    work = tmp_path_factory.mktemp("degenerate")
    recorded = calibrate_case(load_case(CASE))
    done = {}

    def outcome(kind):
        if kind not in done:
            folder = make_variant(CASE, work / str(len(done)), kind)
            done[kind] = run_variant(folder, None if kind in CALIBRATION_KINDS else recorded, snap=False)
        return done[kind]

    return outcome


def test_every_kind_of_the_bench_is_covered():
    assert set(EXPECTED) == set(KINDS) - {"as recorded"}


def test_the_case_as_recorded_plans_without_a_flag(outcomes):
    recorded = outcomes("as recorded")
    assert recorded.status == "unflagged", recorded.notes
    assert recorded.miss_mm < 2.0


@pytest.mark.parametrize("kind", list(EXPECTED))
def test_a_degenerate_geometry_is_refused_or_flagged_with_its_cause(outcomes, kind):
    status, phrase = EXPECTED[kind]
    result = outcomes(kind)
    assert result.status == status, (result.status, result.reason)
    said = (result.reason,) if status == "refused" else result.notes
    assert any(phrase in text for text in said), said


@pytest.mark.parametrize("kind", CORRECTED)
def test_a_relabelled_plan_is_the_recorded_plan(outcomes, kind):
    np.testing.assert_allclose(outcomes(kind).angles_deg, outcomes("as recorded").angles_deg, atol=1e-6)
