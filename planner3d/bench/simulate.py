"""``planner3d bench simulate``: render time of one simulated case (four images), per image.

Prints, for a phantom-1 session, the wall and CPU time of each stage: drawing the session, the two
calibration images, the two target images (with the arm and its pose search), the whole case and
the time per image, with the machine's load average (on a shared machine the wall time grows with
it; the CPU time is the figure to compare). Target: one case (four images) in under 2 s.
"""

from __future__ import annotations

import os
import time

from planner3d.simulate.library import GYRO_OFFSET_MM, make_scene
from planner3d.simulate.theatre import calibration_shots, draw_session, targeting


def _clock() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def run(quick: bool = False) -> int:
    repeats = 1 if quick else 3
    best = None
    for seed in range(repeats):
        t0 = _clock()
        session = draw_session(seed)
        t1 = _clock()
        calibration_shots(session)
        t2 = _clock()
        targeting(session, make_scene("phantom1", session), 0, GYRO_OFFSET_MM["phantom1"])
        t3 = _clock()
        stages = [(b[0] - a[0], b[1] - a[1]) for a, b in ((t0, t1), (t1, t2), (t2, t3), (t0, t3))]
        best = stages if best is None or stages[3][0] < best[3][0] else best
    (s_w, s_c), (c_w, c_c), (t_w, t_c), (a_w, a_c) = best
    print(
        f"simulated case (phantom 1, 4 images), best of {repeats}; "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    print(f"{'':22}{'wall ms':>10}{'CPU ms':>10}")
    print(f"  session             {1e3 * s_w:10.1f}{1e3 * s_c:10.1f}")
    print(
        f"  calibration images  {1e3 * c_w:10.1f}{1e3 * c_c:10.1f}   "
        f"per image {1e3 * c_w / 2:.0f} / {1e3 * c_c / 2:.0f}"
    )
    print(
        f"  target images       {1e3 * t_w:10.1f}{1e3 * t_c:10.1f}   "
        f"per image {1e3 * t_w / 2:.0f} / {1e3 * t_c / 2:.0f} (incl. arm pose search)"
    )
    print(
        f"  whole case          {1e3 * a_w:10.1f}{1e3 * a_c:10.1f}   "
        f"per image {1e3 * a_w / 4:.0f} / {1e3 * a_c / 4:.0f}; target < 2000 ms"
    )
    return 0
