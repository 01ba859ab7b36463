"""The arm description file: the bundled prototype and specific messages for bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from planner3d.arm.description import load_arm, prototype_arm_path
from planner3d.errors import PlannerError


def test_prototype_matches_hardware_readme(hardware_dir):
    # The README's DH table (thesis Table B.4) and limits, parsed from the README text itself.
    text = (hardware_dir / "README.md").read_text()
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    table = [[c.strip().replace("−", "-") for c in r.strip("|").split("|")] for r in rows]
    arm = load_arm()
    np.testing.assert_array_equal(arm.d_mm, [float(r[1]) for r in table])
    np.testing.assert_array_equal(arm.a_mm, [float(r[2]) for r in table])
    np.testing.assert_array_equal(arm.alpha_deg, [float(r[3]) for r in table])
    assert table[2][4].startswith("90 +") and arm.theta_offset_deg[2] == 90.0
    assert "θ1 ∈ [−90, 90], θ2 ∈ [−45, 105], θ3 ∈ [−150, 30], θ4 ∈ [−180, 180], θ5 ∈ [−50, 50]" in text
    np.testing.assert_array_equal(arm.joint_limits_deg, [[-90, 90], [-45, 105], [-150, 30], [-180, 180], [-50, 50]])
    assert arm.link("tube_width_mm") == 30.0 and arm.link("tube_wall_mm") == 3.0


def _write(tmp_path, mutate):
    data = json.loads(prototype_arm_path().read_text())
    mutate(data)
    path = tmp_path / "arm.json"
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda d: d.update(format="urdf"), r"field 'format' must be 'planner3d-arm'"),
        (lambda d: d.update(version=2), r"field 'version' must be 1"),
        (lambda d: d["dh"].pop(), r"field 'dh' must be a list of 5 rows.*got 4 rows"),
        (lambda d: d["dh"][3].update(d_mm="112"), r"field 'dh\[3\]\.d_mm' must be a finite number"),
        (lambda d: d["dh"][1].pop("a_mm"), r"field 'dh\[1\]\.a_mm' must be a finite number, got None"),
        (lambda d: d["joint_limits_deg"].__setitem__(4, [50, -50]), r"joint_limits_deg\[4\]' must have lower <= upper"),
        (lambda d: d["links"].update(tube_width_mm=-1), r"field 'links\.tube_width_mm' must be > 0 mm"),
    ],
)
def test_bad_file_names_file_and_field(tmp_path, mutate, match):
    path = _write(tmp_path, mutate)
    with pytest.raises(PlannerError, match=match) as info:
        load_arm(path)
    assert str(path) in str(info.value)


def test_missing_file_and_bad_json(tmp_path):
    with pytest.raises(PlannerError, match="cannot read arm description"):
        load_arm(tmp_path / "nope.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(PlannerError, match="not valid JSON"):
        load_arm(bad)


def test_missing_link_size_is_named():
    with pytest.raises(PlannerError, match=r"links\.no_such_mm"):
        load_arm().link("no_such_mm")
