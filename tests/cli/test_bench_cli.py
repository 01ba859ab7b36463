"""``planner3d bench cli --quick``: every timed command runs and is printed next to its target."""

from __future__ import annotations

import re

from planner3d.cli import main


def test_bench_cli_prints_each_command_next_to_its_target(capsys) -> None:
    assert main(["bench", "cli", "--quick"]) == 0
    out = capsys.readouterr().out
    for label, target in (("--help", "0.3 s"), ("calibrate", "0.8 s"), ("plan (cache warm)", "0.5 s")):
        row = next(line for line in out.splitlines() if line.strip().startswith(label))
        wall = float(re.search(r"(\d+\.\d{3}) s", row).group(1))  # the median, the row's first figure
        verdict = "met" if wall <= float(target.split()[0]) else "over"
        assert f"{target} ({verdict})" in row, row  # the verdict says how the figure compares with the target
    assert re.search(
        r"plan \(cache cold\)\s+not run \(--quick\)\s+reference", out
    )  # a reference, not a target: left out
