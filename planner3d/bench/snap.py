"""``planner3d bench snap``: pick snapping (``detection.snap``) against the simulator's ground truth.

For simulated targetings (phantom 1 with 3, 4, 5 and 8 mm washers, phantom 2's calyces, the
porcine-like kidney) it snaps the simulated expert's clicks (about 1 px of noise) and prints, per
feature: the clicks' error from the truth, the snapped points' error (RMS and max, px), how often
the snap refuses, the worst change (snapped error minus click error; a snap must never move a
point away from the truth) and the time per snap. Entry and target clicks on the washers are
snapped with ``auto`` (as ``planner3d plan`` does), the wrist markers with ``marker``, calyx
targets with ``blob``; calyx entry and target clicks with ``auto`` must all be refused (a calyx's
entry is not its blob centre).

Only the target images are rendered (a few seconds per targeting).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planner3d.detection.snap import snap_pick

#: (scene, seed, options) of the full run; the quick run takes the first of each scene.
CASES = (
    ("phantom1", 61, {"washer_mm": 3.0}),
    ("phantom1", 62, {"washer_mm": 4.0}),
    ("phantom1", 63, {"washer_mm": 5.0}),
    ("phantom1", 64, {"washer_mm": 8.0}),
    ("phantom1", 65, {"washer_mm": 3.0}),
    ("phantom1", 66, {"washer_mm": 4.0}),
    ("phantom1", 67, {"washer_mm": 5.0}),
    ("phantom1", 68, {"washer_mm": 8.0}),
    ("phantom2", 69, {"calyx": 1}),
    ("phantom2", 70, {"calyx": 2}),
    ("phantom2", 71, {"calyx": 3}),
    ("porcine", 72, {}),
)


@dataclass(frozen=True, eq=False)
class TargetView:
    """One simulated target image and its truth (raw px).

    Attributes:
        image: (H, W) uint8.
        entry_px, target_px: (2,) noiseless raw pixels of the true entry and target.
        entry_click_px, target_click_px: (2,) the simulated expert's clicks.
        marker_centres_px: (M, 2) images of the wrist markers' centres.
        marker_clicks_px: (M, 2) the expert's marker clicks, same order.
    """

    image: np.ndarray
    entry_px: np.ndarray
    target_px: np.ndarray
    entry_click_px: np.ndarray
    target_click_px: np.ndarray
    marker_centres_px: np.ndarray
    marker_clicks_px: np.ndarray


def simulated_target_views(scene: str, seed: int, **options) -> dict[str, TargetView]:
    """The target images of one simulated targeting, view name -> TargetView.

    The truth is defined as a simulated case's ``ground_truth.views[...]`` defines it: the true
    exposure's raw-pixel image (``Exposure.raw_of_world``) of the true entry, target and marker
    centres; the clicks are the simulated expert's selections.

    Args:
        scene: ``phantom1``, ``phantom2`` or ``porcine``.
        seed: the session's seed.
        options: ``simulate.library.make_scene`` options (``washer_mm``, ``calyx``).
    """
    from planner3d.arm.kinematics import forward_kinematics
    from planner3d.geometry.transforms import transform_points
    from planner3d.simulate.library import GYRO_OFFSET_MM, make_scene
    from planner3d.simulate.theatre import draw_session, targeting

    session = draw_session(seed, None)
    shot = targeting(session, make_scene(scene, session, **options), 0, GYRO_OFFSET_MM[scene])
    T_world_wrist = shot.T_world_base @ forward_kinematics(session.arm, shot.theta_true_deg)
    markers_world = transform_points(T_world_wrist, session.markers.centres_mm)
    views = {}
    for name, selection in shot.selections.items():
        exposure = shot.shots[name].exposure
        entry_px, target_px = exposure.raw_of_world(np.vstack([shot.entry_world_mm, shot.target_world_mm]))
        views[name] = TargetView(
            image=shot.shots[name].image,
            entry_px=entry_px,
            target_px=target_px,
            entry_click_px=np.asarray(selection.entry, dtype=np.float64),
            target_click_px=np.asarray(selection.target, dtype=np.float64),
            marker_centres_px=exposure.raw_of_world(markers_world),
            marker_clicks_px=np.array([selection.wrist_markers[m] for m in session.markers.ids], dtype=np.float64),
        )
    return views


def _snap(view: TargetView, click: np.ndarray, truth: np.ndarray, kind: str) -> tuple[float, float, bool, float]:
    """(click error, snapped error, snapped, seconds) of one snap."""
    start = time.perf_counter()
    result = snap_pick(view.image, click, kind)
    elapsed = time.perf_counter() - start
    point = np.array(result.point_px)
    return float(np.linalg.norm(click - truth)), float(np.linalg.norm(point - truth)), result.feature != "none", elapsed


def _line(name: str, rows: list) -> str:
    if not rows:
        return f"  {name:32} (none)"
    e = np.array(rows, dtype=np.float64)
    s = e[:, 2] > 0
    rms = lambda v: float(np.sqrt(np.mean(v**2))) if v.size else float("nan")  # noqa: E731
    snapped = f"{rms(e[s, 0]):5.2f} -> {rms(e[s, 1]):5.2f} (max {e[s, 1].max():4.2f})" if s.any() else "   -"
    return (
        f"  {name:32}{len(e):4d}{100 * (1 - s.mean()):8.0f}%  {rms(e[:, 0]):5.2f} {e[:, 0].max():5.2f}"
        f"   {rms(e[:, 1]):5.2f} {e[:, 1].max():5.2f}  {(e[:, 1] - e[:, 0]).max():+6.2f}   {snapped}"
        f"  {1e3 * e[:, 3].mean():6.0f}"
    )


def run(quick: bool = False) -> int:
    cases = CASES if not quick else tuple({c[0]: c for c in reversed(CASES)}.values())
    groups: dict[str, list] = {}
    calyx_auto_snapped = 0
    for scene, seed, options in cases:
        for view_name, view in simulated_target_views(scene, seed, **options).items():
            for click, truth in zip(view.marker_clicks_px, view.marker_centres_px):
                groups.setdefault("wrist markers (marker)", []).append(_snap(view, click, truth, "marker"))
            pairs = ((view.entry_click_px, view.entry_px), (view.target_click_px, view.target_px))
            if scene == "phantom1":
                for click, truth in pairs:
                    row = _snap(view, click, truth, "auto")
                    groups.setdefault(f"washers {options['washer_mm']:g} mm {view_name} (auto)", []).append(row)
                    groups.setdefault("washers all (auto)", []).append(row)
            else:
                calyx_auto_snapped += sum(_snap(view, click, truth, "auto")[2] for click, truth in pairs)
                target = _snap(view, view.target_click_px, view.target_px, "blob")
                groups.setdefault(f"calyx targets, {scene} (blob)", []).append(target)
                entry = _snap(view, view.entry_click_px, view.entry_px, "blob")
                groups.setdefault(f"calyx entries, {scene} (blob)", []).append(entry)
    print(f"pick snapping on {len(cases)} simulated targetings (errors vs the simulator's truth, px)")
    print(
        f"  {'feature (kind)':32}{'n':>4}{'refused':>9}  {'click RMS max':>12}   {'after RMS max':>12}  {'worst':>6}"
        f"   {'snapped only: click -> snap':28}  {'ms':>5}"
    )
    for name in sorted(groups, key=lambda n: (not n.startswith("washers"), n)):
        print(_line(name, groups[name]))
    print(f"  calyx entry/target clicks snapped by auto: {calyx_auto_snapped} (must be 0)")
    worst = max((float(np.max(np.array(r)[:, 1] - np.array(r)[:, 0])) for r in groups.values() if r), default=0.0)
    return 0 if worst <= 0.5 and calyx_auto_snapped == 0 else 1
