"""``planner3d markers``'s command-line defaults are the pipeline's (kept apart so --help needs no numpy)."""

from planner3d.cli import markers as cli_markers
from planner3d.workflow import markers


def test_the_command_line_defaults_are_the_pipelines():
    assert cli_markers.DEFAULT_DIAMETER_MM == markers.DEFAULT_DIAMETER_MM
    assert cli_markers.DEFAULT_EPIPOLAR_GATE_PX == markers.DEFAULT_EPIPOLAR_GATE_PX


def test_the_rigid_tolerance_default_is_the_tracking_ones():
    from planner3d.targeting.rigid_bodies import DEFAULT_TOLERANCE_MM

    assert cli_markers.DEFAULT_RIGID_TOLERANCE_MM == DEFAULT_TOLERANCE_MM
