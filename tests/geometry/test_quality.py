"""The thesis's quality report (Section 6.1.4): its measures and its acceptance rule."""

from __future__ import annotations

import numpy as np
import pytest

from planner3d.geometry.calibration import ViewCalibration
from planner3d.geometry.camera import project
from planner3d.geometry.distortion import ThesisRadial
from planner3d.geometry.quality import AcceptanceThresholds, quality_report

CENTRE = (639.5, 511.5)


def exact_views(carm_views):
    return {
        name: ViewCalibration(P, ThesisRadial(CENTRE), np.zeros((0, 2)), "test")
        for name, P in zip(("0deg", "20deg"), carm_views)
    }


def test_exact_data_has_no_error_and_is_accepted(carm_views, object_points):
    views = exact_views(carm_views)
    detections = {name: project(v.P, object_points) for name, v in views.items()}
    report = quality_report(object_points, detections, views)
    assert report.accepted and report.reasons == ()
    assert report.ground_truth_mm.max < 1e-8
    assert report.backprojection_px["0deg"].max < 1e-8
    assert report.triangulation_px["combined"].max < 1e-8


def test_a_known_shift_shows_as_back_projection_error(carm_views, object_points):
    """Detections of one view moved by exactly 3 px: its back-projection error is 3 px on every
    sphere (mean 3, std 0); the other view's is 0."""
    views = exact_views(carm_views)
    detections = {name: project(v.P, object_points) for name, v in views.items()}
    detections["0deg"] = detections["0deg"] + [3.0, 0.0]
    report = quality_report(object_points, detections, views)
    assert report.backprojection_px["0deg"].mean == pytest.approx(3.0)
    assert report.backprojection_px["0deg"].std == pytest.approx(0.0, abs=1e-9)
    assert report.backprojection_px["20deg"].max < 1e-8
    assert report.ground_truth_mm.mean > 0.1  # the shifted rays no longer meet at the spheres


def test_noise_gives_stats_as_numpy_computes_them(carm_views, object_points):
    views = exact_views(carm_views)
    rng = np.random.default_rng(50)
    detections = {name: project(v.P, object_points) + rng.normal(0, 0.7, (35, 2)) for name, v in views.items()}
    report = quality_report(object_points, detections, views)
    errors = np.linalg.norm(project(views["20deg"].P, object_points) - detections["20deg"], axis=1)
    stats = report.backprojection_px["20deg"]
    assert (stats.min, stats.mean, stats.max, stats.std) == pytest.approx(
        (errors.min(), errors.mean(), errors.max(), errors.std())
    )
    assert report.triangulation_px["combined"].mean < report.backprojection_px["20deg"].mean


def test_acceptance_rule_spells_out_every_reason(carm_views, object_points):
    views = exact_views(carm_views)
    rng = np.random.default_rng(51)
    detections = {name: project(v.P, object_points) + rng.normal(0, 2.0, (35, 2)) for name, v in views.items()}
    strict = AcceptanceThresholds(ground_truth_std_mm=0.01, backprojection_std_px=0.01, triangulation_std_px=0.01)
    report = quality_report(object_points, detections, views, strict)
    assert not report.accepted
    text = "\n".join(report.reasons)
    for expected in (
        "ground-truth error std",
        "back-projection error std of view 0deg",
        "back-projection error std of view 20deg",
        "triangulation error std of view 0deg",
        "triangulation error std of both views combined",
    ):
        assert expected in text
    assert len(report.reasons) == 6
    lenient = quality_report(object_points, detections, views)
    assert lenient.accepted, lenient.reasons


def test_to_dict_has_the_contract_fields(carm_views, object_points):
    views = exact_views(carm_views)
    detections = {name: project(v.P, object_points) for name, v in views.items()}
    data = quality_report(object_points, detections, views).to_dict()
    assert set(data) >= {"accepted", "reasons", "ground_truth_mm", "triangulation_px"}
    assert set(data["triangulation_px"]) == {"0deg", "20deg", "combined"}
    assert set(data["ground_truth_mm"]) == {"mean", "std", "min", "max"}


def test_held_out_back_projection_is_reported_and_judged_with_the_in_fit_kept(carm_views, object_points):
    """A view whose held-out residuals are 4 px (an over-fitted view: exact in fit) is reported with
    the held-out figure, refused by its std, and its in-fit figure (0 px) kept beside it."""
    from planner3d.geometry.quality import held_out_backprojection

    views = exact_views(carm_views)
    detections = {name: project(v.P, object_points) for name, v in views.items()}
    spread = np.zeros((35, 2))
    spread[::2, 0] = 8.0  # half the spheres 8 px off when held out, half exact: std 4 px
    views["0deg"] = ViewCalibration(views["0deg"].P, views["0deg"].distortion, np.zeros((35, 2)), "test", spread)
    views["20deg"] = ViewCalibration(
        views["20deg"].P, views["20deg"].distortion, np.zeros((35, 2)), "test", np.zeros((35, 2))
    )
    rows = np.arange(35)
    held = {name: held_out_backprojection(views[name], detections[name], rows) for name in views}
    report = quality_report(object_points, detections, views, held_out_backprojection_px=held)
    assert report.backprojection_px["0deg"].max == pytest.approx(8.0)
    assert report.backprojection_in_fit_px["0deg"].max < 1e-8
    assert not report.accepted and any("view 0deg" in reason for reason in report.reasons)
    data = report.to_dict()
    assert data["backprojection_method"].startswith("held out")
    assert data["backprojection_in_fit_px"]["0deg"]["max"] < 1e-8
