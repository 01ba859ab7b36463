"""``planner3d bench real``: bead detection, matching and triangulation on real biplane X-rays.

The two bundled real frames (``assets/cases/real-wrist-0002`` and ``-0099``: a wrist with
implanted tantalum beads, XMALab's calibration) hold no known 3D position, but physics gives two
checks that no simulator is involved in:

- a matched bead pair lies on each other's epipolar lines: the epipolar residual (median and
  max, px) measures calibration plus detection;
- beads of one bone move rigidly between the frames: grouped into rigid bodies across the frames
  (``workflow.markers.rigid_frame_pair``), the change of every inter-bead distance within a body
  (RMS, mm) measures calibration plus detection plus triangulation in 3D.

Printed next to the thesis's own figure for its sphere detector (Section 6.1.1: "errors of up to
2 pixels were observed").
"""

from __future__ import annotations

import time

import numpy as np

from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.workflow.markers import rigid_frame_pair

FRAMES = ("real-wrist-0002", "real-wrist-0099")
#: The thesis's sphere-centre error of its Canny + minEnclosingCircle detector (Section 6.1.1), px.
THESIS_DETECTION_PX = 2.0


def run(quick: bool = False, case_path: str | None = None) -> int:
    if case_path:
        print("bench real runs on the two bundled real frames; --case is ignored")
    cases = [load_case(assets_dir() / "cases" / name) for name in FRAMES]
    start = time.perf_counter()
    pair = rigid_frame_pair(*cases)
    seconds = time.perf_counter() - start
    print(f"Real biplane X-rays ({' and '.join(FRAMES)}), {seconds:.1f} s for both frames")
    for name, result, confirmed, contradicted in zip(FRAMES, pair.results, pair.confirmed, pair.contradicted):
        found = ", ".join(f"{n} {len(d)} ({int(d.clipped.sum())} clipped bg)" for n, d in result.detections.items())
        epipolar = np.array([m.epipolar_px for m in result.matched])
        print(
            f"  {name}: beads found {found}; {len(result.matched)} matched unambiguously, "
            f"{len({(v, i) for v, i, _ in result.ambiguous})} ambiguous refused; "
            f"rigidity confirms {confirmed}, contradicts {contradicted}"
        )
        if len(epipolar):
            print(
                f"    epipolar residual of the unambiguous matches: median {np.median(epipolar):.2f} px, max {epipolar.max():.2f} px"
            )
    settled = np.array([m.epipolar_px for frame in (0, 1) for m in pair.body_matches(frame)])
    if len(settled):
        print(
            f"  epipolar residual of the beads settled by rigidity (both frames, {len(settled)}): "
            f"median {np.median(settled):.2f} px, max {settled.max():.2f} px   (thesis detector: up to {THESIS_DETECTION_PX:.0f} px)"
        )
    print(f"  rigid bodies across the frames: {len(pair.bodies)}")
    changes = []
    for k, body in enumerate(pair.bodies, 1):
        print(
            f"    body {k}: {len(body.index_a)} beads, rigid-fit RMS {body.fit_rms_mm:.3f} mm, "
            f"inter-bead distance change RMS {body.distance_rms_mm:.3f} mm"
        )
        changes.append(body.distance_rms_mm**2 * len(body.index_a) * (len(body.index_a) - 1) / 2)
    if pair.bodies:
        n = sum(len(b.index_a) * (len(b.index_a) - 1) / 2 for b in pair.bodies)
        print(f"  inter-bead distance change within bodies, all pairs: RMS {np.sqrt(sum(changes) / n):.3f} mm")
    return 0
