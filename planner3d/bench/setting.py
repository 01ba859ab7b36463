"""``planner3d bench setting``: the read-out-aware arm setting against plain rounding, same cases.

For every bundled phantom-1 case with recorded picks and ground truth, one plan per read-out
(10-bit: the case's own imaging readings; 12-bit: the true imaging angles read on the 12-bit
grid), then the simulated surgeon sets the arm by its LCD many times (``bench.surgeon.set_arm``:
the true angle anywhere within the count shown) to (a) the planner's read-out-aware readings
(``arm.readout_setting``) and (b) each IK angle rounded alone. The set needle line is taken from
the ground truth (true base pose, forward kinematics of the set angles) and its miss measured at
the true target and entry. Printed: median / p95 over all cases and settings, and the planner's
own predicted quantisation miss at the counts' centres.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from planner3d.arm.description import load_arm
from planner3d.arm.readout_mapping import joint_step_deg, nearest_on_grid
from planner3d.bench.accuracy import case_truth, zero_for_bits
from planner3d.bench.surgeon import set_arm
from planner3d.io.case import load_case
from planner3d.paths import assets_dir
from planner3d.targeting.miss import miss_distance, set_needle_line
from planner3d.workflow.calibrate import calibrate_case
from planner3d.workflow.case_plan import plan_case

#: Settings drawn per plan (where in each count the surgeon's hand stops).
DRAWS = 200
QUICK_DRAWS = 20
QUICK_CASES = 2
#: Issue targets for the whole chain (``bench accuracy``), printed for orientation.
TARGETS = {10: "median <= 0.6, p95 <= 1.2", 12: "median <= 0.3, p95 <= 0.6"}


def phantom_cases() -> list:
    """The bundled phantom-1 cases with picks and the truth the scoring needs."""
    out = []
    for folder in sorted((assets_dir() / "cases").iterdir()):
        if not (folder / "case.json").is_file():
            continue
        case = load_case(folder)
        truth = case.ground_truth
        if (
            case.selections
            and truth is not None
            and truth.T_world_base is not None
            and (truth.scene or {}).get("kind") == "phantom1"
        ):
            out.append(case)
    return out


def run(quick: bool = False) -> int:
    start = time.perf_counter()
    arm = load_arm()
    cases = phantom_cases()[: QUICK_CASES if quick else None]
    draws = QUICK_DRAWS if quick else DRAWS
    rng = np.random.default_rng(20261215)
    misses: dict[tuple[int, str], list[float]] = {}
    predicted: dict[tuple[int, str], list[float]] = {}
    calibrations: dict[str, object] = {}
    for case in cases:
        truth = case_truth(case)
        owner = case.calibration_from or case.name
        if owner not in calibrations:
            calibrations[owner] = calibrate_case(case)
        calibration = calibrations[owner]
        points = np.array([truth.target_mm, truth.entry_mm])
        for bits in (10, 12):
            step = np.asarray(joint_step_deg(bits))
            zero = zero_for_bits(truth.readout_zero_deg, bits)
            reading = (
                np.asarray(case.joint_angles_deg)
                if bits == 10
                else nearest_on_grid(truth.theta_imaging_deg, zero, step)
            )
            at_bits = replace(case, joint_step_deg=tuple(float(s) for s in step))
            plan = plan_case(at_bits, calibration, joint_angles_deg=reading, snap=False)
            for name, setting in (("read-out-aware", plan.setting), ("rounded alone", plan.rounding)):
                predicted.setdefault((bits, name), []).append(setting.target_miss_mm)
                for _ in range(draws):
                    theta = set_arm(setting.theta_deg, zero, step, rng)
                    target, entry = miss_distance(set_needle_line(arm, truth.T_world_base, theta), points)
                    misses.setdefault((bits, name), []).append(float(target))
                    misses.setdefault((bits, name + " entry"), []).append(float(entry))
    print(
        "Arm set by its LCD: read-out-aware readings vs each angle rounded alone "
        f"({len(cases)} bundled phantom-1 cases, "
        f"{draws} settings each, snap off)"
    )
    print(
        f"  {'read-out':9s} {'setting':16s} {'target median':>13s} {'p95':>6s} {'entry median':>13s}"
        "   predicted at count centres (median)   target (whole chain)"
    )
    for bits in (10, 12):
        for name in ("rounded alone", "read-out-aware"):
            m, e = np.asarray(misses[(bits, name)]), np.asarray(misses[(bits, name + " entry")])
            print(
                f"  {bits:2d}-bit    {name:16s} {np.median(m):13.3f} {np.percentile(m, 95):6.3f} {np.median(e):13.3f}"
                f"   {np.median(predicted[(bits, name)]):8.3f}                              {TARGETS[bits]}"
            )
    print(f"({time.perf_counter() - start:.0f} s wall)")
    return 0
