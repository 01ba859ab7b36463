"""PNG plots the command line writes (drawn with OpenCV; saved atomically)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from planner3d.errors import PlannerError
from planner3d.io.case import RecordedCase
from planner3d.io.destinations import check_outside_cases
from planner3d.io.images import write_bytes_atomic
from planner3d.workflow.calibrate import CaseCalibration

SCALE = 0.5
#: The largest residual arrow of a panel is drawn about this long (px of the plot).
RESIDUAL_ARROW_PX = 30.0
BLUE, RED, GREEN, GREY = (200, 80, 0), (0, 0, 220), (0, 150, 0), (120, 120, 120)


def calibration_plot(case: RecordedCase, result: CaseCalibration, captions: bool = True) -> np.ndarray:
    """Thesis Figure 6.3 for both views: detected centres (blue circles), their distortion-corrected
    positions (red crosses, joined to the detection), and each sphere's reprojection residual in
    the raw image (green arrows, magnified so the largest is clearly visible: the legend gives the
    gain). Returns a BGR image, the views side by side; ``captions=False`` leaves each panel's two
    caption lines (``plot_captions``) out, for an edge that sets them at its own size."""
    panels = []
    for name, calibration in result.views.items():
        view = result.results[name]
        h, w = case.carm.image_size_px[::-1] if case.carm.image_size_px else (1024, 1280)
        panel = np.full((int(h * SCALE) + 40, int(w * SCALE), 3), 255, np.uint8)
        c = np.array(view.circle.centre_px) * SCALE
        cv2.circle(panel, tuple(int(v) for v in c), int(view.circle.radius_px * SCALE), GREY, 1, cv2.LINE_AA)
        found = view.match.found
        detected = view.centres_raw_px[found]
        corrected = calibration.distortion.to_corrected(detected)
        residuals = calibration.residuals_px
        largest = float(np.max(np.linalg.norm(residuals, axis=1), initial=0.0))
        gain = residual_gain(largest)
        for d, k in zip(detected * SCALE, corrected * SCALE):
            cv2.line(panel, _pt(d), _pt(k), GREY, 1, cv2.LINE_AA)
            cv2.circle(panel, _pt(d), 4, BLUE, 1, cv2.LINE_AA)
            cv2.drawMarker(panel, _pt(k), RED, cv2.MARKER_CROSS, 8, 1, cv2.LINE_AA)
        for d, r in zip(detected * SCALE, residuals * SCALE * gain):  # on top, so short arrows stay visible
            cv2.arrowedLine(panel, _pt(d), _pt(d + r), GREEN, 2, cv2.LINE_AA, tipLength=0.3)
        text, legend = plot_captions(result)[name]
        if captions:
            cv2.putText(
                panel, text, (8, panel.shape[0] - 22), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA
            )
            cv2.putText(
                panel, legend, (8, panel.shape[0] - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1, cv2.LINE_AA
            )
        panels.append(panel)
    return np.hstack(panels)


def plot_captions(result: CaseCalibration) -> dict[str, tuple[str, str]]:
    """View name -> the two caption lines of its panel in ``calibration_plot``: what it shows, the legend."""
    out = {}
    for name, calibration in result.views.items():
        found = result.results[name].match.found
        largest = float(np.max(np.linalg.norm(calibration.residuals_px, axis=1), initial=0.0))
        out[name] = (
            f"{name}: {found.sum()} spheres, model {calibration.distortion.name}, RMS {calibration.rms_px:.3f} px",
            f"blue: detected  red: corrected  green: reprojection residual x{residual_gain(largest):g} "
            f"(largest {largest:.3f} px)",
        )
    return out


def residual_gain(largest_px: float) -> float:
    """A round magnification (1, 2 or 5 times a power of ten) that draws ``largest_px`` about ``RESIDUAL_ARROW_PX``
    long."""
    if not largest_px > 0:
        return 1.0
    wanted = RESIDUAL_ARROW_PX / (largest_px * SCALE)
    power = 10.0 ** np.floor(np.log10(wanted))
    return float(max(step * power for step in (1, 2, 5) if step * power <= wanted))


def write_calibration_plot(path: str | Path, case: RecordedCase, result: CaseCalibration) -> None:
    """Write ``calibration_plot`` as a PNG, atomically (never inside a case folder)."""
    check_outside_cases(path, "the calibration plot")
    ok, data = cv2.imencode(".png", calibration_plot(case, result))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(path, data.tobytes())
    except OSError as exc:
        raise PlannerError(f"{path}: cannot write the plot ({exc.strerror or exc})") from None


def _pt(p: np.ndarray) -> tuple[int, int]:
    return int(round(p[0])), int(round(p[1]))
