"""Counts to angles: the arm file's readout section against the hardware README and thesis 7.4.4."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from planner3d.arm.readout_mapping import (
    ReadoutMapping,
    counts_to_theta,
    joint_step_deg,
    lcd_calibration,
    load_readout_mapping,
    nearest_on_grid,
    quantise_theta,
    theta_to_counts,
    within_one_count,
)
from planner3d.errors import PlannerError


def _write(tmp_path, readout, name="arm.json"):
    path = tmp_path / name
    path.write_text(json.dumps({"format": "planner3d-arm", "readout": readout}))
    return path


def _joints(offsets=(135, 135, 135, 180, 180), signs=(1, 1, 1, 1, 1), ranges=(270, 270, 270, 360, 360)):
    return [{"range_deg": r, "offset_deg": o, "sign": s} for r, o, s in zip(ranges, offsets, signs)]


def test_bundled_prototype_matches_the_hardware_readme():
    mapping = load_readout_mapping()
    assert mapping.adc_bits == 10 and mapping.full_scale == 1023
    np.testing.assert_array_equal(mapping.range_deg, [270, 270, 270, 360, 360])
    # README / thesis Section 7.4.4: 0.26 degrees per count for the arm, 0.35 for the wrist
    np.testing.assert_allclose(np.round(mapping.step_deg, 2), [0.26, 0.26, 0.26, 0.35, 0.35])
    assert set(mapping.sign) <= {1.0, -1.0}
    # every joint limit of the README is reachable within the potentiometer's travel
    limits = np.array([[-90, 90], [-45, 105], [-150, 30], [-180, 180], [-50, 50]], dtype=float)
    for joint, (low, high) in enumerate(limits):
        ends = counts_to_theta(mapping, np.array([[0] * 5, [1023] * 5]))[:, joint]
        assert ends.min() <= low and ends.max() >= high, (joint, ends)


def test_counts_to_theta_by_hand(tmp_path):
    mapping = load_readout_mapping(_write(tmp_path, {"adc_bits": 10, "joints": _joints(signs=(1, -1, 1, 1, -1))}))
    theta = counts_to_theta(mapping, [[0, 0, 1023, 511, 1023]])
    # θ = sign (count · range / 1023 − offset)
    np.testing.assert_allclose(theta, [[-135, 135, 135, 511 * 360 / 1023 - 180, -180]])


def test_twelve_bits(tmp_path):
    mapping = load_readout_mapping(_write(tmp_path, {"adc_bits": 12, "joints": _joints()}))
    assert mapping.full_scale == 4095
    np.testing.assert_allclose(mapping.step_deg, np.array([270, 270, 270, 360, 360]) / 4095)
    np.testing.assert_allclose(counts_to_theta(mapping, [4095] * 5), [135, 135, 135, 180, 180])


@given(st.lists(st.floats(-130, 130), min_size=5, max_size=5), st.sampled_from([10, 12]), st.data())
def test_theta_to_counts_is_the_nearest_count(theta, bits, data):
    signs = data.draw(st.tuples(*[st.sampled_from([1, -1])] * 5))
    mapping = ReadoutMapping(
        adc_bits=bits,
        range_deg=np.array([270.0, 270, 270, 360, 360]),
        offset_deg=np.array([135.0, 135, 135, 180, 180]),  # every θ in ±130 reachable
        sign=np.array(signs, dtype=float),
    )
    counts = theta_to_counts(mapping, theta)
    back = counts_to_theta(mapping, counts)
    assert np.all(np.abs(back - theta) <= mapping.step_deg / 2 + 1e-9)
    # and no neighbouring count is closer
    for step in (-1, 1):
        neighbour = counts_to_theta(mapping, counts + step)
        assert np.all(np.abs(neighbour - theta) >= np.abs(back - theta) - 1e-9)


def test_lcd_calibration_in_centidegrees(tmp_path):
    mapping = load_readout_mapping(
        _write(
            tmp_path, {"adc_bits": 10, "joints": _joints(offsets=(135, 12.345, -3, 180, 0), signs=(1, -1, 1, 1, -1))}
        )
    )
    assert lcd_calibration(mapping) == ((13500, 1234, -300, 18000, 0), (1, -1, 1, 1, -1))


@pytest.mark.parametrize(
    ("readout", "field", "expected"),
    [
        (None, "'readout' is missing", "adc_bits"),
        ({"adc_bits": 11, "joints": _joints()}, "'readout.adc_bits' is 11", "10 or 12"),
        ({"adc_bits": True, "joints": _joints()}, "'readout.adc_bits' is True", "10 or 12"),
        ({"adc_bits": 10, "joints": _joints()[:4]}, "'readout.joints' has 4 entries", "list of 5"),
        ({"adc_bits": 10, "joints": "five"}, "'readout.joints' has str entries", "list of 5"),
        ({"adc_bits": 10, "joints": _joints(signs=(1, 1, 0, 1, 1))}, "'readout.joints[2].sign' is 0", "1 or -1"),
        (
            {"adc_bits": 10, "joints": _joints(ranges=(270, 0, 270, 360, 360))},
            "'readout.joints[1].range_deg' is 0",
            "0 < range",
        ),
        (
            {"adc_bits": 10, "joints": _joints(offsets=(135, 135, "x", 180, 180))},
            "'readout.joints[2].offset_deg' is 'x'",
            "finite number",
        ),
        ({"adc_bits": 10, "joints": [1, 2, 3, 4, 5]}, "'readout.joints[0]' is not an object", "range_deg"),
    ],
)
def test_bad_sections_name_file_and_field(tmp_path, readout, field, expected):
    path = tmp_path / "arm.json"
    document = {"format": "planner3d-arm"}
    if readout is not None:
        document["readout"] = readout
    path.write_text(json.dumps(document))
    with pytest.raises(PlannerError) as info:
        load_readout_mapping(path)
    assert str(path) in str(info.value) and field in str(info.value) and expected in str(info.value)


def test_non_finite_offset_and_unreadable_files(tmp_path):
    path = tmp_path / "nan.json"
    path.write_text(
        '{"readout": {"adc_bits": 10, "joints": ['
        + ",".join(['{"range_deg": 270, "offset_deg": NaN, "sign": 1}'] * 5)
        + "]}}"
    )
    with pytest.raises(PlannerError, match=r"field 'offset_deg': NaN is not a number JSON allows"):
        load_readout_mapping(path)
    with pytest.raises(PlannerError, match="cannot read the arm description"):
        load_readout_mapping(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(PlannerError, match="not valid JSON"):
        load_readout_mapping(tmp_path / "bad.json")


def test_quantise_and_within_one_count():
    mapping = load_readout_mapping()
    step = 270 / 1023
    target = np.array([10.0, 20.0, -30.0, 45.0, 0.0])
    shown = quantise_theta(mapping, target)
    # on the count grid: (θ + offset) / step is a whole number, and within half a step of θ
    grid = (mapping.sign * shown + mapping.offset_deg) / mapping.step_deg
    np.testing.assert_allclose(grid, np.round(grid), atol=1e-9)
    assert np.all(np.abs(shown - target) <= mapping.step_deg / 2 + 1e-12)
    current = target + np.array([step * 0.99, -step, step * 1.01, 0.0, -0.36])
    np.testing.assert_array_equal(within_one_count(mapping, target, current), [True, True, False, True, False])


def test_nearest_on_grid_keeps_the_grid_of_a_reading():
    """Readings 0.3 deg off the multiples of the step stay on their own grid, not on k * step."""
    step = np.full(5, 0.25)
    reading = np.array([10.3, -4.7, 0.05, 90.3, -0.2])
    theta = reading + np.array([0.26, -0.6, 0.12, 0.0, 1.01])
    shown = nearest_on_grid(theta, reading, step)
    np.testing.assert_allclose((shown - reading) / step, np.round((shown - reading) / step), atol=1e-12)
    assert np.all(np.abs(shown - theta) <= step / 2 + 1e-12)
    np.testing.assert_allclose(shown, reading + np.array([0.25, -0.5, 0.0, 0.0, 1.0]))


def test_joint_step_is_the_arm_files_travel_over_the_converters_full_scale(tmp_path):
    """Thesis 7.4.4: 270/1023 and 360/1023 degrees at 10 bits for the prototype; 4095 at 12 bits."""
    np.testing.assert_allclose(joint_step_deg(10), [270 / 1023] * 3 + [360 / 1023] * 2)
    np.testing.assert_allclose(joint_step_deg(12), [270 / 4095] * 3 + [360 / 4095] * 2)
    path = _write(tmp_path, {"adc_bits": 10, "joints": _joints(ranges=(300, 300, 300, 340, 340))})
    np.testing.assert_allclose(joint_step_deg(10, path), [300 / 1023] * 3 + [340 / 1023] * 2)
    for bits in (8, 11, True, "10"):
        with pytest.raises(PlannerError, match="adc_bits must be one of 10, 12"):
            joint_step_deg(bits)
