"""Tests of the Liberty/Patriot protocol module against protocols.md §8.3, with hypothesis properties."""

from __future__ import annotations

import contextlib
import itertools
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from capd.drivers.liberty import protocol as lp
from capd.errors import ProtocolError

VECTOR_1 = bytes.fromhex(
    "4C 59 01 43 00 00 21 00 00 00 80 3F 00 00 00 40 00 00 40 40 00 00 80 3F"
    " 00 00 00 00 00 00 00 00 00 00 00 00 D2 04 00 00 20"
)
VECTOR_2 = bytes.fromhex("4C 59 00 15 00 00 04 00 05 00 05 00")
VECTOR_3 = bytes.fromhex(
    "50 41 02 50 00 00 1A 00 00 00 20 C1 00 00 B0 40 00 00 A2 41 00 00 B4 42 00 00 F0 C1 00 00 00 00 0D 0A"
)
LIST_1 = (lp.ITEM_POSITION, lp.ITEM_QUATERNION, lp.ITEM_TIMESTAMP, lp.ITEM_SPACE)
RECORD_1 = lp.PnoRecord(
    1, b"LY", ord("C"), 0, position=(1.0, 2.0, 3.0), quaternion=(1.0, 0.0, 0.0, 0.0), timestamp_ms=1234
)
RECORD_3 = lp.PnoRecord(2, b"PA", ord("P"), 0, position=(-10.0, 5.5, 20.25), euler=(90.0, -30.0, 0.0))


def _decoder(items: tuple[int, ...] = LIST_1) -> lp.RecordDecoder:
    decoder = lp.RecordDecoder()
    decoder.set_output_list(items)
    return decoder


def test_vector_1_liberty_position_quaternion_timestamp() -> None:
    assert lp.encode_pno(RECORD_1, LIST_1) == VECTOR_1
    assert _decoder().feed(VECTOR_1) == [RECORD_1]


def test_vector_2_station_map() -> None:
    record = lp.StationMapRecord(detected=0b101, active=0b101)
    assert lp.encode_station_map(record) == VECTOR_2
    (decoded,) = _decoder().feed(VECTOR_2)
    assert decoded == record
    assert isinstance(decoded, lp.StationMapRecord)
    assert decoded.stations == [1, 3]


def test_vector_3_patriot_default_list() -> None:
    assert lp.encode_pno(RECORD_3, lp.DEFAULT_OUTPUT_LIST) == VECTOR_3
    assert _decoder(lp.DEFAULT_OUTPUT_LIST).feed(VECTOR_3) == [RECORD_3]


def test_vector_4_error_byte_space_is_no_error_and_letter_is_kept_with_data() -> None:
    spaced = VECTOR_1[:4] + b"\x20" + VECTOR_1[5:]
    (record,) = _decoder().feed(spaced)
    assert isinstance(record, lp.PnoRecord)
    assert not record.has_error
    failed = VECTOR_1[:4] + b"c" + VECTOR_1[5:]
    (record,) = _decoder().feed(failed)
    assert isinstance(record, lp.PnoRecord)
    assert record.has_error
    assert record.error == ord("c")
    assert record.position == (1.0, 2.0, 3.0)


def test_byte_by_byte_gives_the_same_records() -> None:
    decoder = _decoder()
    stream = VECTOR_1 + VECTOR_2 + VECTOR_1
    records = [r for b in stream for r in decoder.feed(bytes([b]))]
    assert records == [RECORD_1, lp.StationMapRecord(5, 5), RECORD_1]


def test_garbage_before_inside_and_after_records() -> None:
    decoder = _decoder()
    torn = VECTOR_1[:20]
    stream = b"LYxx\x00\xff garbage" + VECTOR_1 + torn + VECTOR_1 + b"LY\x01C" + VECTOR_1 + b"\x00LY"
    records = decoder.feed(stream)
    assert records == [RECORD_1, RECORD_1, RECORD_1]
    assert decoder.garbage_bytes > 0
    assert decoder.resyncs >= 3


def test_size_field_must_match_the_configured_list() -> None:
    decoder = _decoder(lp.DEFAULT_OUTPUT_LIST)
    assert decoder.feed(VECTOR_1) == []
    assert decoder.garbage_bytes == len(VECTOR_1)


def test_per_station_lists() -> None:
    decoder = _decoder(LIST_1)
    decoder.set_output_list(lp.DEFAULT_OUTPUT_LIST, [2])
    assert decoder.feed(VECTOR_1 + VECTOR_3) == [RECORD_1, RECORD_3]


def test_identity_and_refusal_frames() -> None:
    identity = lp.IdentityRecord(16, 1, "Liberty 240/16 capd\r\n")
    refusal = lp.ReplyRecord(0, ord("O"), lp.ERROR_INVALID_PARAMETER, b"bad item 13", b"PA")
    stream = lp.encode_identity(identity) + lp.encode_reply(refusal)
    assert _decoder().feed(stream) == [identity, refusal]
    assert refusal.message == "bad item 13"


def test_patriot_only_decoder_rejects_liberty_frames() -> None:
    decoder = lp.RecordDecoder(preambles=frozenset({lp.PREAMBLES["patriot"]}))
    assert decoder.feed(VECTOR_2) == []
    assert decoder.feed(VECTOR_3) == [RECORD_3]


@pytest.mark.parametrize("offset", [8, 20, 32], ids=["position", "quaternion", "quaternion-z"])
@pytest.mark.parametrize("value", [float("nan"), float("inf"), 3e9])
def test_impossible_values_are_rejected(offset: int, value: float) -> None:
    bad = VECTOR_1[:offset] + struct.pack("<f", value) + VECTOR_1[offset + 4 :]
    with pytest.raises(ProtocolError):
        _decoder().decode_one(bad, 0)


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (b"F1\r", [lp.Command("F", ("1",))]),
        (b"O*,2,7,8,9,0\r", [lp.Command("O", ("*", "2", "7", "8", "9", "0"))]),
        (b"\rp\r", [lp.Command("P")]),
        (b"c\r", [lp.Command("C")]),
        (b"\x150\r\x16\r", [lp.Command("\x15", ("0",)), lp.Command("\x16")]),
        (b"@b0\r", [lp.Command("@B", ("0",))]),
        (b"h1,0,0,1\n", [lp.Command("H", ("1", "0", "0", "1"))]),
    ],
)
def test_command_decoder(data: bytes, expected: list[lp.Command]) -> None:
    assert lp.CommandDecoder().feed(data) == expected


def test_command_encoding_round_trips_through_the_unit_side() -> None:
    commands = [
        lp.Command("F", ("1",)),
        lp.output_list_command(None, LIST_1),
        lp.hemisphere_command(2, (0.0, 0.0, 1.0)),
        lp.Command("P"),
        lp.Command(lp.WHOAMI),
        lp.Command("C"),
    ]
    wire = b"".join(lp.encode_command(c) for c in commands)
    assert lp.CommandDecoder().feed(wire) == commands


# ------------------------------------------------------------------------------ properties

_FLOAT32 = st.floats(-500, 500, width=32, allow_nan=False)
_VEC3 = st.tuples(_FLOAT32, _FLOAT32, _FLOAT32)
_U32 = st.integers(0, 2**32 - 1)


@st.composite
def _unit_quaternions(draw: st.DrawFn) -> tuple[float, float, float, float]:
    values = draw(st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: sum(v * v for v in q) > 0.1))
    norm = sum(v * v for v in values) ** 0.5
    w, x, y, z = (struct.unpack("<f", struct.pack("<f", v / norm))[0] for v in values)
    return (w, x, y, z)


_LIST = (
    lp.ITEM_POSITION,
    lp.ITEM_EULER,
    lp.ITEM_MATRIX,
    lp.ITEM_QUATERNION,
    lp.ITEM_TIMESTAMP,
    lp.ITEM_FRAME_COUNT,
    lp.ITEM_DISTORTION,
    lp.ITEM_CRLF,
)


@st.composite
def _records(draw: st.DrawFn) -> lp.Record:
    kind = draw(st.sampled_from(["pno", "map", "identity", "reply"]))
    preamble = draw(st.sampled_from(list(lp.PREAMBLES.values())))
    if kind == "pno":
        return lp.PnoRecord(
            station=draw(st.integers(1, 16)),
            preamble=preamble,
            command=draw(st.sampled_from(sorted(lp.PNO_COMMANDS))),
            error=draw(st.sampled_from([0, 0x20, ord("c"), ord("I")])),
            position=draw(_VEC3),
            euler=draw(_VEC3),
            matrix=draw(st.tuples(*[_FLOAT32] * 9)),
            quaternion=draw(_unit_quaternions()),
            timestamp_ms=draw(_U32),
            frame_count=draw(_U32),
            distortion=draw(_U32),
        )
    if kind == "map":
        return lp.StationMapRecord(draw(st.integers(0, 0xFFFF)), draw(st.integers(0, 0xFFFF)), preamble)
    if kind == "identity":
        banner = draw(st.text(st.characters(min_codepoint=32, max_codepoint=126), max_size=60))
        return lp.IdentityRecord(draw(st.integers(0, 255)), draw(st.integers(0, 255)), banner, preamble)
    command = draw(st.integers(0x21, 0x7E).filter(lambda c: c not in lp.PNO_COMMANDS))
    error = draw(st.sampled_from([0, 0x20, lp.ERROR_INVALID_COMMAND, lp.ERROR_INVALID_STATION]))
    return lp.ReplyRecord(draw(st.integers(0, 16)), command, error, draw(st.binary(max_size=40)), preamble)


@given(st.lists(_records(), max_size=6), st.lists(st.integers(0, 2000), max_size=6))
@settings(max_examples=150)
def test_round_trip_and_any_split(records: list[lp.Record], cuts: list[int]) -> None:
    stream = b"".join(lp.encode_record(r, _LIST) for r in records)
    assert _decoder(_LIST).feed(stream) == records
    decoder = _decoder(_LIST)
    points = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    pieces = [stream[a:b] for a, b in itertools.pairwise(points)]
    assert [r for piece in pieces for r in decoder.feed(piece)] == records


@given(st.binary(max_size=300), st.integers(0, 299))
@settings(max_examples=300)
def test_garbage_raises_only_protocol_errors(data: bytes, start: int) -> None:
    if not data:
        return
    with contextlib.suppress(ProtocolError):
        lp.RecordDecoder().decode_one(data, start % len(data))


@given(st.binary(max_size=400), _records())
@settings(max_examples=200)
def test_feed_never_raises_and_finds_a_record_after_garbage(garbage: bytes, record: lp.Record) -> None:
    decoder = _decoder(_LIST)
    decoder.feed(garbage)
    decoder.feed(lp.encode_record(record, _LIST))
    without_preambles = bytes(b for b in garbage if b not in b"LP")
    decoder.reset()
    assert decoder.feed(without_preambles + lp.encode_record(record, _LIST)) == [record]
