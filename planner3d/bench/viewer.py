"""``planner3d bench viewer``: the viewer's latency, server side, on the bundled default case.

Two figures (issue 6), each the median / 95th percentile / max over a series of picks:

- *pick*: a click's pixel -> the pick set with its curve snap, its epipolar curve in the other
  image, the patch-match suggestion, the triangulated point, rays and ellipsoid, all drawn (the
  scene messages queued). Target: under 50 ms. The feature snap (``snap_pick``: washer ring
  model, calyx blob, marker candidates) follows and the pick is redrawn: timed separately.
- *re-plan*: registration, IK, the plan table and the 3D plan (needle, ticks, gyro-centre, both
  arm URDFs re-posed). Target: under 100 ms.

Next to them, as references, the core alone: the feature snap and ``plan_from_picks``, without
any drawing. The picks
are the case's expert picks moved by up to 2 px, alternating between the two views and kinds.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from planner3d.io.case import load_case
from planner3d.workflow.plan import Picks, plan_from_picks

TARGETS_MS = {"pick": 50.0, "re-plan": 100.0}


def _stats(times_s: list[float]) -> str:
    ms = 1e3 * np.asarray(times_s)
    return f"median {np.median(ms):6.1f}  p95 {np.percentile(ms, 95):6.1f}  max {ms.max():6.1f} ms"


def run(quick: bool = False) -> int:
    from planner3d.viewer.default_case import default_case_folder
    from planner3d.viewer.app import PlannerViewer

    case = load_case(default_case_folder())
    with tempfile.TemporaryDirectory() as tmp:
        viewer = PlannerViewer(case, port=8790, history_path=Path(tmp) / "bench.sqlite")
        try:
            viewer.calibrate()
            viewer.proceed()
            figures = measure(viewer, repeats=10 if quick else 60)
        finally:
            viewer.stop()
    print(f"planner3d bench viewer: {case.name} ({case.title}), server side, no browser")
    for name, times in figures.items():
        target = TARGETS_MS.get(name)
        verdict = "" if target is None else ("  (target < %.0f ms: %s)" % (target, "met" if np.percentile(1e3 * np.asarray(times), 95) < target else "MISSED"))
        print(f"  {name:<27} {_stats(times)}{verdict}")
    return 0


def measure(viewer, repeats: int) -> dict[str, list[float]]:
    """Time picks (drawn), their feature snap (redrawn), re-plans (drawn), and the core alone."""
    rng = np.random.default_rng(0)
    session = viewer.session
    expert = {(p.view, p.kind): np.array(p.clicked_px) for p in session.picks()}
    keys = [k for k in expert if k[1] in ("entry", "target", "M1")]
    snapper = session.feature_snapper
    times: dict[str, list[float]] = {k: [] for k in ("pick", "feature snap + redraw", "re-plan", "feature snap alone (ref.)", "re-plan, core only (ref.)")}
    for i in range(repeats):
        view, kind = keys[i % len(keys)]
        click = expert[(view, kind)] + rng.uniform(-2.0, 2.0, 2)
        start = time.perf_counter()
        with viewer.lock:  # what the viewer does first on a click (PlannerViewer.pick)
            session.pick(view, kind, click, snap_feature=False)
            viewer.draw_picks((kind,))
        times["pick"].append(time.perf_counter() - start)
        start = time.perf_counter()
        with viewer.lock:  # then: the feature snap and the pick redrawn
            session.refine_feature(view, kind)
            viewer.draw_picks((kind,))
        times["feature snap + redraw"].append(time.perf_counter() - start)
        start = time.perf_counter()
        snapper(view, click, kind)
        times["feature snap alone (ref.)"].append(time.perf_counter() - start)
        start = time.perf_counter()
        with viewer.lock:
            viewer.replan()
            viewer._draw_plan()
        times["re-plan"].append(time.perf_counter() - start)
        picks = {
            n: Picks({m: session.get(n, m).point_px for m in viewer.markers.ids}, session.get(n, "entry").point_px, session.get(n, "target").point_px)
            for n in viewer.names
        }
        start = time.perf_counter()
        plan_from_picks(viewer.calibration.views, picks, viewer.markers, viewer.theta_imaging, viewer.case.gyro_offset_mm,
                        np.asarray(viewer.case.joint_step_deg), viewer.arm)  # fmt: skip
        times["re-plan, core only (ref.)"].append(time.perf_counter() - start)
    return times
