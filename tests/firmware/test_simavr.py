"""The unmodified firmware end to end in simavr: pot voltages in, counts and angles out on the
serial line (read with pyserial from the harness's pty) and on the LCD (simavr's HD44780 model).

Oracles: the converters' transfer functions (ATmega328P datasheet, "ADC Conversion Result":
count = floor(1024 Vin / Vref) clipped to 1023, which simavr models as floor(1023 Vin / Vref):
the voltages are chosen where both agree; MCP3208 datasheet: floor(4096 Vin / Vref)), exact
rational arithmetic for the angles, and the LCD layout of firmware/README.md.
"""

from __future__ import annotations

import json
import math
import time
from fractions import Fraction

import numpy as np
import pytest
import serial

from planner3d.arm.readout_mapping import load_readout_mapping
from planner3d.readout.protocol import IdentityLine, OffsetsLine, ProtocolError, ReplyLine, SampleLine, parse_line
from planner3d.readout.reader import JointReader, LinkStatus

VREF_MV = 5000
RANGE_DEG = (270, 270, 270, 360, 360)  # hardware README "Joint read-out"
DEFAULT_OFFSET_CDEG = tuple(50 * r for r in RANGE_DEG)  # firmware default: zero at mid-travel
DEFAULT_SIGN = (1, 1, 1, 1, 1)


def millivolts_for_count(count: int) -> int:
    """A whole-millivolt wiper voltage inside both 10-bit transfer functions' bins for ``count``."""
    low, high = Fraction(count * VREF_MV, 1023), Fraction((count + 1) * VREF_MV, 1024)
    mv = math.ceil(low)
    assert mv < high, f"no whole millivolt gives count {count} in both models: pick another count"
    assert min(1024 * mv // VREF_MV, 1023) == count == 1023 * mv // VREF_MV, (count, mv)
    return mv


def lcd_field(decidegrees: int) -> str:
    """firmware/README.md: 5 characters, tenths below 100 degrees, whole degrees from 100 on."""
    sign = "-" if decidegrees < 0 else ""
    magnitude = abs(decidegrees)
    text = f"{sign}{magnitude // 10}.{magnitude % 10}" if magnitude < 1000 else f"{sign}{(magnitude + 5) // 10}"
    return text.rjust(5)


def expected_lcd(counts, bits: int, offset_cdeg=DEFAULT_OFFSET_CDEG, sign=DEFAULT_SIGN, from_eeprom=False):
    full_scale = 2**bits - 1
    fields = []
    for count, span, offset, s in zip(counts, RANGE_DEG, offset_cdeg, sign):
        theta_decideg = s * (Fraction(count * span * 10, full_scale) - Fraction(offset, 10))
        rounded = math.floor(abs(theta_decideg) + Fraction(1, 2))  # half away from zero
        fields.append(lcd_field(rounded if theta_decideg >= 0 else -rounded))
    row0 = "".join(fields[:3]) + (" " if from_eeprom else "!")
    row1 = "".join(fields[3:]) + f" {bits:2d}bit"
    return row0, row1


def read_messages(port: serial.Serial, n: int, kind=SampleLine, timeout_s: float = 5.0):
    """The next ``n`` messages of ``kind``; every line must be valid except a partial first one."""
    found = []
    deadline = time.monotonic() + timeout_s
    first = True
    while len(found) < n:
        assert time.monotonic() < deadline, f"only {len(found)} of {n} {kind.__name__} lines in {timeout_s} s"
        line = port.readline()
        assert line, f"no line within {port.timeout} s"
        try:
            message = parse_line(line)
        except ProtocolError:
            if first:
                first = False
                continue
            raise
        first = False
        if isinstance(message, kind):
            found.append(message)
    return found


def _newest_sample(port: serial.Serial, board) -> tuple[int, float]:
    """(seq of the newest sample, simulated ms when it was read): read until caught up."""
    while True:
        (sample,) = read_messages(port, 1)
        if port.in_waiting == 0:
            return sample.seq, board.sim_ms()


@pytest.fixture
def mapping_10bit_defaults(tmp_path):
    """An arm file whose readout section matches the firmware's LCD defaults (10 bit)."""
    return _mapping_file(tmp_path, 10)


def _mapping_file(tmp_path, bits):
    joints = [
        {"range_deg": r, "offset_deg": o / 100, "sign": s}
        for r, o, s in zip(RANGE_DEG, DEFAULT_OFFSET_CDEG, DEFAULT_SIGN)
    ]
    path = tmp_path / f"arm_{bits}.json"
    path.write_text(json.dumps({"readout": {"adc_bits": bits, "joints": joints}}))
    return load_readout_mapping(path)


def test_onchip_adc_counts_and_lcd(firmware_onchip, simulated_board):
    counts = (0, 204, 512, 823, 1023)
    board = simulated_board(firmware_onchip)
    for channel, count in enumerate(counts):
        board.set_millivolts(channel, millivolts_for_count(count) if count < 1023 else VREF_MV)
    board.run_for_ms(60)
    with serial.Serial(board.port, 115200, timeout=1.0) as port:
        samples = read_messages(port, 5)
        assert all(s.counts == counts for s in samples[1:])  # the first may predate the new voltages
        seqs = [s.seq for s in samples]
        assert seqs == list(range(seqs[0], seqs[0] + 5))
        seq_start, start_ms = _newest_sample(port, board)
        more = read_messages(port, 40)
        seq_end, end_ms = _newest_sample(port, board)
    rate_hz = (seq_end - seq_start) / ((end_ms - start_ms) / 1000)
    assert 45 < rate_hz < 55  # 50 Hz of simulated time
    board.run_for_ms(450)  # two LCD refreshes
    assert board.lcd() == expected_lcd(counts, 10)
    assert all(m.counts == counts for m in more)


def test_trimmed_mean_rejects_spikes(firmware_onchip, simulated_board):
    """Up to 3 outliers among a joint's 10 kept conversions per frame leave its count exact."""
    base = (204, 512, 700, 511, 511)
    board = simulated_board(firmware_onchip)
    for channel, count in enumerate(base[:3]):
        board.set_millivolts(channel, millivolts_for_count(count))
    board.set_spikes(0, VREF_MV, 4)  # 2-3 full-scale spikes per frame
    board.set_spikes(1, 0, 5)  # 2 spikes to 0 V per frame
    board.set_spikes(2, VREF_MV, 2)  # half the conversions: more than the filter can drop
    board.run_for_ms(30)
    with serial.Serial(board.port, 115200, timeout=1.0) as port:
        samples = read_messages(port, 20)[1:]
    assert all(s.counts[:2] == base[:2] for s in samples), [s.counts for s in samples]
    # the spikes do arrive: where they outnumber the trim, the count moves off the steady value
    assert all(s.counts[2] > base[2] for s in samples)


def test_identify_offsets_and_eeprom_persistence(firmware_onchip, simulated_board, tmp_path):
    eeprom = tmp_path / "eeprom.bin"
    count = 700
    board = simulated_board(firmware_onchip, eeprom=eeprom)
    board.set_millivolts(1, millivolts_for_count(count))
    board.run_for_ms(20)  # past the start-up code: bytes before Serial.begin() are lost, as on a board
    with serial.Serial(board.port, 115200, timeout=1.0) as port:
        port.write(b"ID\n")
        (identity,) = read_messages(port, 1, IdentityLine)
        assert identity == IdentityLine(name="planner3d-arm", version="1.0.0", adc_bits=10, n_joints=5)
        port.write(b"OFS?\n")
        (blank,) = read_messages(port, 1, OffsetsLine)
        assert blank == OffsetsLine(from_eeprom=False, offset_cdeg=DEFAULT_OFFSET_CDEG, sign=DEFAULT_SIGN)
        port.write(b"OFS 2 9000 -1\n")
        (stored,) = read_messages(port, 1, OffsetsLine)
        port.write(b"OFS 6 0 1\nOFS 1 0 2\nFOO\n")
        errors = read_messages(port, 3, ReplyLine)
    new_offsets = (13500, 9000, 13500, 18000, 18000)
    new_signs = (1, -1, 1, 1, 1)
    assert stored == OffsetsLine(from_eeprom=True, offset_cdeg=new_offsets, sign=new_signs)
    assert [e.text for e in errors] == ["joint must be 1-5", "sign must be 1 or -1", "unknown command"]
    assert not any(e.ok for e in errors)
    board.run_for_ms(450)
    counts = (511, count, 511, 511, 511)  # the harness starts every wiper at 2500 mV = count 511
    assert board.lcd() == expected_lcd(counts, 10, new_offsets, new_signs, from_eeprom=True)
    board.close()

    again = simulated_board(firmware_onchip, eeprom=eeprom)  # power cycle: the EEPROM persists
    again.run_for_ms(20)
    with serial.Serial(again.port, 115200, timeout=1.0) as port:
        port.write(b"OFS?\n")
        (reloaded,) = read_messages(port, 1, OffsetsLine)
    assert reloaded == stored


def test_stop_and_start_streaming(firmware_onchip, simulated_board):
    board = simulated_board(firmware_onchip)
    with serial.Serial(board.port, 115200, timeout=1.0) as port:
        read_messages(port, 2)
        port.write(b"STOP\n")
        (ack,) = read_messages(port, 1, ReplyLine)
        assert ack == ReplyLine(ok=True, text="STOP")
        board.run_for_ms(30)
        port.reset_input_buffer()
        board.run_for_ms(200)
        assert port.in_waiting == 0  # ten frame periods: not one sample
        port.write(b"START\n")
        assert read_messages(port, 2)


def test_reader_follows_a_mid_run_change(firmware_onchip, simulated_board, mapping_10bit_defaults):
    """The Python reader, on the simulated board's pty, reports the new angle after a pot moves."""
    board = simulated_board(firmware_onchip)
    before, after = 300, 700
    board.set_millivolts(2, millivolts_for_count(before))
    with JointReader(board.port, mapping_10bit_defaults, identify_timeout_s=5.0) as reader:
        reading = reader.wait_for(lambda r: r.is_live and r.sample.counts[2] == before, 5.0)
        assert reading.is_live, reading.message
        assert reading.identity.adc_bits == 10
        expected = float(Fraction(before * 270, 1023) - 135)
        assert reading.theta_deg[2] == pytest.approx(expected, abs=1e-9)
        board.set_millivolts(2, millivolts_for_count(after))
        reading = reader.wait_for(lambda r: r.is_live and r.sample.counts[2] == after, 2.0)
        assert reading.is_live and reading.sample.counts[2] == after, reading.message
        assert reading.theta_deg[2] == pytest.approx(float(Fraction(after * 270, 1023) - 135), abs=1e-9)
        assert reading.age_s < 0.2
        assert reading.counters.bad_lines == 0 and reading.counters.dropped == 0


def test_mcp3208_counts_lcd_and_reader(firmware_mcp3208, simulated_board, tmp_path):
    millivolts = (0, 1000, 2503, 4018, 5000)
    counts = tuple(min(4096 * mv // VREF_MV, 4095) for mv in millivolts)  # MCP3208 transfer function
    board = simulated_board(firmware_mcp3208)
    for channel, mv in enumerate(millivolts):
        board.set_millivolts(channel, mv)
    board.run_for_ms(450)
    assert board.lcd() == expected_lcd(counts, 12)
    with JointReader(board.port, _mapping_file(tmp_path, 12), identify_timeout_s=5.0) as reader:
        reading = reader.wait_for(lambda r: r.is_live and r.sample.counts == counts, 5.0)
        assert reading.is_live and reading.sample.counts == counts, reading.message
        expected = [float(Fraction(c * r, 4095) - Fraction(r, 2)) for c, r in zip(counts, RANGE_DEG)]
        np.testing.assert_allclose(reading.theta_deg, expected, atol=1e-9)
    # the 12-bit board against a 10-bit arm file: refused, not misread
    with JointReader(board.port, _mapping_file(tmp_path, 10), identify_timeout_s=5.0) as reader:
        reading = reader.wait_for(lambda r: r.status is LinkStatus.WRONG_DEVICE, 5.0)
        assert reading.status is LinkStatus.WRONG_DEVICE and reading.theta_deg is None
        assert "12-bit" in reading.message and "adc_bits = 10" in reading.message
