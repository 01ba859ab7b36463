"""``planner3d bench simulate``: render time of one simulated case (four images), per image.

Prints the wall time of each stage for a phantom-1 session: drawing the session, the two
calibration images, the two target images (with the arm), and the time per image. Target: one
case (four images) in under 2 s.
"""

from __future__ import annotations

import time

from planner3d.simulate.library import GYRO_OFFSET_MM, make_scene
from planner3d.simulate.theatre import calibration_shots, draw_session, targeting


def run(quick: bool = False) -> int:
    repeats = 1 if quick else 3
    best = None
    for seed in range(repeats):
        start = time.perf_counter()
        session = draw_session(seed)
        drawn = time.perf_counter()
        calibration_shots(session)
        calibrated = time.perf_counter()
        targeting(session, make_scene("phantom1", session), 0, GYRO_OFFSET_MM["phantom1"])
        done = time.perf_counter()
        times = (drawn - start, calibrated - drawn, done - calibrated, done - start)
        best = times if best is None or times[3] < best[3] else best
    session_s, calibration_s, target_s, total_s = best
    print(f"simulated case (phantom 1, 4 images), best of {repeats}:")
    print(f"  session            {1e3 * session_s:8.1f} ms")
    print(f"  calibration images {1e3 * calibration_s:8.1f} ms  ({1e3 * calibration_s / 2:.1f} ms per image)")
    print(f"  target images      {1e3 * target_s:8.1f} ms  ({1e3 * target_s / 2:.1f} ms per image, incl. arm pose search)")
    print(f"  whole case         {1e3 * total_s:8.1f} ms  ({1e3 * total_s / 4:.1f} ms per image; target < 2000 ms)")
    return 0
