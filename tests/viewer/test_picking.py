"""The viewer's handlers without a browser: picks -> epipolar curves, snaps, triangulation, undo.

Oracles: the synthetic scene's world points, projected by OpenCV (conftest), not by our code.
"""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.errors import PlannerError
from planner3d.viewer.picking import PickSession


def distance_to_polyline(point: np.ndarray, polyline: np.ndarray) -> float:
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    t = np.clip(np.sum((point - a) * ab, axis=1) / np.sum(ab * ab, axis=1), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - point, axis=1)))


@pytest.fixture()
def session(stereo) -> PickSession:
    return PickSession(stereo.views, stereo.images, stereo.marker_ids)


def test_pick_gives_the_epipolar_curve_through_the_true_correspondence(stereo, session):
    for kind in ("entry", "target", "M3"):
        session.pick("0deg", kind, stereo.raw_px["0deg"][kind])
        curve = session.curve("20deg", kind, samples=800)
        assert len(curve) > 100
        assert distance_to_polyline(stereo.raw_px["20deg"][kind], curve) < 0.05
        # The curve is curved by the 20deg view's distortion: not a straight line in the raw image.
        chord = curve[-1] - curve[0]
        normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
        assert np.max(np.abs((curve - curve[0]) @ normal)) > 0.5


def test_second_pick_snaps_onto_the_curve_and_triangulates_the_world_point(stereo, session):
    session.pick("0deg", "target", stereo.raw_px["0deg"]["target"])
    curve = session.curve("20deg", "target", samples=800)
    tangent = curve[min(len(curve) - 1, 401)] - curve[399]
    normal = np.array([-tangent[1], tangent[0]]) / np.linalg.norm(tangent)
    truth = stereo.raw_px["20deg"]["target"]
    pick = session.pick("20deg", "target", truth + 3.0 * normal)  # 3 px beside the curve
    assert pick.curve_distance_px == pytest.approx(3.0, abs=0.3)
    assert np.linalg.norm(pick.point_px - truth) < 0.2
    X = session.triangulated("target")
    assert np.linalg.norm(X - stereo.points_world["target"]) < 0.2  # 0.2 px along the curve ~ 0.1 mm
    session.snap_to_curve = False
    exact = session.pick("20deg", "target", truth)
    assert exact.curve_px is None
    np.testing.assert_allclose(session.triangulated("target"), stereo.points_world["target"], atol=1e-5)


def test_covariance_is_symmetric_positive_and_scales_with_pick_noise(stereo, session):
    for view in ("0deg", "20deg"):
        session.pick(view, "entry", stereo.raw_px[view]["entry"])
    c1 = session.covariance("entry", 1.0)
    c2 = session.covariance("entry", 2.0)
    np.testing.assert_allclose(c1, c1.T, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(c1) > 0)
    np.testing.assert_allclose(c2, 4.0 * c1, rtol=1e-9)
    # A 20 degree stereo pair is weakest along the mean viewing direction (z): the depth.
    assert np.argmax(np.diag(c1)) == 2


def test_patch_match_suggests_the_corresponding_blob(stereo):
    # The synthetic blobs are a few px wide and 30 px apart: an 8 px patch holds one of them.
    session = PickSession(stereo.views, stereo.images, stereo.marker_ids, match_radius_px=8)
    session.pick("0deg", "target", stereo.raw_px["0deg"]["target"])
    match = session.suggestion("20deg", "target")
    assert match is not None and match.score > 0.8
    assert np.linalg.norm(match.point_px - stereo.raw_px["20deg"]["target"]) < 1.0
    accepted = session.accept("20deg", "target", match.point_px)
    np.testing.assert_allclose(accepted.point_px, match.point_px)


def test_feature_snap_is_applied_shown_and_switchable(stereo):
    truth = stereo.raw_px["0deg"]["M1"]

    def snapper(view, click, kind):
        return (truth, "marker blob") if np.linalg.norm(click - truth) < 5 else None

    session = PickSession(stereo.views, stereo.images, stereo.marker_ids, feature_snapper=snapper)
    pick = session.pick("0deg", "M1", truth + [2.0, -1.0])
    assert pick.feature == "marker blob"
    np.testing.assert_allclose(pick.point_px, truth)
    off = session.set_use_feature("0deg", "M1", False)
    np.testing.assert_allclose(off.point_px, truth + [2.0, -1.0])
    assert session.pick("0deg", "M2", truth + [40.0, 0.0]).feature is None
    # Two phases, as the viewer draws them: the click first, its feature snap after; one undo step.
    first = session.pick("0deg", "M1", truth + [1.0, 1.0], snap_feature=False)
    assert first.feature is None
    np.testing.assert_allclose(session.refine_feature("0deg", "M1").point_px, truth)
    assert session.undo()
    np.testing.assert_allclose(session.get("0deg", "M1").point_px, truth + [2.0, -1.0])


def test_undo_restores_moves_and_removals(stereo, session):
    a = stereo.raw_px["0deg"]["entry"]
    session.pick("0deg", "entry", a)
    session.pick("0deg", "entry", a + 10)  # moved
    session.remove("0deg", "entry")
    assert session.get("0deg", "entry") is None
    assert session.undo()
    np.testing.assert_allclose(session.get("0deg", "entry").point_px, a + 10)
    assert session.undo()
    np.testing.assert_allclose(session.get("0deg", "entry").point_px, a)
    assert session.undo() and session.get("0deg", "entry") is None
    assert not session.undo()
    assert session.pick_count == 2


def test_selections_follow_the_case_format(stereo, session):
    for view in stereo.views:
        for kind in session.kinds:
            session.pick(view, kind, stereo.raw_px[view][kind])
    assert session.complete()
    selections = session.selections()
    assert set(selections) == {"0deg", "20deg"}
    s = selections["20deg"]
    assert set(s.wrist_markers) == set(stereo.marker_ids)
    assert np.linalg.norm(np.array(s.entry) - stereo.raw_px["20deg"]["entry"]) < 0.05


def test_unknown_view_or_kind_is_refused(stereo, session):
    with pytest.raises(PlannerError, match="unknown view"):
        session.pick("90deg", "entry", (1, 2))
    with pytest.raises(PlannerError, match="unknown pick kind"):
        session.pick("0deg", "M9", (1, 2))
