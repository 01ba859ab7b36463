"""Counts to joint angles: the per-arm read-out calibration, the ``readout`` section of the arm file.

The section (hardware README "Joint read-out", thesis Section 7.4.4 and Appendix C)::

    "readout": {
      "adc_bits": 10,
      "joints": [{"range_deg": 270.0, "offset_deg": 135.0, "sign": 1}, ... five entries]
    }

- ``adc_bits``: 10 (the Uno's own converter) or 12 (an external MCP3208); full scale
  ``N = 2**adc_bits - 1`` counts.
- per joint: ``range_deg`` the potentiometer's electrical travel (270 or 360), ``offset_deg`` the
  angle on the potentiometer scale where θ = 0, ``sign`` +1 or -1 (which way θ grows), so that

      θ_deg = sign · (count · range_deg / N − offset_deg)

  with one count = ``range_deg / N`` degrees (270/1023 = 0.26°, 360/1023 = 0.35° at 10 bits).

The firmware shows the same mapping on its LCD from the offsets and signs in its EEPROM
(``firmware/README.md``; ``lcd_calibration`` gives the values to store).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS, prototype_arm_path
from planner3d.errors import PlannerError
from planner3d.safe_files import read_json

ADC_BITS = (10, 12)


@dataclass(frozen=True, eq=False)
class ReadoutMapping:
    """The calibration of one arm's five joint potentiometers.

    Attributes:
        adc_bits: 10 or 12.
        range_deg: shape (5,), electrical travel of each potentiometer, degrees.
        offset_deg: shape (5,), potentiometer-scale angle where the joint variable is zero, degrees.
        sign: shape (5,), +1.0 or -1.0.
        source: the file it was read from (for messages).
    """

    adc_bits: int
    range_deg: npt.NDArray[np.float64]
    offset_deg: npt.NDArray[np.float64]
    sign: npt.NDArray[np.float64]
    source: str = ""

    @property
    def full_scale(self) -> int:
        """The largest count, 2**adc_bits - 1."""
        return (1 << self.adc_bits) - 1

    @property
    def step_deg(self) -> npt.NDArray[np.float64]:
        """shape (5,): one count in degrees, range / (2**bits - 1) (thesis Section 7.4.4)."""
        return self.range_deg / self.full_scale


def counts_to_theta(mapping: ReadoutMapping, counts: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Joint variables from raw counts (thesis Appendix C, with a zero offset and sign per joint).

    Args:
        mapping: the arm's read-out calibration.
        counts: shape (..., 5), raw counts 0 … full_scale.

    Returns:
        shape (..., 5), θ1…θ5 in degrees.
    """
    counts = np.asarray(counts, dtype=np.float64)
    return mapping.sign * (counts * mapping.step_deg - mapping.offset_deg)


def theta_to_counts(mapping: ReadoutMapping, theta_deg: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """The counts a converter reports at joint angles θ (nearest count, clipped to 0 … full_scale).

    Args:
        mapping: the arm's read-out calibration.
        theta_deg: shape (..., 5), degrees.

    Returns:
        shape (..., 5), integer counts.
    """
    scale = (mapping.sign * np.asarray(theta_deg, dtype=np.float64) + mapping.offset_deg) / mapping.step_deg
    return np.clip(np.rint(scale), 0, mapping.full_scale).astype(np.int64)


def quantise_theta(mapping: ReadoutMapping, theta_deg: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The nearest angle the read-out can show: θ rounded to a whole count (thesis Section 7.4.4).

    Args:
        theta_deg: shape (..., 5), degrees.

    Returns:
        shape (..., 5), degrees, on the count grid (clipped to the potentiometers' travel).
    """
    return counts_to_theta(mapping, theta_to_counts(mapping, theta_deg))


def nearest_on_grid(
    theta_deg: npt.ArrayLike, grid_point_deg: npt.ArrayLike, step_deg: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """The value of the grid ``grid_point + k * step`` nearest each angle (what an LCD can show).

    An LCD shows count x step minus each potentiometer's zero, so its readings lie on a grid
    shifted per joint; any reading taken off it (``grid_point_deg``) fixes that shift.

    Args:
        theta_deg, grid_point_deg, step_deg: shape (..., 5), degrees.
    """
    grid, step = np.asarray(grid_point_deg, dtype=np.float64), np.asarray(step_deg, dtype=np.float64)
    return grid + step * np.round((np.asarray(theta_deg, dtype=np.float64) - grid) / step)


def within_one_count(
    mapping: ReadoutMapping, target_deg: npt.ArrayLike, current_deg: npt.ArrayLike
) -> npt.NDArray[np.bool_]:
    """Per joint, whether the current angle is within one read-out count of the target.

    Args:
        target_deg: shape (..., 5), the planned joint angles, degrees.
        current_deg: shape (..., 5), the live joint angles, degrees.

    Returns:
        shape (..., 5), True where |target − current| <= range / (2**bits − 1).
    """
    difference = np.abs(np.asarray(target_deg, dtype=np.float64) - np.asarray(current_deg, dtype=np.float64))
    return difference <= mapping.step_deg * (1 + 1e-9)


def joint_step_deg(adc_bits: int = 10, path: str | Path | None = None) -> tuple[float, ...]:
    """One read-out count per joint: the arm description's potentiometer travel over 2**adc_bits - 1.

    Thesis Section 7.4.4: 270/1023 = 0.26° (joints 1-3) and 360/1023 = 0.35° (joints 4-5) for the
    prototype at 10 bits.

    Args:
        adc_bits: 10 (the Uno's converter, 0…1023) or 12 (an MCP3208, 0…4095).
        path: the arm description; None reads the bundled prototype.

    Returns:
        shape (5,), degrees per count.

    Raises:
        PlannerError: ``adc_bits`` not 10 or 12, or the arm file's ``readout`` section is bad.
    """
    if isinstance(adc_bits, bool) or adc_bits not in ADC_BITS:
        raise PlannerError(f"adc_bits must be one of {', '.join(map(str, ADC_BITS))}, got {adc_bits!r}")
    mapping = load_readout_mapping(path)
    return tuple(float(v) for v in mapping.range_deg / ((1 << adc_bits) - 1))


def lcd_calibration(mapping: ReadoutMapping) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """The firmware's EEPROM values for this mapping: offsets in centidegrees and signs (5 each)."""
    return tuple(int(round(v * 100)) for v in mapping.offset_deg), tuple(int(s) for s in mapping.sign)


def load_readout_mapping(path: str | Path | None = None) -> ReadoutMapping:
    """Read the ``readout`` section of an arm description file.

    Args:
        path: the arm JSON; None reads the bundled thesis prototype.

    Raises:
        PlannerError: unreadable file or JSON, no ``readout`` section, ``adc_bits`` not 10 or 12,
            not exactly 5 joints, a ``range_deg`` not in (0, 360], a non-finite ``offset_deg``,
            a ``sign`` other than 1 or -1; the message names the file and the field.
    """
    path = Path(path) if path is not None else prototype_arm_path()
    if not os.path.lexists(path):
        raise PlannerError(f"{path}: cannot read the arm description (file not found)")
    document = read_json(path, "json")  # a regular file, size-capped, bounded JSON (safe_files)
    section = document.get("readout") if isinstance(document, dict) else None
    if not isinstance(section, dict):
        raise PlannerError(f"{path}: field 'readout' is missing (expected an object with 'adc_bits' and 'joints')")
    bits = section.get("adc_bits")
    if isinstance(bits, bool) or bits not in ADC_BITS:
        raise PlannerError(f"{path}: field 'readout.adc_bits' is {bits!r} (expected 10 or 12)")
    joints = section.get("joints")
    if not isinstance(joints, list) or len(joints) != N_JOINTS:
        got = len(joints) if isinstance(joints, list) else type(joints).__name__
        raise PlannerError(f"{path}: field 'readout.joints' has {got} entries (expected a list of {N_JOINTS})")
    ranges, offsets, signs = [], [], []
    for i, joint in enumerate(joints):
        field = f"readout.joints[{i}]"
        if not isinstance(joint, dict):
            raise PlannerError(f"{path}: field '{field}' is not an object with range_deg, offset_deg, sign")
        span = _number(joint.get("range_deg"), f"{field}.range_deg", path)
        if not 0 < span <= 360:
            raise PlannerError(f"{path}: field '{field}.range_deg' is {span} (expected 0 < range <= 360 degrees)")
        ranges.append(span)
        offsets.append(_number(joint.get("offset_deg"), f"{field}.offset_deg", path))
        sign = joint.get("sign")
        if isinstance(sign, bool) or sign not in (1, -1):
            raise PlannerError(f"{path}: field '{field}.sign' is {sign!r} (expected 1 or -1)")
        signs.append(float(sign))
    return ReadoutMapping(
        adc_bits=int(bits),
        range_deg=_frozen(ranges),
        offset_deg=_frozen(offsets),
        sign=_frozen(signs),
        source=str(path),
    )


def _number(value: object, field: str, path: Path) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise PlannerError(f"{path}: field '{field}' is {value!r} (expected a finite number, degrees)")
    return float(value)


def _frozen(values: list[float]) -> npt.NDArray[np.float64]:
    array = np.array(values, dtype=np.float64)
    array.flags.writeable = False
    return array
