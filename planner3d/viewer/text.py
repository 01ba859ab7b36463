"""What the viewer's panel says and shows: the thesis's report and residual plot, the plan and its verdict, a rehearsal
score, error colours."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from planner3d.io.case import RecordedCase
from planner3d.rehearsal.history import Attempt, history_series
from planner3d.rehearsal.scoring import RehearsalScore, score_lines
from planner3d.viewer.session import Verdict, dial_angles_deg
from planner3d.workflow.calibrate import CaseCalibration
from planner3d.workflow.plan import Plan
from planner3d.workflow.plots import calibration_plot, plot_captions


def error_colours(errors_mm: npt.ArrayLike, full_scale_mm: float) -> npt.NDArray[np.uint8]:
    """Dim grey (0 mm) to white (``full_scale_mm`` and beyond), one RGB row per error (N, 3): never
    the colour of a pick (green is the entry's, red the target's)."""
    t = np.clip(np.asarray(errors_mm, dtype=np.float64) / full_scale_mm, 0.0, 1.0)[:, np.newaxis]
    return np.round((1 - t) * np.array([95, 95, 110]) + t * np.array([255, 255, 255])).astype(np.uint8)


def report_markdown(calibration: CaseCalibration) -> str:
    """The thesis's error report (Section 6.1.4) with its verdict and every reason."""
    r = calibration.report
    verdict = "**PASS**" if r.accepted else "**FAIL**"
    rows = [
        f"| ground truth (mm) | {r.ground_truth_mm.mean:.3f} | {r.ground_truth_mm.std:.3f} | "
        f"{r.ground_truth_mm.max:.3f} |"
    ]
    held = ", held out" if r.backprojection_in_fit_px is not None else ""  # each sphere left out of its fit
    rows += [
        f"| back-projection {n}{held} (px) | {s.mean:.3f} | {s.std:.3f} | {s.max:.3f} |"
        for n, s in r.backprojection_px.items()
    ]
    rows += [
        f"| triangulation {n} (px) | {s.mean:.3f} | {s.std:.3f} | {s.max:.3f} |" for n, s in r.triangulation_px.items()
    ]
    reasons = "\n".join(f"- {reason}" for reason in r.reasons)
    missing = "; ".join(f"{n}: {', '.join(ids)}" for n, ids in calibration.missing.items() if ids)
    return (
        f"{verdict} · {len(calibration.sphere_ids)} spheres in both views\n\n"
        "| error | mean | std | max |\n|---|---|---|---|\n"
        + "\n".join(rows)
        + (f"\n\n{reasons}" if reasons else "")
        + (f"\n\nnot found: {missing}" if missing else "")
    )


def plan_markdown(plan: Plan | None, verdict: Verdict, digits: list[int]) -> str:
    """The five angles to dial (the LCD's reading, ``dial_angles_deg``), depth, and the verdict with its reasons.

    The verdict is never "reachable" while a pick waits for confirmation or a plausibility check
    (``Plan.flags``) fails: it is "check picks" with the reasons.
    """
    if plan is None:
        return "No plan yet." + "".join(f"\n\n{r}" for r in verdict.reasons)
    cells = " | ".join(f"{v:.{d}f}" for v, d in zip(dial_angles_deg(plan), digits))
    text = f"| θ1 | θ2 | θ3 | θ4 | θ5 |\n|---|---|---|---|---|\n| {cells} |\n\n"
    if verdict.status == "check picks":
        text += "**CHECK PICKS** before setting the arm:\n" + "".join(f"\n- ⚠ {r}" for r in verdict.reasons)
    elif verdict.status == "not reachable":
        text += "**NOT reachable:** " + "; ".join(verdict.reasons)
    else:
        text += "**reachable**"
    text += (
        f"\n\nInsertion depth **{plan.insertion_depth_mm:.1f} mm** · wrist markers {plan.marker_reprojection_px:.2f} "
        "px from their picks (rms)"
    )
    spread = plan.readout_spread
    text += (
        f"\n\nMiss from the LCD's resolution alone (perfect images): median {spread.target_median_mm:.1f} mm at the "
        f"target, 95 % under {spread.target_p95_mm:.1f} mm"
    )
    if plan.predicted_miss is not None:
        text += "\n\n" + plan.predicted_miss.summary().replace("EXCEEDS", "**EXCEEDS**")
    return text


def residual_picture(case: RecordedCase, calibration: CaseCalibration, width_px: int = 480) -> npt.NDArray[np.uint8]:
    """The command line's ``--plot`` picture (thesis Figure 6.3), RGB, ``width_px`` wide: the views
    one above the other (each twice as wide as side by side), each with its captions set at a size
    readable in the panel (wrapped), not shrunk with the plot."""
    picture = calibration_plot(case, calibration, captions=False)[:, :, ::-1]
    captions = plot_captions(calibration)
    n = len(captions)
    width = picture.shape[1] // n
    out = []
    for i, lines in enumerate(captions.values()):
        panel = picture[:, i * width : (i + 1) * width]
        height = int(round(panel.shape[0] * width_px / panel.shape[1]))
        out.append(cv2.resize(panel, (width_px, height), interpolation=cv2.INTER_AREA))
        out.append(caption_block(lines, width_px))
    return np.ascontiguousarray(np.vstack(out))


#: The residual plot's caption size: a glyph about 13 px tall at the panel's width.
CAPTION_SCALE = 0.5


def caption_block(lines: tuple[str, ...], width_px: int) -> npt.NDArray[np.uint8]:
    """Caption lines (RGB, white on black text) wrapped at word boundaries to ``width_px``."""
    font, scale, thickness = cv2.FONT_HERSHEY_SIMPLEX, CAPTION_SCALE, 1
    wrapped: list[str] = []
    for line in lines:
        current = ""
        for word in line.split():
            candidate = f"{current} {word}".strip()
            if current and cv2.getTextSize(candidate, font, scale, thickness)[0][0] > width_px - 12:
                wrapped.append(current)
                current = word
            else:
                current = candidate
        wrapped.append(current)
    step = cv2.getTextSize("Ag", font, scale, thickness)[0][1] + 8
    block = np.full((step * len(wrapped) + 8, width_px, 3), 255, np.uint8)
    for k, text in enumerate(wrapped):
        cv2.putText(block, text, (6, step * (k + 1)), font, scale, (0, 0, 0), thickness, cv2.LINE_AA)
    return block


def score_markdown(score: RehearsalScore) -> str:
    """The score as the trainee reads it (``score_lines``: the own part first, the floor beside it, or
    "not settable"), then each pick's distance from the truth."""
    first, *rest = score_lines(score)
    head = "**Score** (the needle a plan from these picks would set) · "
    text = head + first.replace("not settable:", "**not settable:**", 1).replace(
        "your picks' own part:", "**your picks' own part:**", 1
    )
    text += "".join(f"\n\n{line}" for line in rest) + f"\n\n{score.time_s:.0f} s · {score.picks} picks"
    errors = [
        f"{view} {name} {px:.1f} px" for view, names in score.pick_errors_px.items() for name, px in names.items()
    ]
    return text + ("\n\nPicks from the truth: " + ", ".join(errors) if errors else "")


#: The attempt plot's series after the x axis: (label, colour); the own part first, the floor beside it.
HISTORY_SERIES = (
    ("your part at the target, mm", "#d62728"),
    ("system floor at the target, mm", "#7f7f7f"),
    ("needle's target miss, mm", "#ff9f1c"),
)


def history_plot_data(attempts: list[Attempt]) -> tuple[np.ndarray, ...]:
    """The attempt plot's data (x = attempt number, then ``HISTORY_SERIES``): a plan that was not
    settable has no point (NaN: a gap), it has no miss."""
    series = history_series(attempts)
    x = series.attempt.astype(np.float64)
    return (x, series.picks_target_miss_mm, series.floor_target_miss_mm, series.target_miss_mm)
