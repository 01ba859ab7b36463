"""bench hostile's classification on a few of its scenarios (each a real subprocess run), and its corpus's shape."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from planner3d.bench import hostile

#: Cheap ones (no calibration), one per reader or edge check; the fixes each scenario found have
#: their own unit tests (tests/io, tests/cli), so few run here (the suite's time).
CHEAP = (
    "calibrate --export-mayacam CASE",
    "markers --diameter-px inf",
    "MayaCam file as fifo",
    'distortion centre_px = "ab"',
    "TIFF claiming 16000x16000",
)


@pytest.mark.parametrize("name", CHEAP)
def test_a_hostile_scenario_is_refused_cleanly_and_writes_nothing(tmp_path, name) -> None:
    (scenario,) = [s for s in hostile.scenarios() if s.name == name]
    (tmp_path / "cache").mkdir(mode=0o700)
    result = hostile.run_scenario(scenario, tmp_path, {"honest": np.zeros(3), "truth": np.zeros(3)})
    assert (result.kind, result.wrote_outside, result.noisy) == ("clean refusal", [], False), result.line


def test_the_corpus_covers_every_item_of_issue_20_with_variants() -> None:
    corpus = hostile.scenarios()
    names = [s.name for s in corpus]
    assert len(names) == len(set(names)) >= 189  # the issue's corpus was 189 runs
    per_item = Counter(s.item for s in corpus)
    assert set(per_item) == set(hostile.ITEMS) and min(per_item.values()) >= 2
    assert {s.expect for s in corpus} <= {"clean refusal", "result", "either"}


def test_a_refusal_quoting_the_geometry_core_is_not_clean() -> None:
    assert hostile.DEEP.search("x.txt: field 'views': P[:, :3] is singular: the camera centre is at infinity")
    assert hostile.DEEP.search("case.json: field 'views[0].distortion': (corrected_px contains non-finite values)")
    assert not hostile.DEEP.search("x.txt: field 'camera matrix': expected focal lengths of at least 1 px")
