"""What the viewer's panel says: the thesis's report, the plan, a rehearsal score, error colours."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from planner3d.rehearsal.scoring import RehearsalScore
from planner3d.workflow.calibrate import CaseCalibration
from planner3d.workflow.plan import Plan


def error_colours(errors_mm: npt.ArrayLike, full_scale_mm: float) -> npt.NDArray[np.uint8]:
    """Green (0 mm) to red (``full_scale_mm`` and beyond), one RGB row per error (N, 3)."""
    t = np.clip(np.asarray(errors_mm, dtype=np.float64) / full_scale_mm, 0.0, 1.0)[:, np.newaxis]
    return np.round((1 - t) * np.array([40, 200, 60]) + t * np.array([230, 40, 40])).astype(np.uint8)


def report_markdown(calibration: CaseCalibration) -> str:
    """The thesis's error report (Section 6.1.4) with its verdict and every reason."""
    r = calibration.report
    verdict = "**PASS**" if r.accepted else "**FAIL**"
    rows = [f"| ground truth (mm) | {r.ground_truth_mm.mean:.3f} | {r.ground_truth_mm.std:.3f} | {r.ground_truth_mm.max:.3f} |"]
    rows += [f"| back-projection {n} (px) | {s.mean:.3f} | {s.std:.3f} | {s.max:.3f} |" for n, s in r.backprojection_px.items()]
    rows += [f"| triangulation {n} (px) | {s.mean:.3f} | {s.std:.3f} | {s.max:.3f} |" for n, s in r.triangulation_px.items()]
    reasons = "\n".join(f"- {reason}" for reason in r.reasons)
    missing = "; ".join(f"{n}: {', '.join(ids)}" for n, ids in calibration.missing.items() if ids)
    return (
        f"{verdict} · {len(calibration.sphere_ids)} spheres in both views\n\n| error | mean | std | max |\n|---|---|---|---|\n"
        + "\n".join(rows) + (f"\n\n{reasons}" if reasons else "") + (f"\n\nnot found: {missing}" if missing else "")
    )  # fmt: skip


def plan_markdown(plan: Plan | None, error: str, step_deg: tuple[float, ...]) -> str:
    """The five angles as the LCD shows them, depth, reachability and flags."""
    if plan is None:
        return error or "No plan yet."
    digits = [max(0, int(np.ceil(-np.log10(s)))) for s in step_deg]
    cells = " | ".join(f"{v:.{d}f}" for v, d in zip(plan.joint_angles_display, digits))
    text = f"| θ1 | θ2 | θ3 | θ4 | θ5 |\n|---|---|---|---|---|\n| {cells} |\n\n**Insertion depth {plan.insertion_depth_mm:.1f} mm**"
    text += "\n\nreachable" if plan.reachable else "\n\n**NOT reachable:** " + "; ".join(plan.reasons)
    text += f" · wrist markers {plan.marker_reprojection_px:.2f} px from their picks (rms)"
    return text + "".join(f"\n- ⚠ {flag}" for flag in plan.flags)


def score_markdown(score: RehearsalScore) -> str:
    return (
        f"**Score** · target miss {score.target_miss_mm:.2f} mm · entry miss {score.entry_miss_mm:.2f} mm · "
        f"angle error {score.angle_error_deg:.2f}° · {score.time_s:.0f} s · {score.picks} picks"
    )
