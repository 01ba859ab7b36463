"""The line protocol: checksum against the published CRC catalogue, encode/decode round trips,
rejection of corrupted lines, and line splitting of an arbitrarily chunked stream."""

from __future__ import annotations

import re

import pytest
from hypothesis import given
from hypothesis import strategies as st

from planner3d.readout.protocol import (
    Command,
    IdentityLine,
    LineSplitter,
    OffsetsLine,
    ProtocolError,
    ReplyLine,
    SampleLine,
    command_set_offset,
    encode_identity,
    encode_offsets,
    encode_reply,
    encode_sample,
    line_checksum,
    parse_command,
    parse_line,
)

counts_12bit = st.tuples(*[st.integers(0, 4095)] * 5)
seqs = st.integers(0, 65535)


def test_checksum_is_crc16_ccitt_false():
    # the catalogue check value of CRC-16/CCITT-FALSE (a.k.a. CRC-16/IBM-3740) over "123456789"
    assert line_checksum(b"123456789") == 0x29B1


def test_a_line_recorded_from_the_firmware_parses():
    """A line the firmware sent in simavr (tests/firmware): the device's CRC equals ours."""
    assert parse_line(b"$A,0,204,818,0,1023,511*A49C\r\n") == SampleLine(seq=0, counts=(204, 818, 0, 1023, 511))
    assert parse_line(b"$ID,planner3d-arm,1.0.0,10,5*9192\r\n") == IdentityLine("planner3d-arm", "1.0.0", 10, 5)


@given(seqs, counts_12bit)
def test_sample_round_trip(seq, counts):
    line = encode_sample(seq, counts)
    assert line.startswith(b"$A,") and line.endswith(b"\r\n")
    assert parse_line(line) == SampleLine(seq=seq, counts=counts)


@given(st.integers(0, 10**6), counts_12bit)
def test_sequence_numbers_wrap_at_16_bits(seq, counts):
    assert parse_line(encode_sample(seq, counts)).seq == seq % 65536


@given(
    st.booleans(),
    st.tuples(*[st.integers(-36000, 36000)] * 5),
    st.tuples(*[st.sampled_from([1, -1])] * 5),
)
def test_offsets_round_trip(from_eeprom, offsets, signs):
    message = OffsetsLine(from_eeprom=from_eeprom, offset_cdeg=offsets, sign=signs)
    assert parse_line(encode_offsets(message)) == message


def test_identity_and_replies_round_trip():
    identity = IdentityLine(name="planner3d-arm", version="1.2.3", adc_bits=12, n_joints=5)
    assert parse_line(encode_identity(identity)) == identity
    for reply in (ReplyLine(ok=True, text="START"), ReplyLine(ok=False, text="joint must be 1-5")):
        assert parse_line(encode_reply(reply)) == reply


@given(seqs, counts_12bit, st.data())
def test_any_single_byte_change_is_detected(seq, counts, data):
    line = bytearray(encode_sample(seq, counts).rstrip(b"\r\n"))
    where = data.draw(st.integers(0, len(line) - 1))
    new = data.draw(st.integers(0, 255).filter(lambda b: b != line[where] and b not in b"\r\n"))
    line[where] = new
    with pytest.raises(ProtocolError):
        parse_line(bytes(line))


@given(seqs, counts_12bit, st.data())
def test_truncated_lines_are_rejected(seq, counts, data):
    line = encode_sample(seq, counts).rstrip(b"\r\n")
    cut = data.draw(st.integers(0, len(line) - 1))
    with pytest.raises(ProtocolError):
        parse_line(line[:cut])


@pytest.mark.parametrize(
    ("line", "reason"),
    [
        (b"A,1,2,3,4,5,6*0000", "does not start with '$'"),
        (b"$A,1,2,3,4,5,6", "four hex digits"),
        (b"$A,1,2,3,4,5,6*ZZZZ", "not hex"),
        (b"$GPGGA,123519,4807.038,N*47", "four hex digits"),
    ],
)
def test_malformed_frames_say_why(line, reason):
    with pytest.raises(ProtocolError, match=re.escape(reason)):
        parse_line(line)


def _framed(payload: str) -> bytes:
    data = payload.encode()
    return b"$" + data + b"*%04X" % line_checksum(data)


@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        ("A,1,2,3,4,5", "expected 6 numeric fields"),
        ("A,1,2,3,4,5,x", "not an integer"),
        ("A,70000,2,3,4,5,6", "out of range"),
        ("A,1,-2,3,4,5,6", "out of range"),
        ("ID,planner3d-arm,1.0.0,10", "expected 4 fields"),
        ("OFS,XX,1,2,3,4,5,1,1,1,1,1", "source must be EE or DEF"),
        ("HELLO,1", "unknown message kind"),
    ],
)
def test_well_framed_but_invalid_payloads_are_rejected(payload, reason):
    with pytest.raises(ProtocolError, match=re.escape(reason)):
        parse_line(_framed(payload))


def test_overlong_line_is_rejected():
    with pytest.raises(ProtocolError, match="longer than"):
        parse_line(_framed("A," + "1" * 200))


def test_commands():
    assert parse_command(b"ID\n") == Command("ID")
    assert parse_command(b"STOP\r\n") == Command("STOP")
    assert parse_command(command_set_offset(3, -2100, -1)) == Command("OFS", (3, -2100, -1))
    for line, reason in [
        (b"OFS 0 0 1\n", "joint must be 1-5"),
        (b"OFS 1 40000 1\n", "offset must be"),
        (b"OFS 1 0 0\n", "sign must be 1 or -1"),
        (b"OFS 1 0\n", "expected OFS J OFFSET_CDEG SIGN"),
        (b"RESET\n", "unknown command"),
    ]:
        with pytest.raises(ProtocolError, match=re.escape(reason)):
            parse_command(line)


@given(st.lists(st.tuples(seqs, counts_12bit), min_size=1, max_size=20), st.data())
def test_splitter_reassembles_any_chunking_and_drops_the_first_line(samples, data):
    stream = b"tail of an earlier line\r\n" + b"".join(encode_sample(s, c) for s, c in samples)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=30)))
    splitter = LineSplitter()
    lines = []
    for start, end in zip([0, *cuts], [*cuts, len(stream)]):
        lines += splitter.feed(stream[start:end])
    assert [parse_line(line) for line in lines] == [SampleLine(s, c) for s, c in samples]


def test_splitter_discards_even_a_complete_first_line():
    splitter = LineSplitter()
    assert splitter.feed(encode_sample(1, (1, 2, 3, 4, 5)) + encode_sample(2, (1, 2, 3, 4, 5))) == [
        encode_sample(2, (1, 2, 3, 4, 5)).rstrip(b"\n")
    ]


def test_splitter_resynchronises_after_a_run_without_newlines():
    splitter = LineSplitter()
    splitter.feed(b"\n")
    assert splitter.feed(b"x" * 500) == []
    assert splitter.overflows == 1
    good = encode_sample(7, (1, 2, 3, 4, 5))
    # the rest of the over-long run is discarded up to its newline, then lines flow again
    assert splitter.feed(b"yyy\n" + good) == [good.rstrip(b"\n")]
