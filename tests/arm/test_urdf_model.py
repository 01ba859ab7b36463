"""The generated URDF: yourdfpy's FK equals the DH FK, limits match, meshes resolve, no drift."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import yourdfpy

from planner3d.arm.description import load_arm
from planner3d.arm.kinematics import forward_kinematics
from planner3d.arm.urdf_model import URDF_PATH, model_differences, model_files, write_model_files
from planner3d.cli import main
from planner3d.io.marker_files import read_wrist_markers
from planner3d.paths import repository_root

URDF_FILE = repository_root() / URDF_PATH


@pytest.fixture(scope="module")
def arm():
    return load_arm()


@pytest.fixture(scope="module")
def robot():
    return yourdfpy.URDF.load(str(URDF_FILE), build_scene_graph=True, load_meshes=True)


def test_committed_files_match_the_description():
    assert main(["urdf", "--check"]) == 0


def test_yourdfpy_fk_equals_dh_fk(arm, robot):
    rng = np.random.default_rng(11)
    lo, hi = arm.joint_limits_deg.T
    assert robot.actuated_joint_names == list(arm.joint_names)
    for theta in rng.uniform(lo, hi, size=(50, 5)):
        robot.update_cfg(np.radians(theta))
        T_urdf = robot.get_transform("wrist", "base")
        T_dh = forward_kinematics(arm, theta)
        np.testing.assert_allclose(T_urdf[:3, :3], T_dh[:3, :3], atol=1e-9)
        np.testing.assert_allclose(T_urdf[:3, 3], T_dh[:3, 3] * 1e-3, atol=1e-6)  # m
        tip = T_dh @ np.array([-arm.link("needle_length_mm"), 0, 0, 1.0])
        np.testing.assert_allclose(robot.get_transform("needle_tip", "base")[:3, 3], tip[:3] * 1e-3, atol=1e-6)


def test_urdf_limits_are_the_descriptions(arm, robot):
    for name, limits in zip(arm.joint_names, arm.joint_limits_deg):
        joint = robot.joint_map[name]
        assert joint.type == "revolute"
        np.testing.assert_allclose([joint.limit.lower, joint.limit.upper], np.radians(limits), atol=1e-11)


def test_every_mesh_resolves_from_the_urdf_folder(robot):
    # the same resolution viser's ViserUrdf uses (filename_handler_magic relative to the URDF's folder)
    names = {v.name for link in robot.robot.links for v in link.visuals}
    assert len(names) == 9
    assert set(robot.scene.graph.nodes_geometry) == names
    assert all(len(robot.scene.geometry[robot.scene.graph[n][1]].faces) > 0 for n in names)
    total = sum(p.stat().st_size for p in (repository_root() / "meshes").glob("*.stl"))
    assert total < 400_000


def test_meshes_sit_where_the_kinematics_put_them(arm, robot, hardware_dir):
    robot.update_cfg(np.zeros(5))
    T, geometry = robot.scene.graph["needle"]  # visual nodes are named after the <visual> (= mesh stem)
    needle = robot.scene.geometry[geometry]
    v = (T[:3, :3] @ needle.vertices.T).T + T[:3, 3]
    # at θ = 0 the needle hangs straight down through the gyro-centre (410, 0, 151) mm to its tip
    np.testing.assert_allclose(v[:, :2].mean(axis=0), [0.410, 0.0], atol=1e-6)
    assert v[:, 2].min() == pytest.approx(0.151 - arm.link("needle_length_mm") * 1e-3, abs=1e-6)
    # the wrist markers are embedded in the inner yoke's ring
    markers = read_wrist_markers(hardware_dir / "wrist_markers.csv").centres_mm
    r = np.linalg.norm(markers, axis=1)
    ri, sec = arm.link("yoke_inner_radius_mm"), arm.link("yoke_section_mm")
    assert np.all(np.abs(r - ri) < sec / 2)


def test_check_reports_drift_and_stale_files(tmp_path, arm):
    files = model_files(arm)
    write_model_files(tmp_path, files)
    assert model_differences(tmp_path, files) == []
    (tmp_path / "meshes" / "old_part.stl").write_bytes(b"x")
    (tmp_path / URDF_PATH).write_text((tmp_path / URDF_PATH).read_text().replace("0.298", "0.3"))
    shutil.copy(tmp_path / "meshes" / "needle.stl", tmp_path / "meshes" / "base_plate.stl")
    problems = model_differences(tmp_path, files)
    assert any("needle_arm.urdf: differs" in p for p in problems)
    assert any("base_plate.stl: mesh differs" in p for p in problems)
    assert any("old_part.stl: stale" in p for p in problems)
    assert main(["urdf", "--check", "--root", str(tmp_path)]) == 1
