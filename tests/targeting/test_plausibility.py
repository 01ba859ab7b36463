"""The arm's plausibility checks (issue 11 item 3) against hand-built poses and the hardware README."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.geometry.markers import MARKER_IDS, wrist_marker_centres
from planner3d.geometry.transforms import transform_points
from planner3d.io.marker_files import read_wrist_markers
from planner3d.paths import assets_dir
from planner3d.targeting.plausibility import (
    base_pose_problems,
    describe_relabelling,
    imaging_readout_problems,
    labellings,
    resolve_labelling,
    unread_angle_problems,
)

ARM = load_arm()
#: The README's read-out: 270 deg potentiometers on joints 1-3, 360 deg on 4-5 (independent of the arm file).
RANGES = np.array([270.0, 270.0, 270.0, 360.0, 360.0])
THETA = np.array([47.8, 13.9, -35.9, -10.2, 46.3])


def pose(tilt_deg: float = 0.0, yaw_deg: float = 20.0, origin=(-275.0, -290.0, -170.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zx", [yaw_deg, tilt_deg], degrees=True).as_matrix()
    T[:3, 3] = origin
    return T


@pytest.mark.parametrize("bits", [10, 12])
def test_steps_of_the_readme_readout_pass(bits):
    assert imaging_readout_problems(THETA, RANGES / (2**bits - 1), ARM, RANGES) == []


@pytest.mark.parametrize("step", [5.0, 1e300, 0.1, float("nan"), -0.264])
def test_a_step_that_is_not_one_count_is_refused(step):
    steps = RANGES / 1023
    steps[2] = step
    problems = imaging_readout_problems(THETA, steps, ARM, RANGES)
    assert (
        len(problems) == 1
        and "joint_step_deg [2]" in problems[0]
        and "does not match the arm's read-out" in problems[0]
    )


def test_mixed_converters_are_refused():
    steps = np.concatenate([RANGES[:3] / 1023, RANGES[3:] / 4095])
    assert imaging_readout_problems(THETA, steps, ARM, RANGES) == [
        "field 'joint_step_deg': it mixes 10-bit and 12-bit steps: one converter reads every joint"
    ]


def test_an_angle_outside_its_joint_is_refused_and_named():
    theta = THETA.copy()
    theta[1] = 720.0
    problems = imaging_readout_problems(theta, RANGES / 1023, ARM, RANGES)
    assert problems == [
        "field 'joint_angles_deg[1]': θ2 = 720° is outside the joint's range [-45, 105]°: "
        "it cannot have been read off this arm"
    ]


def test_an_angle_within_one_count_of_its_limit_passes():
    theta = THETA.copy()
    theta[4] = 50.0 + 0.3  # README: θ5 in [-50, 50]; one 10-bit count is 0.35 deg
    assert imaging_readout_problems(theta, RANGES / 1023, ARM, RANGES) == []
    theta[4] = 50.5
    assert len(imaging_readout_problems(theta, RANGES / 1023, ARM, RANGES)) == 1


def test_without_a_readout_section_only_absurd_steps_are_refused():
    assert imaging_readout_problems(THETA, RANGES / 1023, ARM, None) == []
    assert "field 'joint_step_deg[0]': 5°" in imaging_readout_problems(THETA, np.full(5, 5.0), ARM, None)[0]


def test_all_zero_angles_look_unread():
    assert unread_angle_problems(np.zeros(5))[0].startswith("the joint angles look unread: all zero")
    assert unread_angle_problems([0, 0, 0, 0, 0.26]) == []


def test_an_upright_base_below_the_target_passes():
    assert base_pose_problems(pose(), [0.0, 0.0, -85.0], ARM) == []
    assert base_pose_problems(pose(tilt_deg=10.0), [0.0, 0.0, -85.0], ARM) == []


@pytest.mark.parametrize("tilt, word", [(30.0, "tilted"), (168.0, "upside down")])
def test_a_base_not_upright_is_flagged(tilt, word):
    problems = base_pose_problems(pose(tilt_deg=tilt), [0.0, 0.0, -85.0], ARM)
    assert any(f"the registered arm base is {word}: its z axis is {tilt:.0f}°" in p for p in problems)


def test_a_base_above_the_target_or_out_of_reach_is_flagged():
    assert any(
        "below the arm's base plate" in p
        for p in base_pose_problems(pose(origin=(-275, -290, 0.0)), [0, 0, -85.0], ARM)
    )
    far = base_pose_problems(pose(origin=(-900.0, -290.0, -170.0)), [0, 0, -85.0], ARM)
    assert any("beyond its reach" in p for p in far)


@pytest.fixture(scope="module")
def markers_world():
    """The marker file's markers where an upright base at ``pose()`` and ``THETA`` put them."""
    model = wrist_marker_centres(read_wrist_markers(assets_dir() / "hardware" / "wrist_markers.csv"))
    return model, transform_points(pose() @ forward_kinematics(ARM, THETA), model)


def test_the_marker_layout_is_nearly_symmetric_under_m1_m2(markers_world):
    """The reason relabelling is needed: the M1/M2 swap fits the file almost as well as the truth."""
    model, world = markers_world
    fits = {f.order: f for f in labellings(model, world, forward_kinematics(ARM, THETA))}
    assert fits[(0, 1, 2, 3)].rms_mm < 1e-6 and fits[(0, 1, 2, 3)].tilt_deg < 1e-6
    assert (1, 0, 2, 3) in fits and fits[(1, 0, 2, 3)].rms_mm < 0.5 and fits[(1, 0, 2, 3)].tilt_deg > 90


def test_picks_as_labelled_are_kept(markers_world):
    model, world = markers_world
    assert resolve_labelling(model, world, THETA, ARM, MARKER_IDS) == ((0, 1, 2, 3), [], [])


@pytest.mark.parametrize(
    "order, words", [((1, 0, 2, 3), "M1 and M2 look swapped"), ((0, 1, 3, 2), "M3 and M4 look swapped")]
)
def test_swapped_labels_are_relabelled_and_named(markers_world, order, words):
    model, world = markers_world
    picked = world[list(order)]  # the pick labelled M1 sits on M2, and so on
    chosen, notes, problems = resolve_labelling(model, picked, THETA, ARM, MARKER_IDS)
    np.testing.assert_allclose(picked[list(chosen)], world)
    assert problems == [] and notes[0].startswith(f"{words}: relabelled")


def test_unread_angles_are_not_relabelled(markers_world):
    model, world = markers_world
    assert resolve_labelling(model, world[[1, 0, 2, 3]], np.zeros(5), ARM, MARKER_IDS)[0] == (0, 1, 2, 3)


def test_a_relabelling_is_described_in_words():
    assert describe_relabelling((1, 0, 2, 3), MARKER_IDS) == "M1 and M2 look swapped"
    assert describe_relabelling((1, 2, 0, 3), MARKER_IDS).startswith("the marker labels look permuted")


def test_two_labellings_that_both_fit_an_upright_base_are_flagged(markers_world):
    """With the M3-M4 line vertical, the layout's near-symmetry (180 deg about that line, i.e.
    M1 <-> M2) turns the base about a vertical axis: both labellings put it upright."""
    import scipy.optimize

    model, _ = markers_world
    l1 = (model[3] - model[2]) / np.linalg.norm(model[3] - model[2])

    def off_vertical(joints):
        theta = np.concatenate([THETA[:1], joints])
        return np.linalg.norm(np.cross(forward_kinematics(ARM, theta)[:3, :3] @ l1, [0, 0, 1]))

    fit = scipy.optimize.minimize(off_vertical, THETA[1:], bounds=ARM.joint_limits_deg[1:], method="L-BFGS-B")
    theta = np.concatenate([THETA[:1], fit.x])
    assert off_vertical(fit.x) < 1e-3
    world = transform_points(pose() @ forward_kinematics(ARM, theta), model)
    chosen, notes, problems = resolve_labelling(model, world[[1, 0, 2, 3]], theta, ARM, MARKER_IDS)
    assert chosen == (0, 1, 2, 3) and notes == []  # the picks' labelling is kept, and the doubt said
    assert (
        problems
        and problems[0].startswith("two marker labellings fit the marker file and an upright base")
        and "M1 and M2 look swapped" in problems[0]
    )


@pytest.mark.parametrize("theta2", [720.0, -720.0])
def test_a_recorded_angle_off_the_arm_is_refused_naming_the_case_file_and_field(tmp_path, theta2) -> None:
    """θ2 = 720° named its field but not the file it came from (issue 20.5)."""
    import json
    import shutil
    from types import SimpleNamespace

    from planner3d.errors import PlannerError
    from planner3d.io.case import load_case
    from planner3d.paths import assets_dir
    from planner3d.workflow.case_plan import targeting_input

    folder = tmp_path / "case"
    shutil.copytree(assets_dir() / "cases" / "rep1-run1", folder)
    data = json.loads((folder / "case.json").read_text())
    data["joint_angles_deg"][1] = theta2
    (folder / "case.json").write_text(json.dumps(data))
    case = load_case(folder, check_images=False)
    calibration = SimpleNamespace(views={v.name: None for v in case.views})  # refused before any camera is used
    with pytest.raises(PlannerError) as refused:
        targeting_input(case, calibration)
    assert str(refused.value).startswith(f"{folder / 'case.json'}: field 'joint_angles_deg[1]': θ2 = {theta2:g}°")
