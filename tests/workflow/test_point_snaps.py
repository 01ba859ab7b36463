"""The viewer's snaps of entry and target (``targeting.point_snaps`` with a session's memo): the
same as ``snap_entry_target`` computed afresh, and a moved click is the only one snapped again."""

from __future__ import annotations

import numpy as np
import pytest

import planner3d.workflow.targeting as targeting
from planner3d.detection.snap import snap_entry_target
from planner3d.io.case import load_case
from planner3d.paths import resolve_case


@pytest.mark.parametrize("view", ["0deg", "20deg"])
def test_a_moved_target_snaps_only_itself_and_the_pair_is_as_computed_afresh(view, monkeypatch):
    case = load_case(resolve_case("rep1-run1"))
    image, selection = case.load_image(view, "target"), case.selections[view]
    entry = targeting.Click(view, "entry", tuple(selection.entry), 0)
    target = targeting.Click(view, "target", tuple(selection.target), 1)
    moved = targeting.Click(view, "target", (selection.target[0] + 0.7, selection.target[1] - 0.4), 2)
    snapped = []
    single = targeting.snap_pick
    monkeypatch.setattr(targeting, "snap_pick", lambda image, px, kind: snapped.append(px) or single(image, px, kind))
    memo = targeting.SnapMemo()

    first = targeting.point_snaps(image, entry, target, memo, view)
    assert len(snapped) == 2
    again = targeting.point_snaps(image, entry, moved, memo, view)
    assert len(snapped) == 3 and np.allclose(snapped[-1], moved.px)  # the entry's snap kept
    for snaps, click in ((first, target), (again, moved)):
        fresh = snap_entry_target(image, np.array(entry.px), np.array(click.px))
        assert (snaps["entry"], snaps["target"]) == fresh
        assert snaps["target"].feature == "washer" and snaps["target"].click_px == click.px
