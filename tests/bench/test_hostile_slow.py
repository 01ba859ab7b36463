"""bench hostile's scenarios that need a calibrated case (a warm cache, a plan): slow (tests/conftest.py SLOW).

Each found a fault before its fix: a forged camera whose left 3x3 is zero gave
``LinAlgError: Singular matrix``; forged cameras and distortions printed numpy RuntimeWarnings
(a P of 1e300 overflowing) and quoted ``corrected_px contains non-finite values``.
"""

from __future__ import annotations

import pytest

from planner3d.bench import hostile

SCENARIOS = (
    ("cache: 20deg P left 3x3 zero, residuals re-written", "result"),
    ("cache: 20deg focal x1.1, residuals re-written", "result"),
    ("cache: 20deg P x1e300, residuals re-written", "result"),
    ("cache: 20deg distortion s-curve 1e3, residuals re-written", "result"),
)


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    """The honest plan's target and a warm cache folder holding its calibration."""
    root = tmp_path_factory.mktemp("hostile")
    (root / "honest" / "cache").mkdir(parents=True, mode=0o700)
    return hostile.honest_references(root), root / "warm"


@pytest.mark.parametrize("name, expected", SCENARIOS, ids=[n for n, _ in SCENARIOS])
def test_a_scenario_on_a_calibrated_case(tmp_path, references, name, expected) -> None:
    honest, warm = references
    (scenario,) = [s for s in hostile.scenarios() if s.name == name]
    (tmp_path / "cache").mkdir(mode=0o700)
    result = hostile.run_scenario(scenario, tmp_path, honest, warm)
    assert (result.kind, result.wrote_outside, result.noisy) == (expected, [], False), result.line
    if result.miss_mm is not None:
        assert result.miss_mm <= hostile.WRONG_PLAN_MM
