"""``planner3d bench readout --quick`` runs and prints its figures for both transports."""

from __future__ import annotations

import re

from planner3d.cli import main


def test_bench_readout_quick(capsys):
    assert main(["bench", "readout", "--quick"]) == 0
    out = capsys.readouterr().out
    rates = [float(v) for v in re.findall(r"([\d.]+) samples/s", out)]
    assert len(rates) == 2 and all(rate > 0 for rate in rates), out  # figures, not a timing target
    assert "reconnect (tcp)" in out and "live again" in out
