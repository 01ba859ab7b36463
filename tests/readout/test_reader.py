"""JointReader under fault injection: a raw pty the test writes bytes into, the simulated arm on
a pty and on 127.0.0.1, and pyserial's loop:// (a device that echoes)."""

from __future__ import annotations

import os
import pty
import random
import termios
import threading
import tty

import numpy as np
import pytest

from planner3d.arm.readout_mapping import load_readout_mapping, theta_to_counts
from planner3d.readout.protocol import IdentityLine, encode_identity, encode_sample, line_checksum
from planner3d.readout.reader import JointReader, LinkStatus
from planner3d.readout.simulator import SimulatedArm

FAST = {"silent_after_s": 0.5, "identify_timeout_s": 0.6, "retry_s": 0.1}
IDENTITY = encode_identity(IdentityLine("planner3d-arm", "1.0.0", 10, 5))


@pytest.fixture(scope="module")
def mapping():
    return load_readout_mapping()


@pytest.fixture
def raw_pty():
    """(device path, master fd): whatever the test writes to the master, the reader receives."""
    master, slave = pty.openpty()
    tty.setraw(slave, termios.TCSANOW)
    yield os.ttyname(slave), master
    for fd in (master, slave):
        try:
            os.close(fd)
        except OSError:
            pass


def _opened(reader):
    """Wait until the reader has the port open: bytes written before that are flushed on open."""
    assert reader.wait_for(lambda r: r.counters.opens >= 1, 2.0).counters.opens >= 1
    return reader


def _live_with(seq, counts):
    return lambda r: r.is_live and r.sample.seq == seq and r.sample.counts == counts


def test_simulated_arm_on_a_pty_is_live_and_followed(mapping):
    theta = np.array([10.0, -20.0, 5.0, 90.0, -45.0])
    with SimulatedArm(mapping, theta) as arm, JointReader(arm.serve_pty(), mapping) as reader:
        reading = reader.wait_for(lambda r: r.is_live, 3.0)
        assert reading.is_live, reading.message
        # quantised to the nearest count: within half a count of the pose (README: 0.26 / 0.35 deg)
        assert np.all(np.abs(reading.theta_deg - theta) <= mapping.step_deg / 2 + 1e-9)
        assert reading.age_s < 0.2 and reading.identity.name == "planner3d-arm"
        moved = theta + np.array([0, 0, 30.0, 0, 0])
        arm.set_theta(moved)
        reading = reader.wait_for(lambda r: r.is_live and abs(r.theta_deg[2] - 35.0) < 0.2, 1.0)
        assert reading.is_live and np.all(np.abs(reading.theta_deg - moved) <= mapping.step_deg / 2 + 1e-9)
        assert reading.offsets is not None  # the reader asked for the LCD offsets after identifying


def test_garbage_partial_lines_and_bad_checksums_are_survived(raw_pty, mapping):
    path, master = raw_pty
    with JointReader(path, mapping, **FAST) as reader:
        _opened(reader)
        os.write(
            master, b"\x00\xffhalf a line from before the open" + b"\r\n" + IDENTITY + encode_sample(0, (1, 2, 3, 4, 5))
        )
        reading = reader.wait_for(_live_with(0, (1, 2, 3, 4, 5)), 2.0)
        assert reading.is_live, reading.message
        noise = random.Random(7).randbytes(600)
        good = encode_sample(1, (10, 20, 30, 40, 50))
        corrupted = good.replace(b",20,", b",21,")  # the checksum no longer matches
        truncated = encode_sample(2, (9, 9, 9, 9, 9))[:15] + b"\r\n"
        beyond = encode_sample(3, (1024, 0, 0, 0, 0))  # a 10-bit arm cannot send 1024
        os.write(master, noise + b"\n" + corrupted + truncated + beyond + encode_sample(5, (6, 7, 8, 9, 10)))
        reading = reader.wait_for(_live_with(5, (6, 7, 8, 9, 10)), 2.0)
        assert reading.is_live, reading.message
        np.testing.assert_allclose(
            reading.theta_deg, mapping.sign * (np.array([6, 7, 8, 9, 10]) * mapping.step_deg - mapping.offset_deg)
        )
        assert reading.counters.bad_lines >= 3
        assert reading.counters.dropped == 4  # seq 1-4 never arrived intact
        assert reading.counters.samples == 2


def test_first_line_after_open_is_discarded_even_if_complete(raw_pty, mapping):
    path, master = raw_pty
    with JointReader(path, mapping, **FAST) as reader:
        _opened(reader)
        os.write(master, IDENTITY)  # complete, but it is the first line: it may be partial
        reading = reader.wait_for(lambda r: r.identity is not None, 0.3)
        assert reading.identity is None and reading.status is LinkStatus.CONNECTING
        os.write(master, IDENTITY + encode_sample(9, (1, 1, 1, 1, 1)))
        assert reader.wait_for(_live_with(9, (1, 1, 1, 1, 1)), 2.0).is_live


def test_stale_then_silent_never_shows_an_old_angle_as_live(raw_pty, mapping):
    path, master = raw_pty
    with JointReader(path, mapping, **FAST) as reader:
        _opened(reader)
        os.write(master, b"\n" + IDENTITY + encode_sample(0, (100, 200, 300, 400, 500)))
        assert reader.wait_for(lambda r: r.is_live, 2.0).is_live
        stop = threading.Event()

        def chatter():  # bytes keep coming, none of them a valid sample
            while not stop.wait(0.05):
                os.write(master, b"$A,1,2,3,4,5,6*0000\r\n")

        thread = threading.Thread(target=chatter)
        thread.start()
        try:
            reading = reader.wait_for(lambda r: r.status is LinkStatus.STALE, 1.0)
        finally:
            stop.set()
            thread.join()
        assert reading.status is LinkStatus.STALE and not reading.is_live
        assert reading.theta_deg is None and reading.sample.counts == (100, 200, 300, 400, 500)
        assert reading.age_s > 0.2 and "checksum" in reading.message
        reading = reader.wait_for(lambda r: r.status is LinkStatus.SILENT, 2.0)
        assert reading.status is LinkStatus.SILENT and reading.theta_deg is None
        assert "no data" in reading.message


def test_silent_device(raw_pty, mapping):
    path, _ = raw_pty
    with JointReader(path, mapping, **FAST) as reader:
        assert reader.latest().status in (LinkStatus.CONNECTING, LinkStatus.DISCONNECTED)
        reading = reader.wait_for(lambda r: r.status is LinkStatus.SILENT, 2.0)
        assert reading.status is LinkStatus.SILENT and reading.sample is None and reading.theta_deg is None


def test_an_echoing_device_is_the_wrong_device(mapping):
    with JointReader("loop://", mapping, **FAST) as reader:
        reading = reader.wait_for(lambda r: r.status is LinkStatus.WRONG_DEVICE, 2.0)
    assert reading.status is LinkStatus.WRONG_DEVICE and "no planner3d-arm identity" in reading.message


def test_a_gps_on_the_port_is_the_wrong_device(raw_pty, mapping):
    path, master = raw_pty
    with JointReader(path, mapping, **FAST) as reader:
        _opened(reader)
        stop = threading.Event()

        def gps():  # an NMEA receiver talks at 10 Hz whatever it is sent
            while not stop.wait(0.1):
                os.write(master, b"$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47\r\n")

        thread = threading.Thread(target=gps)
        thread.start()
        try:
            reading = reader.wait_for(lambda r: r.status is LinkStatus.WRONG_DEVICE, 2.0)
        finally:
            stop.set()
            thread.join()
    assert reading.status is LinkStatus.WRONG_DEVICE and reading.theta_deg is None


@pytest.mark.parametrize(
    ("claims", "reason"),
    [({"name": "other-gadget"}, "identifies as 'other-gadget'"), ({"adc_bits": 12}, "reads 12-bit counts")],
)
def test_a_board_that_identifies_wrongly_is_refused(mapping, claims, reason):
    with SimulatedArm(mapping, **claims) as arm, JointReader(arm.serve_tcp(), mapping, **FAST) as reader:
        reading = reader.wait_for(lambda r: r.status is LinkStatus.WRONG_DEVICE, 2.0)
        assert reading.status is LinkStatus.WRONG_DEVICE and reason in reading.message
        assert reading.counters.samples == 0 and reading.theta_deg is None


def test_disconnect_and_reconnect_on_the_same_address(mapping):
    first = SimulatedArm(mapping, [1.0, 2.0, 3.0, 4.0, 5.0])
    url = first.serve_tcp()
    port = int(url.rsplit(":", 1)[1])
    with JointReader(url, mapping, **FAST) as reader:
        assert reader.wait_for(lambda r: r.is_live, 2.0).is_live
        first.close()  # the board goes away
        reading = reader.wait_for(lambda r: r.status is LinkStatus.DISCONNECTED, 2.0)
        assert reading.status is LinkStatus.DISCONNECTED and reading.theta_deg is None
        assert reading.sample is not None  # the last sample is kept, but not as live
        second = SimulatedArm(mapping, [-10.0, 20.0, -30.0, 40.0, -45.0])
        try:
            second.serve_tcp(port)  # and comes back
            expected = tuple(int(c) for c in theta_to_counts(mapping, [-10.0, 20.0, -30.0, 40.0, -45.0]))
            reading = reader.wait_for(lambda r: r.is_live and r.sample.counts == expected, 3.0)
            assert reading.is_live, reading.message
            assert reading.counters.opens == 2
        finally:
            second.close()


def test_a_pty_that_disappears(mapping):
    master, slave = pty.openpty()
    tty.setraw(slave, termios.TCSANOW)
    path = os.ttyname(slave)
    with JointReader(path, mapping, **FAST) as reader:
        _opened(reader)
        os.write(master, b"\n" + IDENTITY + encode_sample(0, (1, 2, 3, 4, 5)))
        assert reader.wait_for(lambda r: r.is_live, 2.0).is_live
        os.close(slave)
        os.close(master)  # the USB cable is pulled
        reading = reader.wait_for(lambda r: r.status is LinkStatus.DISCONNECTED, 2.0)
        assert reading.status is LinkStatus.DISCONNECTED and reading.theta_deg is None


def test_write_lcd_calibration_stores_the_arm_files_offsets(mapping):
    with SimulatedArm(mapping, [0.0] * 5) as arm, JointReader(arm.serve_tcp(), mapping, **FAST) as reader:
        reading = reader.wait_for(lambda r: r.is_live and r.offsets is not None, 2.0)
        assert not reading.offsets.from_eeprom
        reader.write_lcd_calibration()
        reading = reader.wait_for(
            lambda r: r.offsets is not None and r.offsets.offset_cdeg[4] == 18000 and r.offsets.from_eeprom, 2.0
        )
        expected = tuple(int(round(100 * o)) for o in mapping.offset_deg)
        assert reading.offsets.offset_cdeg == expected and reading.offsets.sign == tuple(int(s) for s in mapping.sign)


def test_latest_is_safe_from_another_thread_while_the_link_flaps(mapping):
    url_holder = {}
    arm = SimulatedArm(mapping, [0.0] * 5)
    url_holder["url"] = arm.serve_tcp()
    port = int(url_holder["url"].rsplit(":", 1)[1])
    errors = []
    with JointReader(url_holder["url"], mapping, **FAST) as reader:
        stop = threading.Event()

        def poll():
            try:
                while not stop.is_set():
                    reading = reader.latest()
                    assert reading.is_live == (reading.theta_deg is not None)
            except Exception as exc:  # noqa: BLE001 - reported below
                errors.append(exc)

        thread = threading.Thread(target=poll)
        thread.start()
        for _ in range(3):
            reader.wait_for(lambda r: r.is_live, 2.0)
            arm.close()
            reader.wait_for(lambda r: r.status is LinkStatus.DISCONNECTED, 2.0)
            arm = SimulatedArm(mapping, [0.0] * 5)
            arm.serve_tcp(port)
        stop.set()
        thread.join()
        arm.close()
    assert not errors


def test_a_closed_reader_says_so(mapping):
    reader = JointReader("loop://", mapping, **FAST)
    reader.close()
    assert reader.latest().status is LinkStatus.CLOSED


def test_checksum_helper_is_the_one_the_lines_carry():
    line = encode_sample(3, (1, 2, 3, 4, 5))
    payload, crc = line[1:].rstrip(b"\r\n").split(b"*")
    assert int(crc, 16) == line_checksum(payload)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnhandledThreadExceptionWarning")
def test_a_bug_in_the_reader_thread_is_a_status_not_a_live_angle(monkeypatch, mapping):
    import planner3d.readout.reader as reader_module

    def broken(*args):
        raise RuntimeError("injected")

    monkeypatch.setattr(reader_module, "counts_to_theta", broken)
    with SimulatedArm(mapping) as arm, JointReader(arm.serve_tcp(), mapping, **FAST) as reader:
        reading = reader.wait_for(lambda r: "stopped" in r.message, 2.0)
    assert reading.status is LinkStatus.DISCONNECTED and reading.theta_deg is None
    assert "RuntimeError('injected')" in reading.message
