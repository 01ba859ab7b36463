"""Options are checked at the edge with their name (issue 20.4): no masked crash, no 250 GB allocation."""

from __future__ import annotations

import pytest

from planner3d.cli import main


@pytest.mark.parametrize(
    "option",
    [
        ("--diameter-px", "inf"),
        ("--diameter-px", "1e6"),
        ("--diameter-px", "nan"),
        ("--diameter-mm", "1e308"),
        ("--diameter-mm", "-1"),
        ("--epipolar-gate-px", "inf"),
        ("--rigid-tolerance-mm", "inf"),
        ("--rigid-tolerance-mm", "-1"),
        ("--rigid-tolerance-mm", "nan"),
    ],
)
def test_markers_refuses_an_absurd_option_by_its_name(option, capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["markers", "real-wrist-0002", f"{option[0]}={option[1]}"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and f"argument {option[0]}" in err and "Traceback" not in err


def test_markers_takes_a_sane_size(capsys) -> None:
    assert main(["markers", "real-wrist-0002", "--diameter-px", "12", "--json"]) == 0
    assert '"matched"' in capsys.readouterr().out
