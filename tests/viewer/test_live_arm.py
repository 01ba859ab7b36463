"""The live arm's joint table: green within one read-out count, red beyond, nothing shown when not live."""

from __future__ import annotations

import numpy as np

from planner3d.viewer.live_arm import joint_table_html, within_one_count

STEP = np.array([0.264, 0.264, 0.264, 0.352, 0.352])


def test_within_one_count_per_joint():
    target = np.zeros(5)
    current = np.array([0.264, -0.2, 0.3, 0.352, -0.36])
    np.testing.assert_array_equal(within_one_count(target, current, STEP), [True, True, False, True, False])


def test_table_colours_and_differences():
    html = joint_table_html(np.zeros(5), np.array([0.1, 1.0, 0.0, 0.0, 0.0]), STEP, "live")
    rows = html.split("<tr")[2:]
    assert "#1a9e3a" in rows[0] and "+0.10" in rows[0]
    assert "#c0392b" in rows[1] and "+1.00" in rows[1]
    assert all("#1a9e3a" in r for r in rows[2:])


def test_table_without_plan_or_live_angles_shows_no_colour():
    html = joint_table_html(None, None, STEP, "disconnected: no port")
    assert "#1a9e3a" not in html and "#c0392b" not in html and "disconnected" in html
