"""The points controller of a pre-calibrated case (no browser), on the real case real-wrist-0002.

Oracles: ``planner3d markers``'s detections and triangulation of the same pixels (the command the
viewer must agree with), OpenCV (its projection and epipolar lines, an independent
implementation), and the case folder's own bytes (never modified).
"""

from __future__ import annotations

import csv
import os

import cv2
import numpy as np
import pytest

from planner3d.cli import main
from planner3d.errors import PlannerError
from planner3d.geometry.camera import decompose_projection
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.viewer.points import BEAD_SNAP_RADIUS_PX, PointsSession
from planner3d.workflow.markers import find_markers
from planner3d.workflow.precalibrated import precalibrated_views

CASE = assets_dir() / "cases" / "real-wrist-0002"


@pytest.fixture(scope="module")
def real():
    case = load_case(CASE)
    views = precalibrated_views(case)
    return case, views, find_markers(case, views)


@pytest.fixture
def session(real):
    case, views, beads = real
    return PointsSession(case, views, beads)


def project_opencv(P, X):
    K, R, C = decompose_projection(P)
    image_points, _ = cv2.projectPoints(
        np.asarray(X, np.float64).reshape(-1, 1, 3), cv2.Rodrigues(R)[0], -R @ C, K, None
    )
    return image_points.reshape(-1, 2)


def folder_state(folder):
    return sorted((p.name, p.stat().st_mtime_ns, p.stat().st_size) for p in folder.iterdir())


def test_picked_beads_are_triangulated_as_planner3d_markers_triangulates_them(session, real):
    _, views, beads = real
    a, b = session.names
    rng = np.random.default_rng(7)
    matches = beads.matched[:3]
    assert len(matches) == 3
    for i, m in enumerate(matches):
        kind = session.kinds[i] if i < len(session.kinds) else session.new_point()
        for n in (a, b):
            session.pick(n, kind, m.px[n] + rng.uniform(-3.0, 3.0, 2))  # a few px off: the bead snap takes the centre
    points = session.points()
    for p, m in zip(points, matches):
        np.testing.assert_allclose(p.world_mm, m.world_mm, atol=1e-9)
        assert p.epipolar_px == pytest.approx(m.epipolar_px, abs=1e-9) and p.reprojection_px == pytest.approx(
            m.reprojection_px, abs=1e-9
        )
        # OpenCV's projection of the 3D point lands back on the picks within the reported reprojection residual.
        errors = [np.linalg.norm(project_opencv(views[n].P, p.world_mm)[0] - p.px[n]) for n in (a, b)]
        assert np.sqrt(np.mean(np.square(errors))) == pytest.approx(p.reprojection_px, abs=1e-6)
        assert p.reprojection_px < 1.5


def test_a_click_near_a_bead_takes_the_detectors_centre_and_a_click_elsewhere_snaps_onto_the_curve(session, real):
    _, views, beads = real
    a, b = session.names
    m = beads.matched[0]
    for offset in ((4.0, 0.0), (-2.5, 3.0), (0.0, -6.0)):
        session.pick(a, "P1", m.px[a] + offset)
        pick = session.picks.get(a, "P1")
        assert pick.feature == "bead" and np.linalg.norm(pick.point_px - m.px[a]) < 0.5
    assert session.unconfirmed[(a, "P1")].startswith("moved 6.0 px by the bead")
    # No bead within the radius in the other view: the click goes onto the epipolar line (OpenCV's).
    centres = beads.detections[b].centres_px
    click = m.px[b] + [60.0, 0.0]
    assert np.min(np.linalg.norm(centres - click, axis=1)) > BEAD_SNAP_RADIUS_PX
    session.pick(b, "P1", click)
    pick = session.picks.get(b, "P1")
    assert pick.feature is None and pick.curve_px is not None
    Pa, Pb = views[a].P, views[b].P
    F, _ = cv2.findFundamentalMat(
        project_opencv(Pa, np.random.default_rng(1).uniform(50, 200, (40, 3))),
        project_opencv(Pb, np.random.default_rng(1).uniform(50, 200, (40, 3))),
        cv2.FM_8POINT,
    )
    line = cv2.computeCorrespondEpilines(np.array([[m.px[a]]]), 1, F).reshape(3)
    assert abs(line @ [*pick.point_px, 1.0]) / np.linalg.norm(line[:2]) < 0.05
    # Switching the bead snap off keeps the click (then the curve snap).
    session.set_snaps(curve=False, feature=False)
    session.pick(a, "P1", m.px[a] + [4.0, 0.0])
    assert session.picks.get(a, "P1").feature is None
    np.testing.assert_allclose(session.picks.get(a, "P1").point_px, m.px[a] + [4.0, 0.0])


def test_csv_export_is_atomic_outside_the_case_and_reads_back(session, real, tmp_path, monkeypatch):
    _, _, beads = real
    a, b = session.names
    before = folder_state(CASE)
    assert session.why_not("export") == "pick a point in both images first"
    with pytest.raises(PlannerError, match="nothing to export"):
        session.export_csv(tmp_path)
    for i, m in enumerate(beads.matched[:2]):
        kind = "P1" if i == 0 else session.new_point()
        for n in (a, b):
            session.pick(n, kind, m.px[n])
    session.rename("P1", 'radius, "distal"')  # a comma and quotes: quoted by the CSV writer
    session.new_point()  # picked nowhere: not exported
    path = session.export_csv(tmp_path)
    assert path.parent == tmp_path and session.messages["export"] == f"Wrote 2 points to `{path}`"
    rows = list(csv.DictReader(path.open()))
    assert [r["name"] for r in rows] == ['radius, "distal"', "P2"]
    for row, m in zip(rows, beads.matched[:2]):
        np.testing.assert_allclose(
            [float(row[f"{n}_{c}_px"]) for n in (a, b) for c in "xy"], np.concatenate([m.px[a], m.px[b]]), atol=1e-3
        )
        np.testing.assert_allclose([float(row[k]) for k in ("x_mm", "y_mm", "z_mm")], m.world_mm, atol=1e-4)
        assert float(row["epipolar_px"]) == pytest.approx(m.epipolar_px, abs=1e-3)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temporary file left
    monkeypatch.setattr(session, "csv_filename", lambda: path.name)  # an export in the same second
    with pytest.raises(PlannerError, match="already exists"):
        session.export_csv(tmp_path)  # never overwritten
    # Never into the case's folder (also reached through a link); a folder that does not exist is refused.
    (tmp_path / "link").symlink_to(CASE)
    for folder in (CASE, tmp_path / "link"):
        with pytest.raises(PlannerError, match="never modified"):
            session.export_csv(folder)
    with pytest.raises(PlannerError, match="does not exist"):
        session.export_csv(tmp_path / "missing")
    # A write that fails half-way leaves nothing behind (temporary file, then os.replace).
    other = tmp_path / "other"
    other.mkdir()

    def broken_replace(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(PlannerError, match="could not write .*No space left"):
        session.export_csv(other)
    assert list(other.iterdir()) == []
    assert folder_state(CASE) == before


def test_refusals_say_why(session, capsys):
    assert "no arm" in session.why_not("plan") and "pre-calibrated (mayacam2 files)" in session.why_not("calibrate")
    assert session.why_not("remove", "P1") == "P1 is not picked" and session.why_not("undo") == "nothing to undo"
    for name, message in (("  ", "cannot be empty"), ("P1\nP2", "control characters"), ("x" * 41, "at most 40")):
        with pytest.raises(PlannerError, match=message):
            session.rename("P1", name)
    session.new_point("ulna")
    with pytest.raises(PlannerError, match="already called 'ulna'"):
        session.rename("P1", "ulna")
    with pytest.raises(PlannerError, match="outside cam01's 1760 x 1760 image"):
        session.pick("cam01", "P1", (1800.0, 10.0))
    with pytest.raises(PlannerError, match="not on the image"):
        session.pick("cam01", "P1", (np.nan, 10.0))
    with pytest.raises(PlannerError, match="unknown point 'P9'"):
        session.pick("cam01", "P9", (10.0, 10.0))
    assert (
        session.run("pick", lambda: session.pick("cam01", "P9", (10.0, 10.0))) is None
        and "unknown point" in session.errors["pick"]
    )
    with pytest.raises(PlannerError, match="not a pre-calibrated case"):
        PointsSession(load_case(assets_dir() / "cases" / "rep1-run1"))
    assert main(["view", str(CASE), "--simulate-arm", "--duration", "0.1"]) == 2
    assert (
        "--simulate-arm needs a planning case; the viewer opens a pre-calibrated case for picking and triangulating "
        "points only" in capsys.readouterr().err
    )


def test_the_panel_says_when_the_images_look_exchanged(real) -> None:
    """The viewer shows what ``planner3d markers`` says of the pair (issue 20.7): here the
    detections of the real case checked against the two calibrations exchanged."""
    from dataclasses import replace

    from planner3d.workflow.markers import pair_consistency

    case, views, beads = real
    names = list(views)
    assert "Warning" not in PointsSession(case, views, beads).beads_status()
    exchanged = {names[0]: views[names[1]], names[1]: views[names[0]]}
    a, b = (beads.detections[n].centres_px for n in names)
    reasons = pair_consistency(names, exchanged, a, b, beads.epipolar_gate_px)
    status = PointsSession(case, views, replace(beads, reasons=reasons)).beads_status()
    assert "Warning" in status and "look exchanged" in status


def test_a_snap_is_judged_in_screen_pixels_and_new_point_reuses_an_empty_one(session, real):
    """Issue 19.8: a bead 4 image px from the click asks for confirmation only where that is more
    than ``CONFIRM_MOVE_PX`` on the screen (at fit zoom one screen px shows about three image px);
    an unnamed "New point" takes the first point picked nowhere before making another."""
    from planner3d.viewer.session import CONFIRM_MOVE_PX

    _, _, beads = real
    a, b = session.names
    m = beads.matched[0]
    session.pick(a, "P1", m.px[a] + [4.0, 0.0], image_px_per_screen_px=3.1)  # 1.3 screen px
    assert session.picks.get(a, "P1").moved_px > CONFIRM_MOVE_PX and session.unconfirmed == {}
    session.pick(a, "P1", m.px[a] + [4.0, 0.0], image_px_per_screen_px=1.0)  # zoomed in: 4 screen px
    assert list(session.unconfirmed) == [(a, "P1")]
    assert session.new_point() == "P2" and session.new_point() == "P2" and session.kinds == ("P1", "P2")
    assert session.new_point("ulna") == "P3"  # a name asked for: a new point


def test_listeners_are_told_outside_the_lock(session, real):
    """Issue 18.2 for the points mode: every change is announced with the session's lock free (a
    listener that draws may take as long as it likes; another thread's click is not held up)."""
    import threading

    free = []

    def listener(event) -> None:
        got = []
        t = threading.Thread(target=lambda: got.append(session.lock.acquire(timeout=1.0)))
        t.start()
        t.join()
        if got[0]:
            session.lock.release()
        free.append(got[0])

    session.subscribe(listener)
    _, _, beads = real
    m = beads.matched[0]
    session.pick(session.names[0], "P1", m.px[session.names[0]])
    session.rename("P1", "radius")
    session.new_point()
    session.undo()
    assert free and all(free), free
