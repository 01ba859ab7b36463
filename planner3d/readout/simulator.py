"""A software arm that speaks the firmware's protocol, for tests, demos and ``planner3d arm --simulate``.

``SimulatedArm`` holds joint angles (set them, or give a motion θ(t)), turns them into counts with
the arm's read-out mapping and streams sample lines at 50 Hz exactly as the firmware does, and
answers ``ID``, ``START``, ``STOP``, ``OFS?`` and ``OFS J O S``. Serve it on a pseudo-terminal
(``serve_pty()`` returns a device path) or on a TCP socket bound to 127.0.0.1 (``serve_tcp()``
returns a ``socket://`` URL); either opens in ``JointReader`` like a real board.
"""

from __future__ import annotations

import os
import pty
import select
import socket
import termios
import threading
import time
import tty
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from planner3d.arm.description import N_JOINTS
from planner3d.arm.readout_mapping import ReadoutMapping, load_readout_mapping, theta_to_counts
from planner3d.readout.protocol import (
    FIRMWARE_NAME,
    IdentityLine,
    LineSplitter,
    OffsetsLine,
    ProtocolError,
    ReplyLine,
    encode_identity,
    encode_offsets,
    encode_reply,
    encode_sample,
    parse_command,
)

SIMULATOR_VERSION = "sim-1.0.0"
Motion = Callable[[float], npt.ArrayLike]


class SimulatedArm:
    """A simulated arm read-out board.

    Args:
        mapping: the read-out calibration that turns θ into counts (default: the prototype's).
        theta_deg: shape (5,), initial joint angles, degrees (default zeros).
        motion: optional θ(t) -> shape (5,) degrees, t in seconds since serving began; overrides
            ``theta_deg`` while set.
        rate_hz: sample rate while streaming (the firmware's 50 Hz).
        adc_bits: the bits the board claims in ``ID`` (default the mapping's; a different value
            makes a mismatched board).
        name: the name it claims in ``ID`` (another name makes a wrong device).
    """

    def __init__(
        self,
        mapping: ReadoutMapping | None = None,
        theta_deg: npt.ArrayLike | None = None,
        *,
        motion: Motion | None = None,
        rate_hz: float = 50.0,
        adc_bits: int | None = None,
        name: str = FIRMWARE_NAME,
    ) -> None:
        self.mapping = mapping if mapping is not None else load_readout_mapping()
        self._lock = threading.Lock()
        self._theta = np.zeros(N_JOINTS) if theta_deg is None else np.asarray(theta_deg, dtype=np.float64)
        self._motion = motion
        self._period_s = 1.0 / rate_hz
        self._identity = IdentityLine(
            name=name,
            version=SIMULATOR_VERSION,
            adc_bits=self.mapping.adc_bits if adc_bits is None else adc_bits,
            n_joints=N_JOINTS,
        )
        self._full_scale = (1 << self._identity.adc_bits) - 1
        # a blank EEPROM: the firmware's defaults, zero at mid-travel, sign +1
        mid_travel_cdeg = tuple(int(round(50 * r)) for r in self.mapping.range_deg)
        self._offsets = OffsetsLine(from_eeprom=False, offset_cdeg=mid_travel_cdeg, sign=(1,) * N_JOINTS)
        self._seq = 0
        self._streaming = True
        self._started_s = time.monotonic()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._closers: list[Callable[[], None]] = []

    # ---- state ------------------------------------------------------------------------------
    def set_theta(self, theta_deg: npt.ArrayLike) -> None:
        """Move the simulated arm to θ (shape (5,), degrees); clears any motion."""
        with self._lock:
            self._theta = np.asarray(theta_deg, dtype=np.float64).copy()
            self._motion = None

    def theta_deg(self) -> npt.NDArray[np.float64]:
        """shape (5,): the joint angles now, degrees."""
        with self._lock:
            if self._motion is not None:
                return np.asarray(self._motion(time.monotonic() - self._started_s), dtype=np.float64)
            return self._theta.copy()

    def counts(self) -> npt.NDArray[np.int64]:
        """shape (5,): the counts the board reports now."""
        return np.clip(theta_to_counts(self.mapping, self.theta_deg()), 0, self._full_scale)

    @property
    def streaming(self) -> bool:
        return self._streaming

    # ---- protocol ---------------------------------------------------------------------------
    def respond(self, command_line: bytes) -> list[bytes]:
        """The lines the board sends in answer to one command line."""
        try:
            command = parse_command(command_line)
        except ProtocolError as exc:
            return [encode_reply(ReplyLine(ok=False, text=str(exc)))]
        with self._lock:
            if command.name == "ID":
                return [encode_identity(self._identity)]
            if command.name in ("START", "STOP"):
                self._streaming = command.name == "START"
                return [encode_reply(ReplyLine(ok=True, text=command.name))]
            if command.name == "OFS":
                joint, offset, sign = command.args
                offsets, signs = list(self._offsets.offset_cdeg), list(self._offsets.sign)
                offsets[joint - 1], signs[joint - 1] = offset, sign
                self._offsets = OffsetsLine(from_eeprom=True, offset_cdeg=tuple(offsets), sign=tuple(signs))
            return [encode_offsets(self._offsets)]

    def sample_line(self) -> bytes:
        """The next sample line (advances the sequence number)."""
        counts = self.counts()
        with self._lock:
            line = encode_sample(self._seq, counts)
            self._seq += 1
        return line

    # ---- transports -------------------------------------------------------------------------
    def serve_pty(self) -> str:
        """Serve on a new pseudo-terminal (raw mode); returns the device path for the reader."""
        master, slave = pty.openpty()
        tty.setraw(slave, termios.TCSANOW)
        path = os.ttyname(slave)
        os.set_blocking(master, False)
        self._closers += [lambda: os.close(master), lambda: os.close(slave)]
        self._spawn(lambda: self._serve_fd(master))
        return path

    def serve_tcp(self, port: int = 0) -> str:
        """Serve one client at a time on 127.0.0.1; returns ``socket://127.0.0.1:PORT``."""
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(("127.0.0.1", port))
        listener.listen(1)
        listener.settimeout(0.05)
        self._closers.append(listener.close)
        self._spawn(lambda: self._serve_listener(listener))
        return f"socket://127.0.0.1:{listener.getsockname()[1]}"

    def close(self) -> None:
        """Stop serving and release the pty or socket."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=2.0)
        for closer in self._closers:
            try:
                closer()
            except OSError:
                pass
        self._threads, self._closers = [], []

    def __enter__(self) -> SimulatedArm:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _spawn(self, target: Callable[[], None]) -> None:
        self._started_s = time.monotonic()
        thread = threading.Thread(target=target, name="SimulatedArm", daemon=True)
        thread.start()
        self._threads.append(thread)

    def _serve_listener(self, listener: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                client, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with client:
                client.setblocking(False)
                client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # a line is sent when written
                self._serve_fd(client.fileno())

    def _serve_fd(self, fd: int) -> None:
        """Stream and answer on one file descriptor until it closes or the arm is closed."""
        splitter = LineSplitter()
        splitter.feed(b"\n")  # commands are whole lines from the start: nothing to discard
        next_sample = time.monotonic()
        while not self._stop.is_set():
            timeout = max(0.0, next_sample - time.monotonic())
            try:
                readable, _, _ = select.select([fd], [], [], timeout)
                data = os.read(fd, 256) if readable else b""
            except OSError:
                return
            if readable and not data:
                return  # the client hung up
            out = []
            for line in splitter.feed(data):
                out += self.respond(line)
            if time.monotonic() >= next_sample:
                next_sample += self._period_s
                if self._streaming:
                    out.append(self.sample_line())
            if out:
                try:
                    os.write(fd, b"".join(out))
                except BlockingIOError:
                    pass  # nobody reads the pty and its buffer is full: dropped, as on a wire
                except OSError:
                    return
