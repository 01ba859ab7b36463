"""``planner3d bench accuracy --quick``: runs end to end and prints the thesis's tables with finite figures."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from planner3d.arm.readout_mapping import joint_step_deg, nearest_on_grid
from planner3d.bench.accuracy import BUDGET, THESIS_TABLES, zero_for_bits
from planner3d.bench.surgeon import set_arm

NUMBER = r"[-+]?\d+\.\d+"


@pytest.fixture(scope="module")
def printed() -> str:
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "planner3d", "bench", "accuracy", "--quick"], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_tables_7_1_to_7_5_are_printed_next_to_the_thesis(printed):
    for key in THESIS_TABLES:
        assert f"Table {key}:" in printed
    table = printed.split("Table 7.1:")[1].split("Table 7.2:")[0]
    rows = [
        line for line in table.splitlines() if "back-projection" in line or "ground truth" in line or "combined" in line
    ]
    assert len(rows) == 6
    for row, thesis in zip(rows, THESIS_TABLES["7.1"]):
        pairs = re.findall(rf"({NUMBER}) \|\s*({NUMBER})", row)
        assert len(pairs) == 4
        ours = [float(a) for a, _ in pairs]
        assert all(math.isfinite(v) and v >= 0 for v in ours)
        assert ours[0] <= ours[1] <= ours[2]  # min <= mean <= max
        assert [float(b) for _, b in pairs] == list(thesis)
    insertions = [line for line in table.splitlines() if "rep1-run1" in line]
    # ours is a success where the thesis's insertion was (the truth: the line through both washers)
    assert len(insertions) == 3 and all(re.search(r" success +\d.* successful$", s.rstrip()) for s in insertions)


def test_batch_and_budget_figures_are_finite(printed):
    batch = printed.split("Target miss over")[1].split("Error budget")[0]
    lines = [line for line in batch.splitlines() if re.match(r"\s+1[02]-bit", line)]
    assert len(lines) == 8  # 10 and 12 bit, snap off / on, default and rigid registration
    for line in lines:
        median, p95, largest = (float(v) for v in re.findall(NUMBER, line.replace("(rigid)", ""))[:3])
        # against the simulator's truth: the 10-bit read-out alone spreads the miss to ~1.6 mm (p95,
        # arm.readout_spread), perfect picks leave < 1.5 mm (tests/rehearsal); beyond 3 mm, a fault
        assert 0 <= median <= p95 <= largest < 3.0
    budget = printed.split("Error budget")[1]
    for title, key in BUDGET:
        row = next(line for line in budget.splitlines() if line.strip().startswith(title.strip()))
        if key in (
            "reposition",
            "all_off",
            "readout_floor",
        ):  # needs a second rendering of the targeting: left out by --quick
            assert "not run (--quick)" in row
            continue
        values = [float(v) for v in re.findall(NUMBER, row.split(title.strip())[1])]
        assert len(values) == 6 and all(math.isfinite(v) for v in values)
    assert "Verification before insertion: not run (--quick)" in printed


def test_the_surgeon_sets_within_one_count_of_the_lcd_reading():
    rng = np.random.default_rng(1)
    step = np.asarray(joint_step_deg(10))
    zero = zero_for_bits(np.array([0.1, 0.05, 0.2, 0.3, 0.01]), 10)
    wanted = np.array([12.34, 40.0, -71.9, 3.3, -10.0])
    for _ in range(200):
        theta = set_arm(wanted, zero, step, rng)
        shown = nearest_on_grid(theta, zero, step)
        np.testing.assert_allclose(
            shown, nearest_on_grid(wanted, zero, step), atol=1e-9
        )  # the LCD shows the closest reading
        assert np.all(np.abs(theta - shown) <= step / 2 + 1e-12)
    np.testing.assert_array_equal(set_arm(wanted, zero, step, rng, quantised=False), wanted)
