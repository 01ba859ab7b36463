"""bench hostile's classification on a few of its scenarios (each a real subprocess run)."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.bench import hostile

CHEAP = (
    "calibrate --export-mayacam CASE",
    "markers --diameter-px inf",
    "MayaCam file fifo",
    "distortion centre_px 'ab'",
    "TIFF claiming 16000x16000",
)


@pytest.mark.parametrize("name", CHEAP)
def test_a_hostile_scenario_is_refused_cleanly_and_writes_nothing(tmp_path, name) -> None:
    (scenario,) = [s for s in hostile.scenarios() if s.name == name]
    (tmp_path / "cache").mkdir(mode=0o700)
    result = hostile.run_scenario(scenario, tmp_path, {"honest": np.zeros(3), "truth": np.zeros(3)})
    assert (result.kind, result.wrote_outside, result.noisy) == ("clean refusal", [], False), result.line


def test_every_scenario_states_what_it_expects() -> None:
    names = [s.name for s in hostile.scenarios()]
    assert len(names) == len(set(names)) >= 30
    assert {s.expect for s in hostile.scenarios()} <= {"clean refusal", "result"}
