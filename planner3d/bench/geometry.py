"""``planner3d bench geometry``: triangulation and one-view calibration speed, ours next to OpenCV.

Prints, in one run on the same data: triangulation of 100 000 point pairs (our DLT, our optimal
method, cv2.triangulatePoints) and the time to calibrate one 35-sphere view with each distortion
model, on the nominal 0°/20° C-arm views of the bundled calibration object. Times are the median
of several repetitions, in milliseconds. Targets: our DLT at least as fast as OpenCV's; one view
calibrated in under 50 ms.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from planner3d.geometry.calibration import calibrate_thesis_loop, calibrate_view
from planner3d.geometry.camera import project
from planner3d.geometry.carm import CArmGeometry, CArmPose, carm_projection
from planner3d.geometry.distortion import IntensifierDistortion
from planner3d.geometry.triangulation import triangulate_dlt, triangulate_optimal
from planner3d.io.marker_files import read_calibration_object
from planner3d.paths import assets_dir


def median_ms(function, repeats: int) -> float:
    """Median wall time of ``function()`` over ``repeats`` calls, ms."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def run(quick: bool = False) -> int:
    geometry = CArmGeometry()
    P1 = carm_projection(geometry, CArmPose(0.0, 0.0))
    P2 = carm_projection(geometry, CArmPose(20.0, 40.0))
    rng = np.random.default_rng(0)
    n = 10_000 if quick else 100_000
    repeats = 3 if quick else 7
    X = rng.uniform(-80, 80, (n, 3))
    x1 = project(P1, X) + rng.normal(0, 0.5, (n, 2))
    x2 = project(P2, X) + rng.normal(0, 0.5, (n, 2))
    x1t, x2t = x1.T.copy(), x2.T.copy()

    print(f"Triangulation of {n} point pairs (sigma 0.5 px), median of {repeats} runs:")
    rows = [
        ("ours, DLT (homogeneous, conditioned)", lambda: triangulate_dlt(P1, P2, x1, x2)),
        ("ours, optimal (Gauss-Newton)", lambda: triangulate_optimal(P1, P2, x1, x2)),
        ("OpenCV cv2.triangulatePoints", lambda: cv2.triangulatePoints(P1, P2, x1t, x2t)),
    ]
    for label, function in rows:
        print(f"  {label:40s} {median_ms(function, repeats):8.1f} ms")

    obj = read_calibration_object(assets_dir() / "hardware" / "calibration_object.csv")
    truth = IntensifierDistortion(
        tuple(geometry.image_centre_px + [6.0, -5.0]), 500.0, (0.045, 0.006, 0.0), (0.02, 0.01), (0.3, -0.2)
    )
    raw = truth.to_raw(project(P1, obj.centres_mm)) + rng.normal(0, 0.1, (len(obj), 2))
    centre = geometry.image_centre_px
    print(f"One-view calibration, {len(obj)} spheres, median of {repeats} runs:")
    calibrations = [
        ("thesis loop (k1, k2 around a DLT)", lambda: calibrate_thesis_loop(obj.centres_mm, raw, centre)),
        (
            "thesis_radial: loop + joint refinement",
            lambda: calibrate_view(obj.centres_mm, raw, centre, model="thesis_radial"),
        ),
        (
            "intensifier: loop + joint refinement",
            lambda: calibrate_view(obj.centres_mm, raw, centre, model="intensifier"),
        ),
    ]
    for label, function in calibrations:
        rms = function().rms_px
        print(f"  {label:40s} {median_ms(function, repeats):8.1f} ms   rms {rms:.3f} px")
    return 0
