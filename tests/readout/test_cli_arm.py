"""``planner3d arm``: the monitor against the simulated arm, a missing port, bad options."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np

from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.cli import main
from planner3d.readout.reader import JointReader


def test_simulated_arm_monitor_json(capsys):
    theta = [12.5, -30.0, 7.25, 100.0, -20.0]
    assert main(["arm", "--simulate", "--theta", *map(str, theta), "--duration", "0.5", "--json"]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["status"] == "live" and result["live"] is True
    step = load_readout_mapping().step_deg
    assert np.all(np.abs(np.array(result["theta_deg"]) - theta) <= step / 2 + 1e-9)
    assert result["identity"]["adc_bits"] == 10
    assert result["counters"]["bad_lines"] == 0 and result["counters"]["samples"] >= 10  # 50 Hz for 0.5 s
    assert "LIVE" in captured.err and "θ1" in captured.err


def test_sweeping_simulation_moves(capsys):
    assert main(["arm", "--simulate", "--duration", "0.4", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["live"] and max(abs(v) for v in result["theta_deg"]) <= 10.0 + 0.2


def test_missing_port_exits_1_with_the_reason(capsys):
    assert main(["arm", "--port", "/dev/planner3d-no-such-port", "--duration", "0.3", "--json"]) == 1
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["status"] == "disconnected" and result["theta_deg"] is None
    assert "/dev/planner3d-no-such-port" in captured.err and "DISCONNECTED" in captured.err


def test_bad_options_are_refused(capsys, tmp_path):
    assert main(["arm", "--port", "loop://", "--theta", "1", "2", "3", "4", "5", "--duration", "0.1"]) == 2
    assert "--theta and --serve only apply with --simulate" in capsys.readouterr().err
    assert main(["arm", "--simulate", "--duration", "-1"]) == 2
    assert "--duration must be a positive number" in capsys.readouterr().err
    bad = tmp_path / "arm.json"
    bad.write_text('{"readout": {"adc_bits": 14, "joints": []}}')
    assert main(["arm", "--simulate", "--arm", str(bad), "--duration", "0.1"]) == 2
    assert "readout.adc_bits" in capsys.readouterr().err


def test_serve_only_gives_a_url_another_program_reads():
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "planner3d",
            "arm",
            "--simulate",
            "--serve",
            "--theta",
            "5",
            "6",
            "7",
            "8",
            "9",
            "--duration",
            "20",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        url = process.stdout.readline().strip()
        assert url.startswith("socket://127.0.0.1:"), process.stderr.read()
        with JointReader(url) as reader:
            reading = reader.wait_for(lambda r: r.is_live, 5.0)
        assert reading.is_live, reading.message
        step = load_readout_mapping().step_deg
        assert np.all(np.abs(reading.theta_deg - [5, 6, 7, 8, 9]) <= step / 2 + 1e-9)
    finally:
        process.terminate()
        process.wait(timeout=5)
        process.stdout.close()
        process.stderr.close()
