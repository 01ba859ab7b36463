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


def test_the_swap_check_of_the_target_images_is_made_once_per_session(bundled_calibration, monkeypatch):
    """It needs no picks: a moved target re-plans without it, and the plan's flags are as afresh."""
    from dataclasses import replace

    from planner3d.workflow.case_plan import targeting_input

    case = load_case(resolve_case("rep1-run1"))
    inp = targeting_input(case, bundled_calibration(case))
    calls = []
    check = targeting.swapped_target_images
    monkeypatch.setattr(targeting, "swapped_target_images", lambda *a: calls.append(1) or check(*a))
    memo = targeting.SnapMemo()
    first = targeting.targeting(inp, memo, views=False)
    view = inp.names[0]
    clicks = tuple(
        replace(c, px=(c.px[0] + 0.7, c.px[1])) if (c.view, c.kind) == (view, "target") else c for c in inp.clicks
    )
    moved = replace(inp, clicks=clicks)
    again = targeting.targeting(moved, memo, views=False)
    assert len(calls) == 1 and first.plan is not None and again.plan is not None
    fresh = targeting.targeting(moved, views=False)
    assert len(calls) == 2
    assert again.plan.flags == fresh.plan.flags and again.plan.to_dict() == fresh.plan.to_dict()
