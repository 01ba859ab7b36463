"""CSV formula injection (issue 20.8): point names that start like a formula are exported as text."""

from __future__ import annotations

import csv

import pytest

from planner3d.io.case import load_case
from planner3d.io.csv_cells import spreadsheet_text
from planner3d.paths import assets_dir
from planner3d.viewer.points import PointsSession
from planner3d.workflow.markers import find_markers
from planner3d.workflow.precalibrated import precalibrated_views

HOSTILE = ['=HYPERLINK("http://x.invalid","go")', "+1+1", "-2+3", "@SUM(1)", "\t=1", "\r=1"]


@pytest.mark.parametrize("name", HOSTILE)
def test_a_formula_start_is_quoted(name: str) -> None:
    assert spreadsheet_text(name) == "'" + name


@pytest.mark.parametrize("name", ["P1", "radius, distal", "a=b", " =x", "", "'quoted"])
def test_plain_text_is_left_alone(name: str) -> None:
    assert spreadsheet_text(name) == name


def test_the_exported_csv_carries_the_names_as_text_and_the_numbers_as_numbers(tmp_path) -> None:
    case = load_case(assets_dir() / "cases" / "real-wrist-0002")
    views = precalibrated_views(case)
    beads = find_markers(case, views)
    session = PointsSession(case, views, beads)
    a, b = session.names
    names = HOSTILE[:4]
    for i, (name, match) in enumerate(zip(names, beads.matched)):
        point = "P1" if i == 0 else session.new_point()
        for view in (a, b):
            session.pick(view, point, match.px[view])
        session.rename(point, name)
    rows = list(csv.DictReader(session.export_csv(tmp_path).open(newline="")))
    assert [r["name"] for r in rows] == ["'" + n for n in names]
    for row in rows:  # the numbers stay numbers (a negative one is not quoted)
        assert all(float(v) == float(v) and not v.startswith("'") for k, v in row.items() if k != "name")
