"""``planner3d view``: the printed URL carries the real port; loopback detection for the network warning."""

from __future__ import annotations

import socket

import pytest

from planner3d.cli import main
from planner3d.viewer.default_case import default_case_folder
from planner3d.viewer.hosts import is_loopback


def test_loopback_addresses():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1") and is_loopback("127.3.0.1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.20") and not is_loopback("theatre-pc")


def test_default_case_is_a_bundled_case_with_expert_picks(case_folder):
    assert default_case_folder() == case_folder


def test_view_prints_the_port_it_really_got_when_the_requested_one_is_taken(case_folder, capsys, tmp_path):
    with socket.socket() as blocker:
        blocker.bind(("127.0.0.1", 0))
        blocker.listen()
        taken = blocker.getsockname()[1]
        assert (
            main(
                [
                    "view",
                    str(case_folder),
                    "--port",
                    str(taken),
                    "--simulate-arm",
                    "--history",
                    str(tmp_path / "r.sqlite"),
                    "--duration",
                    "0.5",
                ]
            )
            == 0
        )
    err = capsys.readouterr().err
    line = next(line for line in err.splitlines() if line.startswith("planner3d view:"))
    port = int(line.rsplit(":", 1)[1])
    assert port != taken and line.endswith(f"http://127.0.0.1:{port}")
    assert "WARNING" not in err


def test_view_refuses_a_bad_port(capsys):
    assert main(["view", "--port", "70000"]) == 2
    assert "--port must be between 1 and 65535" in capsys.readouterr().err


@pytest.mark.parametrize("missing", ["no-such-case"])
def test_view_of_a_missing_case_gives_a_reason(tmp_path, missing, capsys):
    assert main(["view", str(tmp_path / missing)]) == 2
    assert "case folder not found" in capsys.readouterr().err
