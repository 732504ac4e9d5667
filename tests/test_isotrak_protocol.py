"""Tests of the Isotrak II protocol module against protocols.md §8.2, with hypothesis properties."""

from __future__ import annotations

import contextlib
import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capd.drivers.isotrak import protocol as ip
from capd.errors import ProtocolError

VECTOR_1 = bytes.fromhex("B0 31 20 00 40 00 60 40 68 03 7F 7F 00 00 00 05 00 00 00 00")
VECTOR_2 = bytes.fromhex("B0 32 40 7F 7F 01 00 58 00 01 00 00 7F 7F 00 10 00 00 00 00")
RECORD_1 = ip.PoseRecord(1, " ", (16384, -8192, 1000), (32767, 0, 0, 0))
RECORD_2 = ip.PoseRecord(2, "@", (-1, -32767, 256), (0, 32767, 0, 0))
STATUS = ip.StatusRecord(1, 0x3F9, "   ", "2.0")


def test_vector_1_encodes_decodes_and_scales() -> None:
    assert ip.encode_pose(RECORD_1) == VECTOR_1
    (record,) = ip.RecordDecoder().feed(VECTOR_1)
    assert record == RECORD_1
    assert isinstance(record, ip.PoseRecord)
    x, y, z = ip.scaled_position(record)
    assert x == pytest.approx(0.83163, abs=1e-5)
    assert y / 0.0254 == pytest.approx(-16.371, abs=1e-3)
    assert z / 0.0254 == pytest.approx(1.998, abs=1e-3)
    assert ip.scaled_quaternion(record) == (1.0, 0.0, 0.0, 0.0)
    assert record.stylus is None


def test_vector_2_stylus_pressed() -> None:
    assert ip.encode_pose(RECORD_2) == VECTOR_2
    (record,) = ip.RecordDecoder().feed(VECTOR_2)
    assert record == RECORD_2
    assert isinstance(record, ip.PoseRecord)
    assert record.stylus is True


def test_vector_3_stray_sync_bit_rejects_and_resyncs_at_that_byte() -> None:
    broken = VECTOR_1[:9] + b"\x83" + VECTOR_1[10:]
    with pytest.raises(ProtocolError):
        ip.RecordDecoder().decode_one(broken, 0)
    decoder = ip.RecordDecoder()
    assert decoder.feed(broken + VECTOR_2) == [RECORD_2]
    assert decoder.resyncs == 1
    assert decoder.garbage_bytes == 9 + 1 + 10  # up to the stray byte, then the stray byte's record


def test_byte_by_byte_and_status_between_records() -> None:
    stream = VECTOR_1 + ip.encode_status(STATUS) + VECTOR_2
    assert len(ip.encode_status(STATUS)) == ip.STATUS_LENGTH
    decoder = ip.RecordDecoder()
    assert [r for b in stream for r in decoder.feed(bytes([b]))] == [RECORD_1, STATUS, RECORD_2]


def test_garbage_before_inside_and_after() -> None:
    decoder = ip.RecordDecoder()
    stream = b"junk\x81\x82" + VECTOR_1 + VECTOR_2[:7] + b"2xS" + VECTOR_1 + b"\x90\x01"
    assert decoder.feed(stream) == [RECORD_1, RECORD_1]
    assert decoder.resyncs >= 2


def test_pack_and_unpack_are_inverse() -> None:
    logical = bytes(range(0x70, 0x70 + ip.LOGICAL_LENGTH))
    wire = ip.pack_7in8(logical)
    assert len(wire) == ip.WIRE_LENGTH
    assert [b & 0x80 for b in wire[1:]] == [0] * (ip.WIRE_LENGTH - 1)
    assert ip.unpack_7in8(wire, 0, ip.LOGICAL_LENGTH)[1:] == logical[1:]


_INT16 = st.integers(-32768, 32767)


@st.composite
def _records(draw: st.DrawFn) -> ip.Record:
    if draw(st.booleans()):
        return ip.PoseRecord(
            draw(st.sampled_from([1, 2])),
            draw(st.sampled_from([" ", "@", "*"])),
            draw(st.tuples(_INT16, _INT16, _INT16)),
            draw(st.tuples(_INT16, _INT16, _INT16, _INT16)),
        )
    version = draw(st.text(st.characters(min_codepoint=33, max_codepoint=126), max_size=6))
    return ip.StatusRecord(draw(st.sampled_from([1, 2])), draw(st.integers(0, 0xFFF)), "   ", version)


@given(st.lists(_records(), max_size=8), st.lists(st.integers(0, 400), max_size=8))
@settings(max_examples=150)
@pytest.mark.slow
def test_round_trip_and_any_split(records: list[ip.Record], cuts: list[int]) -> None:
    stream = b"".join(ip.encode_record(r) for r in records)
    assert ip.RecordDecoder().feed(stream) == records
    decoder = ip.RecordDecoder()
    points = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    assert [r for a, b in itertools.pairwise(points) for r in decoder.feed(stream[a:b])] == records


@given(st.binary(max_size=100), st.integers(0, 99))
@settings(max_examples=300)
def test_garbage_raises_only_protocol_errors(data: bytes, start: int) -> None:
    if data:
        with contextlib.suppress(ProtocolError):
            ip.RecordDecoder().decode_one(data, start % len(data))


@given(st.binary(max_size=300), _records())
@settings(max_examples=200)
def test_feed_never_raises_and_a_pose_after_garbage_is_found(garbage: bytes, record: ip.Record) -> None:
    decoder = ip.RecordDecoder()
    decoder.feed(garbage)
    decoder.reset()
    if isinstance(record, ip.PoseRecord):
        assert decoder.feed(garbage + ip.encode_record(record))[-1:] == [record]
