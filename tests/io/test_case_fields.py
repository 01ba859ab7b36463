"""The case parser's public field parsers, which other blocks of case.json (verify) share."""

from __future__ import annotations

from planner3d.geometry.markers import MARKER_IDS
from planner3d.io.case import FieldProblems, parse_image_path, parse_joint_angles, parse_per_view, parse_selection

PICKS = {m: [10.0 + i, 20.0] for i, m in enumerate(MARKER_IDS)}


def test_parse_selection_reads_markers_entry_and_target():
    p = FieldProblems("case.json")
    sel = parse_selection({"wrist_markers": PICKS, "entry": [1, 2], "target": [3.5, 4]}, "selections.0deg", p)
    assert p.items == []
    assert sel.wrist_markers["M3"] == (12.0, 20.0) and sel.entry == (1.0, 2.0) and sel.target == (3.5, 4.0)


def test_parse_selection_with_required_markers_and_pairing_reports_every_problem():
    p = FieldProblems("case.json")
    picks = {"M1": [1.0, 2.0], "M2": [1.0], "M7": [0.0, 0.0]}
    sel = parse_selection(
        {"wrist_markers": picks, "entry": [1, 2]}, "verify.selections.0deg", p, MARKER_IDS, paired=True
    )
    assert sel.wrist_markers == {"M1": (1.0, 2.0)}
    text = "\n".join(p.items)
    assert "case.json: field 'verify.selections.0deg.wrist_markers': missing M3, M4" in text
    assert "field 'verify.selections.0deg.wrist_markers.M2': must be a pixel [x, y]" in text
    assert "field 'verify.selections.0deg.wrist_markers.M7': unknown marker" in text
    assert "field 'verify.selections.0deg': give both 'entry' and 'target' or neither" in text
    assert len(p.items) == 4


def test_without_required_markers_partial_picks_are_fine_and_a_non_object_is_refused():
    p = FieldProblems("case.json")
    assert parse_selection({"entry": [1, 2]}, "selections.a", p).wrist_markers == {}
    assert p.items == []
    assert parse_selection([1, 2], "selections.a", p) is None
    assert p.items and "field 'selections.a': must be an object" in p.items[0]


def test_parse_image_path_needs_a_file_inside_the_folder(tmp_path):
    (tmp_path / "a.png").write_bytes(b"x")
    p = FieldProblems("case.json")
    assert parse_image_path("a.png", "v.target_image", tmp_path, p) == "a.png"
    assert parse_image_path("b.png", "v.target_image", tmp_path, p) is None
    assert parse_image_path("../a.png", "v.target_image", tmp_path, p) is None
    assert parse_image_path(3, "v.target_image", tmp_path, p) is None
    assert [i.split(": ", 2)[2] for i in p.items] == [
        "file 'b.png' not found in the case folder",
        "path '../a.png' leaves the case folder (paths must stay inside it)",
        "must be a file name relative to the case folder, got 3",
    ]


def test_parse_joint_angles():
    p = FieldProblems("case.json")
    assert parse_joint_angles([1, 2, 3, 4, 5], "joint_angles_deg", p) == (1.0, 2.0, 3.0, 4.0, 5.0)
    assert parse_joint_angles(None, "joint_angles_deg", p, required=False) is None
    assert parse_joint_angles(None, "joint_angles_deg", p) is None
    assert parse_joint_angles([1, 2, float("nan"), 4, 5], "joint_angles_deg", p) is None
    assert len(p.items) == 2


def test_parse_per_view_keeps_the_views_and_reports_unknown_and_missing_ones():
    p = FieldProblems("case.json")
    out = parse_per_view({"0deg": 1, "side": 2}, "verify.views", ["0deg", "20deg"], p, required="verify image")
    assert out == {"0deg": 1}
    assert [i.split(": ", 1)[1] for i in p.items] == [
        "field 'verify.views': no verify image for view '20deg' (views: 0deg, 20deg)",
        "field 'verify.views.side': names no view of the case (views: 0deg, 20deg)",
    ]
    assert parse_per_view({"0deg": 1}, "selections", ["0deg", "20deg"], FieldProblems("c")) == {
        "0deg": 1
    }  # may leave views out
    assert (
        parse_per_view([1], "selections", ["0deg"], p) is None and "must be an object keyed by view name" in p.items[-1]
    )
