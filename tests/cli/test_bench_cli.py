"""``planner3d bench cli --quick``: every timed command runs and is printed next to its target."""

from __future__ import annotations

import re

from planner3d.bench.cli import TARGETS_S
from planner3d.cli import main


def test_bench_cli_prints_each_command_next_to_its_target(capsys) -> None:
    assert main(["bench", "cli", "--quick"]) == 0
    out = capsys.readouterr().out
    assert TARGETS_S == {"--help": 0.3, "calibrate": 1.0, "plan (cache warm)": 1.0}  # issue 18's targets
    for label, target in TARGETS_S.items():
        row = next(line for line in out.splitlines() if line.strip().startswith(label + " "))
        wall = float(re.search(r"(\d+\.\d{3}) s", row).group(1))
        verdict = re.search(rf"{target:.1f} s \((met|over)\)", row)
        assert verdict, row
        assert verdict.group(1) == ("met" if wall <= target else "over"), row  # the verdict is the figure's
    for label in ("calibrate (cache warm)", "plan (detections cold)"):
        assert re.search(rf"{re.escape(label)}\s+\d+\.\d{{3}} s .* reference$", out, re.MULTILINE), label
    assert re.search(r"plan \(cache cold\)\s+not run \(--quick\)\s+reference", out)  # a reference: left out
    assert re.search(r"^bench cli: .*load average \d+\.\d\d", out) and re.search(r"^load average after: ", out, re.M)
