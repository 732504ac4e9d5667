"""Tests of the Flock of Birds protocol module against protocols.md §8.4, with hypothesis properties."""

from __future__ import annotations

import contextlib
import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from capd import quat
from capd.drivers.flock import protocol as fp
from capd.errors import ProtocolError

WORDS_1 = (8192, -4096, 1024, 16384, -8192, 32764)
VECTOR_1 = bytes.fromhex("80 10 00 78 00 02 00 20 00 70 7F 3F")
VECTOR_4 = bytes.fromhex("80 08 00 04 00 7C 20 2D 00 00 20 2D 00 00 03")


def test_command_vectors() -> None:
    assert fp.encode_command(fp.change(fp.P_AUTOCONFIG, b"\x04")) == bytes.fromhex("50 32 04")
    assert fp.encode_command(fp.change(fp.P_GROUP_MODE, b"\x01")) == bytes.fromhex("50 23 01")
    assert fp.encode_command(fp.Command(fp.FORMAT_POSITION_QUATERNION, address=2)) == bytes.fromhex("F2 5D")
    assert fp.encode_command(fp.hemisphere("lower", 2)) == bytes.fromhex("F2 4C 0C 00")
    assert fp.encode_command(fp.examine(fp.P_SYSTEM_STATUS)) == bytes.fromhex("4F 24")
    assert fp.encode_command(fp.Command(fp.STREAM)) == b"\x40"
    assert fp.encode_command(fp.Command(fp.POINT)) == b"\x42"
    assert fp.encode_command(fp.Command(fp.SLEEP)) == b"\x47"
    assert fp.EXAMINE_LENGTHS[fp.P_SYSTEM_STATUS] == 14
    assert fp.encode_command(fp.Command(fp.POINT, address=20)) == bytes.fromhex("E4 42")


def test_system_status_vector_unit_bits() -> None:
    status = bytes.fromhex("D1 E0 E0 E0 00 00 00 00 00 00 00 00 00 00")
    assert status[0] & (fp.UNIT_ACCESSIBLE | fp.UNIT_RUNNING | fp.UNIT_ERT) == 0xD0
    assert all(b & fp.UNIT_SENSOR and b & fp.UNIT_RUNNING for b in status[1:4])


def test_vector_1_standalone_position_angles() -> None:
    record = fp.BirdRecord(fp.FORMAT_POSITION_ANGLES, WORDS_1)
    assert fp.encode_record(record) == VECTOR_1
    (decoded,) = fp.RecordDecoder(fp.FORMAT_POSITION_ANGLES).feed(VECTOR_1)
    assert decoded == record
    assert decoded.position_in(36.0) == (9.0, -4.5, 1.125)
    azimuth, elevation, roll = decoded.angles_deg or (0, 0, 0)
    assert (azimuth, elevation) == (90.0, -45.0)
    assert roll == pytest.approx(179.978, abs=1e-3)


def test_vector_2_group_mode_address() -> None:
    decoder = fp.RecordDecoder(fp.FORMAT_POSITION_ANGLES, group_mode=True)
    (decoded,) = decoder.feed(VECTOR_1 + b"\x02")
    assert decoded == fp.BirdRecord(fp.FORMAT_POSITION_ANGLES, WORDS_1, None, 2)


def test_vector_3_button_and_group_mode() -> None:
    decoder = fp.RecordDecoder(fp.FORMAT_POSITION_ANGLES, button_mode=True, group_mode=True)
    (decoded,) = decoder.feed(VECTOR_1 + b"\x10\x02")
    assert (decoded.button, decoded.address) == (0x10, 2)
    assert fp.BUTTONS[0x10] == "left"
    assert fp.encode_record(decoded) == VECTOR_1 + b"\x10\x02"


def test_vector_4_position_quaternion_group() -> None:
    record = fp.BirdRecord(fp.FORMAT_POSITION_QUATERNION, (4096, 2048, -2048, 23168, 0, 23168, 0), None, 3)
    assert fp.encode_record(record) == VECTOR_4
    (decoded,) = fp.RecordDecoder(fp.FORMAT_POSITION_QUATERNION, group_mode=True).feed(VECTOR_4)
    assert decoded == record
    assert decoded.position_in(36.0) == (4.5, 2.25, -2.25)
    q0, q1, q2, q3 = decoded.quaternion or (0, 0, 0, 0)
    assert (q0, q1, q2, q3) == pytest.approx((0.70703, 0, 0.70703, 0), abs=1e-5)


def test_vector_5_phase_error_restarts_at_the_byte() -> None:
    broken = VECTOR_1[:5] + b"\x82" + VECTOR_1[6:]
    with pytest.raises(ProtocolError):
        fp.RecordDecoder().decode_one(broken, 0)
    decoder = fp.RecordDecoder()
    # The record restarting at byte 5 takes 7 bytes of the broken one and 5 of the next; that
    # next record's phasing bit rejects it too, and the next record then decodes whole.
    assert decoder.feed(broken + VECTOR_1) == [fp.BirdRecord(fp.FORMAT_POSITION_ANGLES, WORDS_1)]
    assert decoder.garbage_bytes == len(broken)


def test_matrix_formats_byte_by_byte() -> None:
    words = tuple(range(-32768, 32764, 32768 // 6))[:12]
    words = tuple(w & ~3 for w in words)
    record = fp.BirdRecord(fp.FORMAT_POSITION_MATRIX, words)
    decoder = fp.RecordDecoder(fp.FORMAT_POSITION_MATRIX)
    stream = fp.encode_record(record) * 2
    assert [r for b in stream for r in decoder.feed(bytes([b]))] == [record, record]
    assert record.matrix == tuple(w / 32768 for w in words[3:])
    assert record.quaternion is None


def test_measurement_rate() -> None:
    assert fp.measurement_rate_hz(20, 5862) == pytest.approx(103.3, abs=0.1)


@pytest.mark.parametrize(
    ("wire", "expected"),
    [
        (b"\x42", [fp.Command(fp.POINT)]),
        (bytes.fromhex("50 32 04 50 23 01"), [fp.change(50, b"\x04"), fp.change(35, b"\x01")]),
        (bytes.fromhex("F2 5D F2 4C 0C 00"), [fp.Command(0x5D, address=2), fp.hemisphere("lower", 2)]),
        (bytes.fromhex("4F 24 E4 42"), [fp.examine(36), fp.Command(fp.POINT, address=20)]),
    ],
)
def test_command_decoder_whole_and_byte_by_byte(wire: bytes, expected: list[fp.Command]) -> None:
    assert fp.CommandDecoder().feed(wire) == expected
    decoder = fp.CommandDecoder()
    assert [c for b in wire for c in decoder.feed(bytes([b]))] == expected


def test_examine_words_are_plain_little_endian() -> None:
    assert fp.decode_word(fp.encode_word(0xC021)) == 0xC021


_WORD = st.integers(-8192, 8190).map(lambda v: v * 4)


@st.composite
def _stream_settings(draw: st.DrawFn) -> tuple[int, bool, bool]:
    return draw(st.sampled_from(sorted(fp.LAYOUTS))), draw(st.booleans()), draw(st.booleans())


@st.composite
def _records(draw: st.DrawFn, fmt: int, button: bool, group: bool) -> fp.BirdRecord:
    words = tuple(draw(_WORD) for _ in range(fp.LAYOUTS[fmt].words))
    return fp.BirdRecord(
        fmt,
        words,
        draw(st.sampled_from(sorted(fp.BUTTONS))) if button else None,
        draw(st.integers(1, 30)) if group else None,
    )


@given(st.data(), _stream_settings(), st.lists(st.integers(0, 500), max_size=8))
@settings(max_examples=150)
@pytest.mark.slow
def test_round_trip_and_any_split(data: st.DataObject, config: tuple[int, bool, bool], cuts: list[int]) -> None:
    fmt, button, group = config
    records = data.draw(st.lists(_records(fmt, button, group), max_size=8))
    stream = b"".join(fp.encode_record(r) for r in records)
    assert fp.RecordDecoder(fmt, button_mode=button, group_mode=group).feed(stream) == records
    decoder = fp.RecordDecoder(fmt, button_mode=button, group_mode=group)
    points = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    assert [r for a, b in itertools.pairwise(points) for r in decoder.feed(stream[a:b])] == records


@given(st.binary(max_size=60), st.integers(0, 59), _stream_settings())
@settings(max_examples=300)
@pytest.mark.slow
def test_garbage_raises_only_protocol_errors(data: bytes, start: int, config: tuple[int, bool, bool]) -> None:
    fmt, button, group = config
    if data:
        with contextlib.suppress(ProtocolError):
            fp.RecordDecoder(fmt, button_mode=button, group_mode=group).decode_one(data, start % len(data))


@given(st.data(), st.binary(max_size=200), _stream_settings())
@settings(max_examples=200)
@pytest.mark.slow
def test_a_record_after_any_garbage_is_found(
    data: st.DataObject, garbage: bytes, config: tuple[int, bool, bool]
) -> None:
    fmt, button, group = config
    record = data.draw(_records(fmt, button, group))
    decoder = fp.RecordDecoder(fmt, button_mode=button, group_mode=group)
    assert decoder.feed(garbage + fp.encode_record(record))[-1:] == [record]


@given(st.binary(max_size=40))
def test_command_decoder_never_raises(data: bytes) -> None:
    fp.CommandDecoder().feed(data)


@given(st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: sum(v * v for v in q) > 0.01))
def test_the_matrix_convention_is_scipys_rotation_matrix_row_by_row(values: tuple[float, ...]) -> None:
    norm = sum(v * v for v in values) ** 0.5
    x, y, z, w = (v / norm for v in values)
    matrix = quat.to_matrix((x, y, z, w))
    assert matrix == pytest.approx(tuple(Rotation.from_quat([x, y, z, w]).as_matrix().flatten()), abs=1e-9)
    back = quat.normalized(quat.from_matrix(matrix))
    assert quat.angle_between_degrees(back, (x, y, z, w)) < 1e-5
