"""Live joint read-out: a background thread that follows the arm on a serial port.

The thin serial edge around ``protocol`` and ``arm.readout_mapping``: it opens a port or any pyserial URL
(``/dev/ttyACM0``, ``socket://127.0.0.1:PORT``, ``loop://``), asks the device who it is, checks the
answer against the arm's calibration, converts every valid sample to θ1…θ5 and keeps the latest.
Whatever happens on the wire (garbage, partial or corrupted lines, a device that goes away and
comes back, the wrong device, silence), ``latest()`` returns a reading with a status that says
so; the angle is exposed as live only while fresh samples arrive from an identified arm.
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import serial

from planner3d.arm.description import N_JOINTS
from planner3d.arm.readout_mapping import ReadoutMapping, counts_to_theta, lcd_calibration, load_readout_mapping
from planner3d.readout.protocol import (
    COMMAND_IDENTIFY,
    COMMAND_READ_OFFSETS,
    COMMAND_START,
    FIRMWARE_NAME,
    SEQ_MODULUS,
    IdentityLine,
    LineSplitter,
    OffsetsLine,
    ProtocolError,
    ReplyLine,
    SampleLine,
    command_set_offset,
    parse_line,
)

BAUD_RATE = 115200
READ_TIMEOUT_S = 0.005  # bounds the error of a sample's receive time
PROMPT_S = 0.25  # interval between ID (until identified) or START (while stale) prompts


class LinkStatus(enum.Enum):
    """What the link to the arm is doing; only LIVE carries a usable angle."""

    CONNECTING = "connecting"  # port open, waiting for the arm to identify itself
    LIVE = "live"  # identified arm, a valid sample younger than stale_after_s
    STALE = "stale"  # identified arm, data arrives but no valid sample for stale_after_s
    SILENT = "silent"  # port open, no byte at all for silent_after_s
    WRONG_DEVICE = "wrong device"  # not our protocol, another device's identity, or ADC bits mismatch
    DISCONNECTED = "disconnected"  # port cannot be opened or went away; the reader retries
    CLOSED = "closed"  # the reader was closed


@dataclass(frozen=True, eq=False)
class JointSample:
    """One valid sample from the arm.

    Attributes:
        seq: the arm's sequence number, 0-65535.
        counts: shape (5,), raw converter counts.
        theta_deg: shape (5,), θ1…θ5 in degrees (the arm file's mapping).
        received_s: ``time.monotonic()`` when the line was complete.
    """

    seq: int
    counts: tuple[int, ...]
    theta_deg: npt.NDArray[np.float64]
    received_s: float


@dataclass(frozen=True)
class LinkCounters:
    """Running totals since the reader started."""

    lines: int = 0  # complete lines received
    samples: int = 0  # valid samples accepted
    bad_lines: int = 0  # garbage, checksum failures, malformed or overlong lines
    dropped: int = 0  # samples missing from the sequence numbers
    opens: int = 0  # successful opens of the port (1 + reconnections)


@dataclass(frozen=True, eq=False)
class Reading:
    """The state of the link at one moment (``JointReader.latest()``).

    Attributes:
        status: the link status.
        message: one line for the user saying what the status means here.
        sample: the most recent valid sample (it may be old: check ``is_live``), or None.
        age_s: seconds since ``sample`` was received, or None.
        identity: the arm's answer to ``ID`` on the current connection, or None.
        offsets: the zero offsets and signs the arm's LCD uses (answer to ``OFS?``), or None.
        counters: running totals.
        port: the port or URL.
    """

    status: LinkStatus
    message: str
    sample: JointSample | None
    age_s: float | None
    identity: IdentityLine | None
    offsets: OffsetsLine | None
    counters: LinkCounters
    port: str

    @property
    def is_live(self) -> bool:
        return self.status is LinkStatus.LIVE

    @property
    def theta_deg(self) -> npt.NDArray[np.float64] | None:
        """shape (5,): the live joint angles in degrees, or None unless the status is LIVE."""
        return self.sample.theta_deg if self.is_live and self.sample is not None else None


class JointReader:
    """Follows the arm on ``port`` in a daemon thread; ``latest()`` may be called from any thread.

    Args:
        port: a device path or pyserial URL.
        mapping: the arm's read-out calibration (default: the bundled prototype's).
        stale_after_s: a sample older than this is no longer live (default 0.2 s = 10 frames).
        silent_after_s: no byte for this long means the device is silent.
        identify_timeout_s: how long to wait for an identity before calling the device wrong or
            silent (an Uno resets when the port opens and its bootloader waits about 1.5 s).
        retry_s: the interval between attempts to (re)open the port.
        start: start the thread now (else call ``start()``).
    """

    def __init__(
        self,
        port: str,
        mapping: ReadoutMapping | None = None,
        *,
        stale_after_s: float = 0.2,
        silent_after_s: float = 1.0,
        identify_timeout_s: float = 3.0,
        retry_s: float = 0.5,
        start: bool = True,
    ) -> None:
        self.port = port
        self.mapping = mapping if mapping is not None else load_readout_mapping()
        self._stale_after_s = stale_after_s
        self._silent_after_s = silent_after_s
        self._identify_timeout_s = identify_timeout_s
        self._retry_s = retry_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"JointReader({port})", daemon=True)
        self._closed = False
        self._open = False
        self._opened_s = 0.0
        self._last_error = "not opened yet"
        self._last_byte_s: float | None = None
        self._last_prompt_s = -np.inf
        self._identity: IdentityLine | None = None
        self._identity_problem: str | None = None
        self._offsets: OffsetsLine | None = None
        self._sample: JointSample | None = None
        self._last_bad = ""
        self._last_device_error = ""
        self._counters = LinkCounters()
        self._outbox: list[bytes] = []
        self._crash: str | None = None
        if start:
            self.start()

    # ---- public ---------------------------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        """Stop the thread and close the port (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        with self._lock:
            self._closed = True

    def __enter__(self) -> JointReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def latest(self) -> Reading:
        """The latest sample with its age and the link status (never blocks on the port)."""
        now = time.monotonic()
        with self._lock:
            sample = self._sample
            age = None if sample is None else now - sample.received_s
            status, message = self._status(now, age)
            return Reading(
                status=status,
                message=message,
                sample=sample,
                age_s=age,
                identity=self._identity,
                offsets=self._offsets,
                counters=self._counters,
                port=self.port,
            )

    def wait_for(self, condition: Callable[[Reading], bool], timeout_s: float) -> Reading:
        """Poll ``latest()`` every 10 ms until ``condition`` holds or ``timeout_s`` passes; the last reading."""
        deadline = time.monotonic() + timeout_s
        while True:
            reading = self.latest()
            if condition(reading) or time.monotonic() >= deadline:
                return reading
            time.sleep(0.01)

    def write_lcd_calibration(self) -> None:
        """Store this reader's mapping (offsets, signs) in the arm's EEPROM so its LCD agrees.

        The LCD uses the firmware's compiled potentiometer ranges (firmware/README.md); the reply
        updates ``Reading.offsets``.
        """
        offsets, signs = lcd_calibration(self.mapping)
        with self._lock:
            for joint, (offset, sign) in enumerate(zip(offsets, signs), start=1):
                self._outbox.append(command_set_offset(joint, offset, sign))

    # ---- status (called with the lock held) ------------------------------------------------
    def _status(self, now: float, age: float | None) -> tuple[LinkStatus, str]:
        c = self._counters
        if self._closed:
            return LinkStatus.CLOSED, "reader closed"
        if self._crash is not None:
            return LinkStatus.DISCONNECTED, f"{self.port}: the reader stopped ({self._crash})"
        if not self._open:
            return LinkStatus.DISCONNECTED, f"{self.port}: {self._last_error} (retrying every {self._retry_s:g} s)"
        quiet = now - (self._last_byte_s if self._last_byte_s is not None else self._opened_s)
        if self._identity_problem is not None:
            return LinkStatus.WRONG_DEVICE, self._identity_problem
        if self._identity is None:
            if now - self._opened_s < self._identify_timeout_s:
                return LinkStatus.CONNECTING, f"{self.port}: waiting for the arm to identify itself"
            if quiet > self._silent_after_s:
                return LinkStatus.SILENT, f"{self.port}: no data for {quiet:.1f} s"
            return LinkStatus.WRONG_DEVICE, (
                f"{self.port}: no {FIRMWARE_NAME} identity after {self._identify_timeout_s:g} s "
                f"({c.bad_lines} unreadable lines; last: {self._last_bad or 'none complete'})"
            )
        if age is not None and age <= self._stale_after_s and self._sample.received_s >= self._opened_s:
            return LinkStatus.LIVE, f"seq {self._sample.seq}, {1000 * age:.0f} ms old"
        if quiet > self._silent_after_s:
            return LinkStatus.SILENT, f"{self.port}: no data for {quiet:.1f} s"
        since = "no sample yet" if age is None else f"last valid sample {age:.1f} s ago"
        detail = self._last_bad or self._last_device_error or "the arm is not streaming"
        return LinkStatus.STALE, f"{self.port}: {since} ({c.bad_lines} bad lines; last: {detail})"

    # ---- the thread ------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            self._follow()
        except Exception as exc:
            with self._lock:
                self._crash = repr(exc)  # a bug, not a wire fault: shown as a status, then raised
            raise

    def _follow(self) -> None:
        splitter = LineSplitter()
        port = None
        while not self._stop.is_set():
            if port is None:
                port = self._try_open()
                if port is None:
                    self._stop.wait(self._retry_s)
                    continue
                splitter.restart()
            try:
                for command in self._due_commands():
                    port.write(command)
                data = port.read(4096)  # returns what arrived within READ_TIMEOUT_S
            except (serial.SerialException, OSError) as exc:
                self._lost(str(exc) or type(exc).__name__)
                _close_quietly(port)
                port = None
                continue
            if data:
                overflows, synced = splitter.overflows, splitter.synced
                lines = splitter.feed(data)
                self._receive(lines, splitter.overflows - overflows, time.monotonic())
                if splitter.synced and not synced:
                    self._prompt_now()
        if port is not None:
            _close_quietly(port)

    def _try_open(self) -> serial.SerialBase | None:
        try:
            port = serial.serial_for_url(self.port, baudrate=BAUD_RATE, timeout=READ_TIMEOUT_S, write_timeout=0.5)
            port.reset_input_buffer()
        except (serial.SerialException, OSError, ValueError) as exc:
            with self._lock:
                self._open = False
                self._last_error = str(exc) or type(exc).__name__
            return None
        with self._lock:
            self._open = True
            self._opened_s = time.monotonic()
            self._last_byte_s = None
            self._last_prompt_s = self._opened_s  # first prompt once in sync, or after PROMPT_S
            self._identity = None
            self._identity_problem = None
            self._offsets = None
            self._last_bad = ""
            self._counters = replace(self._counters, opens=self._counters.opens + 1)
        return port

    def _prompt_now(self) -> None:
        """In sync with the line stream: a prompt sent now cannot be cut by the discarded first line."""
        with self._lock:
            self._last_prompt_s = -np.inf

    def _lost(self, reason: str) -> None:
        with self._lock:
            self._open = False
            self._identity = None
            self._last_error = f"connection lost ({reason})"

    def _due_commands(self) -> list[bytes]:
        """Queued commands, plus ``ID`` until identified and ``START`` while no sample is live."""
        now = time.monotonic()
        with self._lock:
            commands, self._outbox = self._outbox, []
            if now - self._last_prompt_s >= PROMPT_S:
                if self._identity is None and self._identity_problem is None:
                    commands.append(COMMAND_IDENTIFY)
                    self._last_prompt_s = now
                elif self._identity is not None and self._status(now, self._age(now))[0] is LinkStatus.STALE:
                    commands.append(COMMAND_START)
                    self._last_prompt_s = now
        return commands

    def _age(self, now: float) -> float | None:
        return None if self._sample is None else now - self._sample.received_s

    def _receive(self, lines: list[bytes], overflows: int, now: float) -> None:
        with self._lock:
            self._last_byte_s = now
            c = self._counters
            lines_n, samples, bad, dropped = c.lines + len(lines), c.samples, c.bad_lines + overflows, c.dropped
            if overflows:
                self._last_bad = "an over-long run of bytes without a newline"
            for line in lines:
                try:
                    message = parse_line(line)
                except ProtocolError as exc:
                    bad += 1
                    self._last_bad = str(exc)
                    continue
                if isinstance(message, SampleLine) and self._identity is not None:
                    accepted, gap = self._accept_sample(message, now)
                    samples += accepted
                    bad += not accepted
                    dropped += gap
                elif isinstance(message, IdentityLine):
                    self._accept_identity(message)
                elif isinstance(message, OffsetsLine):
                    self._offsets = message
                elif isinstance(message, ReplyLine) and not message.ok:
                    self._last_device_error = f"the arm refused a command: {message.text}"
            self._counters = replace(c, lines=lines_n, samples=samples, bad_lines=bad, dropped=dropped)

    def _accept_identity(self, identity: IdentityLine) -> None:
        problem = None
        if identity.name != FIRMWARE_NAME:
            problem = f"{self.port}: the device identifies as {identity.name!r}, not {FIRMWARE_NAME!r}"
        elif identity.n_joints != N_JOINTS:
            problem = f"{self.port}: the arm reports {identity.n_joints} joints (expected {N_JOINTS})"
        elif identity.adc_bits != self.mapping.adc_bits:
            problem = (
                f"{self.port}: the arm's firmware reads {identity.adc_bits}-bit counts but "
                f"{self.mapping.source} says readout.adc_bits = {self.mapping.adc_bits}"
            )
        if problem is not None:
            self._identity, self._identity_problem = None, problem
            return
        if self._identity is None:
            self._outbox += [COMMAND_START, COMMAND_READ_OFFSETS]
        self._identity, self._identity_problem = identity, None

    def _accept_sample(self, line: SampleLine, now: float) -> tuple[bool, int]:
        """(accepted, samples missing before it) for a sample from the identified arm."""
        if len(line.counts) != N_JOINTS or max(line.counts) > self.mapping.full_scale:
            self._last_bad = f"sample {line.seq}: counts {line.counts} beyond {self.mapping.full_scale}"
            return False, 0
        previous = self._sample
        gap = 0
        if previous is not None and previous.received_s >= self._opened_s:
            gap = (line.seq - previous.seq - 1) % SEQ_MODULUS
            gap = gap if gap < 1000 else 0  # a jump that large is a restarted arm, not a loss
        theta = counts_to_theta(self.mapping, line.counts)
        theta.flags.writeable = False
        self._sample = JointSample(seq=line.seq, counts=line.counts, theta_deg=theta, received_s=now)
        return True, gap


def _close_quietly(port: serial.SerialBase) -> None:
    try:
        port.close()
    except (serial.SerialException, OSError):
        pass
