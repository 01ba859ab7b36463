"""Pick snapping (``detection.snap``) against the simulator's ground truth and synthetic rings.

The oracle is the simulator's truth (``ground_truth.views[...].entry_px`` etc.: the raw-pixel
image of the true washer centre, calyx centre, marker centre) and, for the synthetic tests, rings
drawn here by supersampling with known centres. The expert's clicks carry the simulator's ~1 px
of noise; a snap must bring them closer on average, never move one farther by more than 0.5 px,
and refuse (feature ``"none"``, the click unchanged) where it is not sure.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from planner3d.detection.snap import KINDS, SnapResult, ring_model, ring_model_jacobian, snap_entry_target, snap_pick
from planner3d.errors import PlannerError

#: A snap may move a point farther from the truth by at most this, px.
WORSE_TOLERANCE_PX = 0.5
#: Phantom 1 cases (washer inner diameter mm, seed): the smallest washers and the largest.
WASHER_CASES = ((3.0, 41), (8.0, 42))


def _errors(result: SnapResult, click: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(click - truth)), float(np.linalg.norm(np.array(result.point_px) - truth))


def _check_report(result: SnapResult, click: np.ndarray) -> None:
    """The result says what it did: the click, the feature, and how far it moved."""
    assert result.click_px == pytest.approx(tuple(click))
    assert result.moved_px == pytest.approx(float(np.hypot(*(np.array(result.point_px) - click))), abs=1e-9)
    if result.feature == "none":
        assert result.point_px == result.click_px and result.moved_px == 0.0


def _summary(name: str, rows: list[tuple[float, float, bool]]) -> str:
    e = np.array(rows, dtype=np.float64)
    rms = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
    return (
        f"{name}: n={len(e)} snapped {int(e[:, 2].sum())} | click RMS {rms(e[:, 0]):.2f} max {e[:, 0].max():.2f}"
        f" | after snap RMS {rms(e[:, 1]):.2f} max {e[:, 1].max():.2f} px"
    )


@pytest.fixture(scope="module")
def washer_rows(target_views) -> list[tuple[float, float, bool]]:
    """(click error, snapped error, snapped) of every entry and target click of the phantom 1 cases."""
    rows = []
    for washer_mm, seed in WASHER_CASES:
        for view in target_views("phantom1", seed, washer_mm=washer_mm).values():
            for click, truth in ((view.entry_click_px, view.entry_px), (view.target_click_px, view.target_px)):
                result = snap_pick(view.image, click, "auto")
                _check_report(result, click)
                assert result.feature in ("washer", "none")
                rows.append((*_errors(result, click, truth), result.feature != "none"))
    print(_summary("washer clicks", rows))
    return rows


def test_washer_snaps_bring_clicks_closer(washer_rows):
    e = np.array(washer_rows)
    snapped = e[:, 2] > 0
    assert snapped.sum() >= len(e) // 4, "the washer snap refused nearly everything"
    assert e[:, 1].mean() < e[:, 0].mean()
    assert np.sqrt(np.mean(e[snapped, 1] ** 2)) < 0.6 * np.sqrt(np.mean(e[snapped, 0] ** 2))


def test_no_washer_snap_moves_a_point_away_from_the_truth(washer_rows):
    e = np.array(washer_rows)
    assert np.all(e[:, 1] - e[:, 0] <= WORSE_TOLERANCE_PX), e[:, :2]


def test_clicks_not_at_a_washer_centre_are_refused(target_views):
    """Away from any feature, on the washer's steel, and halfway between the two washers."""
    washer_mm, seed = WASHER_CASES[1]
    for view in target_views("phantom1", seed, washer_mm=washer_mm).values():
        midpoint = (view.entry_px + view.target_px) / 2
        clicks = [view.entry_px + [0.0, 150.0], view.entry_px + [-160.0, 20.0], midpoint]
        # on the entry washer's steel, 1.5 inner radii from its centre (4 mm at a magnification of
        # about 1.45 on 0.305 mm pixels: about 19 px)
        inner_px = washer_mm / 2 * 1.45 / 0.305
        clicks.append(view.entry_px + 1.5 * inner_px * np.array([np.cos(2.0), np.sin(2.0)]))
        for click in clicks:
            result = snap_pick(view.image, click, "auto")
            _check_report(result, click)
            assert result.feature == "none", (click, result)


def test_marker_snaps_bring_clicks_closer_and_far_clicks_are_refused(target_views):
    rows = []
    washer_mm, seed = WASHER_CASES[0]
    for view in target_views("phantom1", seed, washer_mm=washer_mm).values():
        for click, truth in zip(view.marker_clicks_px, view.marker_centres_px):
            result = snap_pick(view.image, click, "marker")
            _check_report(result, click)
            rows.append((*_errors(result, click, truth), result.feature == "marker"))
            far = snap_pick(view.image, click + [30.0, -25.0], "marker")
            assert far.feature == "none", far
    print(_summary("marker clicks", rows))
    e = np.array(rows)
    assert e[:, 2].sum() >= len(e) // 2
    assert e[:, 1].mean() < e[:, 0].mean()
    assert np.all(e[:, 1] - e[:, 0] <= WORSE_TOLERANCE_PX)


def test_calyx_clicks_are_not_snapped_by_auto_and_blob_snaps_only_the_centre(target_views):
    """Phantom 2's calyx 2 (45°): the true target is the calyx centre, the entry 8 mm back along
    the approach, at the blob's end. ``auto`` cannot tell them apart and must not snap either;
    the ``blob`` kind moves a target click to the blob's centroid and refuses the entry click."""
    rows = []
    for view in target_views("phantom2", 43, calyx=2).values():
        for click in (view.entry_click_px, view.target_click_px):
            result = snap_pick(view.image, click, "auto")
            _check_report(result, click)
            assert result.feature == "none", result
        entry = snap_pick(view.image, view.entry_click_px, "blob")
        assert entry.feature == "none", entry
        target = snap_pick(view.image, view.target_click_px, "blob")
        _check_report(target, view.target_click_px)
        rows.append((*_errors(target, view.target_click_px, view.target_px), target.feature == "blob"))
    print(_summary("calyx target clicks, blob kind", rows))
    e = np.array(rows)
    assert e[:, 2].all()
    assert e[:, 1].mean() < e[:, 0].mean()
    assert np.all(e[:, 1] - e[:, 0] <= WORSE_TOLERANCE_PX)


# --- synthetic rings (no simulator): exact centres known ------------------------------------


def ring_image(centres, inner_px, axis_ratio=0.94, angle_deg=30.0, size=200, contrast=0.35, seed=0):
    """An 8-bit image of steel rings (outer = 2 inner, similar ellipses) on a light background:
    4x supersampled path lengths, Gaussian blur, Poisson-like noise, a display gamma."""
    import cv2

    s = 4
    ys, xs = (np.mgrid[: size * s, : size * s] + 0.5) / s - 0.5
    a = np.radians(angle_deg)
    mu_l = np.zeros_like(xs)
    for cx, cy in centres:
        u = np.cos(a) * (xs - cx) + np.sin(a) * (ys - cy)
        v = (-np.sin(a) * (xs - cx) + np.cos(a) * (ys - cy)) / axis_ratio
        rho = np.hypot(u, v)
        mu_l += contrast * ((rho >= inner_px) & (rho <= 2 * inner_px))
    light = cv2.resize(np.exp(-mu_l), (size, size), interpolation=cv2.INTER_AREA)
    light = cv2.GaussianBlur(light, (0, 0), 0.9)
    rng = np.random.default_rng(seed)
    light = rng.poisson(6000 * light) / 6000
    return np.clip(18 + 200 * np.clip(light, 0, 1) ** 0.6, 0, 255).astype(np.uint8)


@pytest.mark.parametrize(
    ("inner_px", "offset", "axis_ratio"),
    [(7.0, (0.0, 0.0), 0.94), (9.5, (14.0, 4.0), 1.0), (12.0, (2.5, -5.0), 0.94), (19.0, (6.0, 3.0), 0.9)],
)
def test_synthetic_ring_pairs_snap_to_the_clicked_centre(inner_px, offset, axis_ratio):
    """Two identical rings, the second offset (none: a single washer); clicks ~1 px off the first."""
    first = np.array([100.3, 99.6])
    centres = [first] if offset == (0.0, 0.0) else [first, first + offset]
    image = ring_image(centres, inner_px, axis_ratio)
    for k, d in enumerate(([0.8, -0.5], [-0.6, -0.9])):
        click = first + d
        result = snap_pick(image, click, "washer")
        _check_report(result, click)
        assert result.feature == "washer", (k, result)
        assert np.linalg.norm(np.array(result.point_px) - first) < 0.1


def test_synthetic_blank_and_outside_clicks_are_refused():
    image = ring_image([], 8.0)
    for kind in KINDS:
        assert snap_pick(image, (100.0, 100.0), kind).feature == "none"
        assert snap_pick(image, (-5.0, 100.0), kind).feature == "none"
        assert snap_pick(image, (100.0, 400.0), kind).feature == "none"


def test_unknown_kind_is_a_clear_error():
    with pytest.raises(PlannerError, match="unknown snap kind 'ring'"):
        snap_pick(np.zeros((50, 50), np.uint8), (10.0, 10.0), "ring")


# --- entry and target never merge; the ring fit's analytic Jacobian ---------------------------


def _merging(monkeypatch, centre):
    """Make every single snap land on ``centre`` (what one ring fit over two near-concentric
    washers does on the independent renderer's images), to drive ``snap_entry_target``'s guard."""
    import planner3d.detection.snap as snap

    real = snap.snap_pick
    monkeypatch.setattr(
        snap,
        "snap_pick",
        lambda image, click, kind="auto", r=48.0: replace(
            real(image, click, kind, r), point_px=tuple(centre), feature="washer"
        ),
    )


def test_merged_entry_and_target_are_fitted_jointly(monkeypatch):
    first = np.array([100.3, 99.6])
    second = first + (3.0, -1.5)
    image = ring_image([first, second], 8.0)
    _merging(monkeypatch, 0.5 * (first + second))
    entry, target = snap_entry_target(image, first + [0.4, -0.3], second + [-0.3, 0.5])
    assert entry.feature == target.feature == "washer" and entry.reason == target.reason == ""
    assert (
        np.linalg.norm(np.array(entry.point_px) - first) < 0.1
        and np.linalg.norm(np.array(target.point_px) - second) < 0.1
    )


def test_merged_entry_and_target_on_one_washer_are_refused_with_a_reason(monkeypatch):
    centre = np.array([100.3, 99.6])
    image = ring_image([centre], 8.0)
    _merging(monkeypatch, centre)
    clicks = (centre + [-1.6, 0.4], centre + [1.5, -0.6])
    entry, target = snap_entry_target(image, *clicks)
    for result, click in zip((entry, target), clicks):
        assert (
            result.feature == "none" and result.point_px == pytest.approx(tuple(click)) and "one ring" in result.reason
        )


@pytest.mark.parametrize(("n_rings", "intruder"), [(1, False), (2, False), (2, True)])
def test_ring_model_jacobian_matches_finite_differences(n_rings, intruder):
    from scipy.optimize._numdiff import approx_derivative

    ys, xs = np.mgrid[0:40, 0:40].astype(np.float64)
    xs, ys, origin = xs.ravel(), ys.ravel(), np.array([20.0, 20.0])
    p = [0.8, 0.4, 1.9, 1.1, 0.1, 0.01, -0.02, 0.3, 19.3, 20.7, 8.0, 1.0] + (
        [22.1, 18.4, 1.02, 0.8] if n_rings == 2 else []
    )
    p = np.array(p + ([18.0, 23.0, 5.0, 0.5, 1.6, 0.7, -0.3] if intruder else []))
    analytic = ring_model_jacobian(p, xs, ys, n_rings, origin)
    numeric = approx_derivative(lambda q: ring_model(q, xs, ys, n_rings, origin), p, method="3-point")
    np.testing.assert_allclose(analytic, numeric, atol=1e-6 * np.abs(numeric).max())
    moving = np.abs(numeric).max(axis=0) > 0
    assert (
        moving.all() if n_rings > 1 else moving[np.arange(p.size) != 7].all()
    )  # none untested (one ring: no overlap term)
