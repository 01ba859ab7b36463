"""``planner3d bench workspace``: the arm's reach against specification 8.iii and its read-out error.

Prints the reachable share of the 300 mm half-sphere (thesis B.1.2; placement documented in
``planner3d.arm.workspace``) and writes the picture to a temporary folder; then the effect of the
joint read-out step, 10-bit versus 12-bit (thesis 7.4.4, B.1.1), at a few poses, next to the
thesis's one-joint estimate ∂s = l·∂θ.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from planner3d.arm.description import ArmDescription, load_arm
from planner3d.arm.error_propagation import readout_error
from planner3d.arm.inverse_kinematics import inverse_kinematics
from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.arm.workspace import DOME_CENTRE_MM, DOME_RADIUS_MM, dome_coverage, workspace_picture

TIP_DEPTH_MM = 100.0  # a point on the needle this far past the gyro-centre (gyro offset + insertion depth)


def run(quick: bool) -> int:
    arm = load_arm()
    spacing = 15.0 if quick else 5.0
    start = time.perf_counter()
    coverage = dome_coverage(arm, spacing_mm=spacing)
    seconds = time.perf_counter() - start
    print(
        f"workspace: {DOME_RADIUS_MM:.0f} mm half-sphere centred at {DOME_CENTRE_MM} mm (bed surface, base frame), "
        f"{coverage.samples} grid points at {spacing:g} mm ({seconds:.1f} s)"
    )
    print(
        f"  reachable gyro-centre:  {100 * coverage.fraction:5.1f} % of the half-sphere "
        f"(thesis B.1.2: 'only covers one half', judged by eye)"
    )
    print(f"  near half (x <= {DOME_CENTRE_MM[0]:.0f}): {100 * coverage.near_half_fraction:5.1f} %")
    print(f"  with the needle vertical: {100 * coverage.vertical_needle_fraction:5.1f} %")
    out = Path(tempfile.mkdtemp(prefix="planner3d-workspace-")) / "workspace.png"
    cv2.imwrite(str(out), workspace_picture(arm, coverage=coverage))
    print(f"  picture: {out}")
    _print_readout_errors(arm)
    return 0


def _print_readout_errors(arm: ArmDescription) -> None:
    mapping = load_readout_mapping(arm.source)  # the potentiometers' ranges (the arm file's readout section)
    poses = {"arm stretched out (theta = 0)": np.zeros(5)}
    for target, tilt_deg in (((350.0, 0.0, 250.0), 0.0), ((300.0, 0.0, 150.0), 45.0), ((250.0, 100.0, 150.0), 45.0)):
        # needle tilted from vertical towards the base: a vertical needle is out of theta5's range at
        # most points of the dome (link 3 hangs steeply down in the elbow-up solution)
        direction = [-np.sin(np.radians(tilt_deg)), 0.0, -np.cos(np.radians(tilt_deg))]
        solution = inverse_kinematics(arm, np.array(target), direction)
        label = f"gyro {tuple(int(v) for v in target)}, needle {tilt_deg:g} deg off down"
        if solution.reachable:
            poses[label] = solution.theta_deg
        else:
            print(f"  (skipped {label}: {'; '.join(solution.reasons)})")
    print(
        f"read-out error (first order; uniform quantisation, RMS with sigma = step/sqrt(12); "
        f"'tip' = {TIP_DEPTH_MM:g} mm along the needle):"
    )
    print(
        f"  {'pose':44s} {'bits':>4s} {'gyro worst':>10s} {'gyro RMS':>9s} {'dir worst':>9s} {'dir RMS':>8s} "
        f"{'tip worst':>9s} {'tip RMS':>8s}"
    )
    for name, theta in poses.items():
        for bits in (10, 12):
            steps = dataclasses.replace(mapping, adc_bits=bits).step_deg
            gyro = readout_error(arm, theta, steps)
            tip = readout_error(arm, theta, steps, depth_mm=TIP_DEPTH_MM)
            print(
                f"  {name:44s} {bits:4d} {gyro.worst_position_mm:8.3f}mm {gyro.rms_position_mm:7.3f}mm "
                f"{gyro.worst_direction_deg:8.3f}d {gyro.rms_direction_deg:7.3f}d "
                f"{tip.worst_position_mm:7.3f}mm {tip.rms_position_mm:6.3f}mm"
            )
    steps10 = dataclasses.replace(mapping, adc_bits=10).step_deg
    stretched = readout_error(arm, np.zeros(5), steps10)
    print(
        f"  thesis B.1.1 (one joint, one full step of {steps10[2]:.2f} deg): joint 3 ds = l3 dtheta = "
        f"{arm.d_mm[3] * np.radians(steps10[2]):.3f} mm; ours, theta = 0, one full step of joint 3 alone: "
        f"{2 * stretched.per_joint_position_mm[2]:.3f} mm, "
        f"of joint 2 alone: {2 * stretched.per_joint_position_mm[1]:.3f} mm"
    )
