"""The calibration report's text says which back-projection error it shows: held out (each sphere
left out of its view's fit, issue 21.2) or the thesis's in-fit figure."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from planner3d.geometry.quality import QualityReport, Stats
from planner3d.viewer.text import report_markdown


def calibration_with(backprojection_in_fit_px):
    s = Stats.of([0.1, 0.2, 0.3])
    report = QualityReport(
        ground_truth_mm=s,
        backprojection_px={"0deg": s, "20deg": s},
        triangulation_px={"combined": s},
        accepted=True,
        reasons=(),
        ground_truth_errors_mm=np.zeros(3),
        backprojection_in_fit_px=backprojection_in_fit_px,
    )
    return SimpleNamespace(report=report, sphere_ids=("0", "1", "2"), missing={})


def test_the_back_projection_is_labelled_held_out_when_it_is() -> None:
    s = Stats.of([0.01, 0.02])
    text = report_markdown(calibration_with({"0deg": s, "20deg": s}))
    assert "| back-projection 0deg, held out (px) |" in text and "| back-projection 20deg, held out (px) |" in text
    assert "held out" not in report_markdown(calibration_with(None))
