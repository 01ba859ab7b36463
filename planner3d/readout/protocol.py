"""The arm's serial line protocol (``firmware/README.md``): framing, checksums, messages, commands.

Every line the arm sends is ``$PAYLOAD*CCCC\\r\\n``: ``PAYLOAD`` is comma-separated ASCII, ``CCCC``
the CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF; ``binascii.crc_hqx(payload,
0xFFFF)``) of the payload bytes in four upper-case hex digits. Payloads:

- ``A,SEQ,C1,C2,C3,C4,C5``: one sample, SEQ 0-65535 (wraps), raw counts 0 … 2**bits - 1.
- ``ID,NAME,VERSION,ADC_BITS,N_JOINTS``: the answer to ``ID`` (NAME is ``planner3d-arm``).
- ``OFS,SOURCE,O1..O5,S1..S5``: the LCD's zero offsets (centidegrees) and signs (±1); SOURCE is
  ``EE`` (from EEPROM) or ``DEF`` (EEPROM blank, defaults in use).
- ``OK,WHAT`` / ``ERR,REASON``: acknowledgement of ``START``/``STOP`` / a refused command.

Commands to the arm are plain lines ending in ``\\n``: ``ID``, ``START``, ``STOP``, ``OFS?`` and
``OFS J OFFSET_CDEG SIGN`` (J 1-5, stored in EEPROM).
"""

from __future__ import annotations

import binascii
from collections.abc import Sequence
from dataclasses import dataclass

from planner3d.arm.description import N_JOINTS
from planner3d.errors import PlannerError

FIRMWARE_NAME = "planner3d-arm"
MAX_LINE_BYTES = 128
SEQ_MODULUS = 1 << 16
MAX_OFFSET_CDEG = 36000

COMMAND_IDENTIFY = b"ID\n"
COMMAND_START = b"START\n"
COMMAND_STOP = b"STOP\n"
COMMAND_READ_OFFSETS = b"OFS?\n"


class ProtocolError(PlannerError):
    """A line (or command) that is not valid protocol; the message says what is wrong with it."""


@dataclass(frozen=True)
class SampleLine:
    """``A``: one sample. counts: shape (5,), raw converter counts."""

    seq: int
    counts: tuple[int, ...]


@dataclass(frozen=True)
class IdentityLine:
    """``ID``: who is on the port."""

    name: str
    version: str
    adc_bits: int
    n_joints: int


@dataclass(frozen=True)
class OffsetsLine:
    """``OFS``: the per-joint zero offsets (centidegrees) and signs the arm's LCD uses."""

    from_eeprom: bool
    offset_cdeg: tuple[int, ...]
    sign: tuple[int, ...]


@dataclass(frozen=True)
class ReplyLine:
    """``OK`` or ``ERR`` with its text."""

    ok: bool
    text: str


Message = SampleLine | IdentityLine | OffsetsLine | ReplyLine


@dataclass(frozen=True)
class Command:
    """A parsed host command: name is ``ID``, ``START``, ``STOP``, ``OFS?`` or ``OFS``; args for ``OFS``."""

    name: str
    args: tuple[int, ...] = ()


def line_checksum(payload: bytes) -> int:
    """CRC-16/CCITT-FALSE of a payload (the bytes between ``$`` and ``*``)."""
    return binascii.crc_hqx(payload, 0xFFFF)


def frame(payload: str) -> bytes:
    """``$PAYLOAD*CCCC\\r\\n`` for an ASCII payload."""
    data = payload.encode("ascii")
    return b"$" + data + b"*%04X\r\n" % line_checksum(data)


def encode_sample(seq: int, counts: Sequence[int]) -> bytes:
    """A sample line; seq is taken modulo 65536."""
    return frame("A," + ",".join(str(int(v)) for v in (seq % SEQ_MODULUS, *counts)))


def encode_identity(identity: IdentityLine) -> bytes:
    return frame(f"ID,{identity.name},{identity.version},{identity.adc_bits},{identity.n_joints}")


def encode_offsets(offsets: OffsetsLine) -> bytes:
    fields = ["OFS", "EE" if offsets.from_eeprom else "DEF", *map(str, offsets.offset_cdeg), *map(str, offsets.sign)]
    return frame(",".join(fields))


def encode_reply(reply: ReplyLine) -> bytes:
    return frame(("OK," if reply.ok else "ERR,") + reply.text)


def parse_line(line: bytes) -> Message:
    """Validate and decode one line from the arm (with or without its ``\\r\\n``).

    Raises:
        ProtocolError: no ``$`` start, no or malformed checksum, checksum mismatch, unknown
            message kind, wrong field count, or a field that is not what the kind requires.
    """
    text = line.rstrip(b"\r\n")
    if len(text) > MAX_LINE_BYTES:
        raise ProtocolError(f"line of {len(text)} bytes is longer than {MAX_LINE_BYTES}")
    if not text.startswith(b"$"):
        raise ProtocolError(f"line {_show(text)} does not start with '$'")
    star = text.rfind(b"*")
    if star < 0 or len(text) - star != 5:
        raise ProtocolError(f"line {_show(text)} does not end in '*' and four hex digits")
    payload, crc_text = text[1:star], text[star + 1 :]
    try:
        crc = int(crc_text, 16)
    except ValueError:
        raise ProtocolError(f"line {_show(text)}: checksum {_show(crc_text)} is not hex") from None
    if crc != line_checksum(payload):
        raise ProtocolError(f"line {_show(text)}: checksum {crc:04X} != {line_checksum(payload):04X}")
    try:
        fields = payload.decode("ascii").split(",")
    except UnicodeDecodeError:
        raise ProtocolError(f"line {_show(text)} is not ASCII") from None
    return _decode(fields, text)


def _decode(fields: list[str], text: bytes) -> Message:
    kind, rest = fields[0], fields[1:]
    if kind == "A":
        values = _integers(rest, 1 + N_JOINTS, text)
        if not 0 <= values[0] < SEQ_MODULUS or min(values[1:]) < 0:
            raise ProtocolError(f"sample {_show(text)}: sequence or count out of range")
        return SampleLine(seq=values[0], counts=tuple(values[1:]))
    if kind == "ID":
        if len(rest) != 4:
            raise ProtocolError(f"identity {_show(text)}: expected 4 fields, got {len(rest)}")
        bits, joints = _integers(rest[2:], 2, text)
        return IdentityLine(name=rest[0], version=rest[1], adc_bits=bits, n_joints=joints)
    if kind == "OFS":
        if not rest or rest[0] not in ("EE", "DEF"):
            raise ProtocolError(f"offsets {_show(text)}: source must be EE or DEF")
        values = _integers(rest[1:], 2 * N_JOINTS, text)
        return OffsetsLine(
            from_eeprom=rest[0] == "EE", offset_cdeg=tuple(values[:N_JOINTS]), sign=tuple(values[N_JOINTS:])
        )
    if kind in ("OK", "ERR"):
        return ReplyLine(ok=kind == "OK", text=",".join(rest))
    raise ProtocolError(f"line {_show(text)}: unknown message kind {kind!r}")


def _integers(fields: list[str], expected: int, text: bytes) -> list[int]:
    if len(fields) != expected:
        raise ProtocolError(f"line {_show(text)}: expected {expected} numeric fields, got {len(fields)}")
    try:
        return [int(f) for f in fields]
    except ValueError:
        raise ProtocolError(f"line {_show(text)}: a field is not an integer") from None


def command_set_offset(joint: int, offset_cdeg: int, sign: int) -> bytes:
    """``OFS J OFFSET SIGN``: store joint J's (1-5) LCD zero offset (centidegrees) and sign in EEPROM."""
    return f"OFS {joint} {offset_cdeg} {sign}\n".encode("ascii")


def parse_command(line: bytes) -> Command:
    """Decode a host command the way the firmware does (the simulated arm uses this).

    Raises:
        ProtocolError: with the firmware's ``ERR`` reason.
    """
    text = line.rstrip(b"\r\n").decode("ascii", errors="replace")
    if text in ("ID", "START", "STOP", "OFS?"):
        return Command(text)
    if text.startswith("OFS "):
        parts = text[4:].split()
        try:
            joint, offset, sign = (int(p) for p in parts)
        except ValueError:
            raise ProtocolError("expected OFS J OFFSET_CDEG SIGN") from None
        if not 1 <= joint <= N_JOINTS:
            raise ProtocolError("joint must be 1-5")
        if abs(offset) > MAX_OFFSET_CDEG:
            raise ProtocolError("offset must be -36000..36000 cdeg")
        if sign not in (1, -1):
            raise ProtocolError("sign must be 1 or -1")
        return Command("OFS", (joint, offset, sign))
    raise ProtocolError("unknown command")


class LineSplitter:
    """Cuts a byte stream into lines for ``parse_line``.

    Everything up to the first ``\\n`` after construction (or after ``restart``) is discarded: a
    port opened mid-line delivers a partial first line. A run of more than ``MAX_LINE_BYTES``
    without a newline is dropped (counted in ``overflows``) and the splitter re-synchronises on
    the next newline.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._synced = False
        self.overflows = 0

    @property
    def synced(self) -> bool:
        """True once the first newline (the end of the discarded partial line) has been seen."""
        return self._synced

    def restart(self) -> None:
        """Forget buffered bytes and discard the next (possibly partial) line, e.g. after reopening."""
        self._buffer.clear()
        self._synced = False

    def feed(self, data: bytes) -> list[bytes]:
        """The complete lines (without ``\\n``) that ``data`` finishes."""
        self._buffer.extend(data)
        lines = []
        while (end := self._buffer.find(b"\n")) >= 0:
            line = bytes(self._buffer[:end])
            del self._buffer[: end + 1]
            if self._synced:
                lines.append(line)
            self._synced = True
        if len(self._buffer) > MAX_LINE_BYTES:
            self._buffer.clear()
            self._synced = False
            self.overflows += 1
        return lines


def _show(text: bytes, limit: int = 40) -> str:
    shown = text[:limit].decode("ascii", errors="replace")
    return repr(shown + ("…" if len(text) > limit else ""))
