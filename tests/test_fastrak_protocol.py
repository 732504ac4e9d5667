"""The FASTRAK protocol module against protocols.md §8.1, whole, byte by byte, in garbage."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from capd.drivers.fastrak import protocol as ft
from capd.errors import ProtocolError


def hexbytes(text: str) -> bytes:
    return bytes.fromhex(text.replace(" ", ""))


ASCII_DEFAULT = hexbytes(
    "30 31 20 20 20 31 32 2E 33 34 20 20 2D 35 2E 36 37 20 20 20 30 2E 30 30 20 20 39 30 2E 30 30 20"
    " 2D 34 35 2E 35 30 20 31 38 30 2E 30 30 0D 0A"
)
ASCII_TOUCHING = b"03 -123.45   5.00 999.99  -0.50   0.00  12.00\r\n"
BINARY_QUAT = hexbytes(
    "30 31 20 00 00 48 41 00 00 50 C0 00 00 00 41 00 00 80 3F 00 00 00 00 00 00 00 00 00 00 00 00 20"
)
BINARY_QUAT_ERR = hexbytes(
    "30 32 41 00 00 C0 BF 00 00 00 40 00 00 F6 41 F3 04 35 3F 00 00 00 00 F3 04 35 3F 00 00 00 00 20"
)
BINARY_DEFAULT = hexbytes("30 31 20 00 00 20 41 00 00 A0 41 00 00 A0 C0 00 00 34 42 00 00 00 00 00 00 B4 C2 0D 0A")
STATION_STATE = hexbytes("32 31 6C 31 30 31 30 0D 0A")

BINARY_QUAT_FORMAT = ft.RecordFormat(binary=True, items=(2, 11, 0))
BINARY_DEFAULT_FORMAT = ft.RecordFormat(binary=True, items=(2, 4, 1))


def decode_all(data: bytes, fmt: ft.RecordFormat | None = None, chunk: int | None = None) -> list[ft.Record]:
    decoder = ft.RecordDecoder(fmt)
    if chunk is None:
        return decoder.feed(data)
    records: list[ft.Record] = []
    for i in range(0, len(data), chunk):
        records += decoder.feed(data[i : i + chunk])
    return records


def test_ascii_default_record_vector_1() -> None:
    assert len(ASCII_DEFAULT) == 47 == ft.RecordFormat().length
    (record,) = decode_all(ASCII_DEFAULT)
    assert record == ft.PoseRecord(1, " ", (12.34, -5.67, 0.0), (90.0, -45.5, 180.0))
    assert ft.encode_pose(record, ft.RecordFormat()) == ASCII_DEFAULT


def test_ascii_fields_that_touch_are_sliced_not_split_vector_2() -> None:
    assert len(ASCII_TOUCHING) == 47
    (record,) = decode_all(ASCII_TOUCHING)
    assert isinstance(record, ft.PoseRecord)
    assert record.station == 3
    assert record.position == (-123.45, 5.0, 999.99)
    assert record.euler == (-0.5, 0.0, 12.0)


def test_binary_quaternion_record_vector_3() -> None:
    (record,) = decode_all(BINARY_QUAT, BINARY_QUAT_FORMAT)
    assert record == ft.PoseRecord(1, " ", (12.5, -3.25, 8.0), quaternion=(1.0, 0.0, 0.0, 0.0))
    assert ft.encode_pose(record, BINARY_QUAT_FORMAT) == BINARY_QUAT


def test_binary_record_with_error_code_vector_4() -> None:
    (record,) = decode_all(BINARY_QUAT_ERR, BINARY_QUAT_FORMAT)
    assert isinstance(record, ft.PoseRecord)
    assert (record.station, record.error, record.position) == (2, "A", (-1.5, 2.0, 30.75))
    assert record.quaternion == pytest.approx((0.7071068, 0.0, 0.7071068, 0.0), abs=1e-7)


def test_binary_default_list_vector_5() -> None:
    assert BINARY_DEFAULT_FORMAT.length == 29
    (record,) = decode_all(BINARY_DEFAULT, BINARY_DEFAULT_FORMAT)
    assert record == ft.PoseRecord(1, " ", (10.0, 20.0, -5.0), (45.0, 0.0, -90.0))


def test_station_state_and_status_replies_vector_6() -> None:
    assert decode_all(STATION_STATE) == [ft.StationStateRecord(1, (True, False, True, False))]
    status = ft.encode_status(ft.StatusRecord(1, 0x3F1))
    assert len(status) == ft.STATUS_LENGTH and status[2:6] == b"S3F1" and status.endswith(b"\r\n")
    (decoded,) = decode_all(status)
    assert isinstance(decoded, ft.StatusRecord)
    assert decoded.binary and not decoded.metric and not decoded.continuous


def test_output_list_readback_and_error_records_round_trip() -> None:
    readback = ft.OutputListRecord(2, (2, 11, 1))
    assert ft.encode_output_list(readback) == b"22O 211 1\r\n"
    assert decode_all(ft.encode_output_list(readback)) == [readback]
    error = ft.ErrorRecord("Z1,2", -99)
    assert decode_all(ft.encode_error(error)) == [error]


@pytest.mark.parametrize(
    ("data", "fmt"),
    [
        (ASCII_DEFAULT + ASCII_TOUCHING, None),
        (BINARY_QUAT + BINARY_QUAT_ERR, BINARY_QUAT_FORMAT),
        (BINARY_DEFAULT * 3, BINARY_DEFAULT_FORMAT),
    ],
)
def test_byte_by_byte_gives_the_same_records(data: bytes, fmt: ft.RecordFormat | None) -> None:
    assert decode_all(data, fmt, chunk=1) == decode_all(data, fmt)
    assert len(decode_all(data, fmt)) >= 2


def test_garbage_before_inside_and_after_records_is_skipped_and_counted() -> None:
    decoder = ft.RecordDecoder(BINARY_QUAT_FORMAT)
    torn = BINARY_QUAT[:13]  # a record cut off mid-float, as a dropped cable leaves it
    stream = b"\xff\x00junk0" + BINARY_QUAT + torn + BINARY_QUAT_ERR + b"0\x31" + b"\xfe" * 5 + BINARY_QUAT
    records = decoder.feed(stream) + decoder.feed(b"\x00" * 40)
    assert [r.station for r in records if isinstance(r, ft.PoseRecord)] == [1, 2, 1]
    assert decoder.garbage_bytes > 0
    assert decoder.resyncs >= 3


def test_a_zero_byte_inside_floats_does_not_fool_resync() -> None:
    # Float bytes can equal '0' (0x30); a record must not be decoded from the middle of another.
    record = ft.PoseRecord(1, " ", (0.5, 11.0, 176.0), quaternion=(1.0, 0.0, 0.0, 0.0))
    data = ft.encode_pose(record, BINARY_QUAT_FORMAT)
    assert decode_all(b"\x30" + data[1:] + data, BINARY_QUAT_FORMAT)[-1] == record


def test_commands_encode_and_decode() -> None:
    commands = [
        ft.Command("c"),
        ft.output_list_command(1, (2, 11, 1)),
        ft.station_on_command(3, True),
        ft.Command("f"),
        ft.Command("S"),
        ft.Command("C"),
    ]
    wire = b"".join(ft.encode_command(c) for c in commands)
    assert wire == b"cO1,2,11,1\rl3,1\rfSC"
    assert ft.CommandDecoder().feed(wire) == commands
    # Shell scripts end commands with LF: a simulator accepts that too.
    assert ft.CommandDecoder().feed(b"O1,2,4,1\n") == [ft.Command("O", ("1", "2", "4", "1"))]


floats = st.floats(-500, 500, allow_nan=False, width=32)
positions = st.tuples(floats, floats, floats)
unit_quaternions = (
    st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1))
    .filter(lambda q: sum(v * v for v in q) > 0.1)
    .map(lambda q: tuple(v / sum(x * x for x in q) ** 0.5 for v in q))
)


def binary_record(
    station: int, error: str, position: tuple[float, float, float], q: tuple[float, float, float, float]
) -> ft.PoseRecord:
    """A record whose values survive float32 exactly, as a binary record's do."""
    w, x, y, z = (float(np.float32(v)) for v in q)
    return ft.PoseRecord(station, error, position, quaternion=(w, x, y, z))


binary_records = st.builds(binary_record, st.integers(1, 16), st.sampled_from(" ABz"), positions, unit_quaternions)


@given(st.lists(binary_records, min_size=1, max_size=6), st.lists(st.integers(1, 40), max_size=8))
def test_round_trip_and_any_split_give_the_same_records(records: list[ft.PoseRecord], cuts: list[int]) -> None:
    fmt = ft.RecordFormat(binary=True, items=(2, 11, 1))
    data = b"".join(ft.encode_pose(r, fmt) for r in records)
    assert decode_all(data, fmt) == records
    decoder = ft.RecordDecoder(fmt)
    decoded: list[ft.Record] = []
    position = 0
    for cut in [*cuts, len(data)]:
        decoded += decoder.feed(data[position : position + cut])
        position += cut
    decoded += decoder.feed(data[position:])
    assert decoded == records


@given(st.binary(max_size=300))
def test_garbage_raises_only_protocol_error_and_feed_never_raises(garbage: bytes) -> None:
    decoder = ft.RecordDecoder(ft.RecordFormat(binary=True, items=(2, 11, 1)))
    for start in range(len(garbage)):
        with contextlib.suppress(ProtocolError):
            decoder.decode_one(garbage, start)
    decoder.feed(garbage)
    # And a good record after any garbage is still found.
    good = ft.PoseRecord(4, " ", (1.0, 2.0, 3.0), quaternion=(1.0, 0.0, 0.0, 0.0))
    records = decoder.feed(b"\r\n" + ft.encode_pose(good, decoder.default_format))
    assert records[-1:] == [good] or any(r == good for r in records)


def test_a_burst_with_a_bad_record_inside_decodes_like_one_record_at_a_time() -> None:
    fmt = ft.RecordFormat(binary=True, items=(2, 11, 1))
    good = [ft.PoseRecord(s, " ", (float(s), -2.5, 0.25), quaternion=(1.0, 0.0, 0.0, 0.0)) for s in range(1, 17)]
    bad = bytearray(ft.encode_pose(good[0], fmt))
    bad[15:19] = b"\x00\x00\xc0\x7f"  # a NaN where the quaternion's w is: garbage that looks like a record
    stream = (
        b"".join(ft.encode_pose(r, fmt) for r in good[:8])
        + bytes(bad)
        + b"".join(ft.encode_pose(r, fmt) for r in good[8:])
    )
    burst = ft.RecordDecoder(fmt)
    records = burst.feed(stream)
    assert records == good
    assert burst.garbage_bytes == len(bad)
    one_at_a_time = decode_all(stream, fmt, chunk=1)
    assert one_at_a_time == good
