"""Tests of the Wii Remote protocol module against protocols.md §8.5, round trips and garbage."""

from __future__ import annotations

import contextlib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from capd.drivers.wiimote import protocol as wii
from capd.errors import ProtocolError


def test_ir_init_writes_match_the_vectors() -> None:
    sequence = [wii.encode_output(r) for r in wii.ir_enable_sequence(wii.IR_EXTENDED, "3")]
    assert sequence[0] == bytes.fromhex("1306")
    assert sequence[1] == bytes.fromhex("1a06")
    assert sequence[2] == bytes.fromhex("16 04 B0 00 30 01 01").ljust(22, b"\0")
    assert sequence[3] == bytes.fromhex("16 04 B0 00 00 09 02 00 00 71 01 00 AA 00 64 00 00 00 00 00 00 00")
    assert sequence[4] == bytes.fromhex("1604b0001a026303").ljust(22, b"\0")
    assert sequence[5] == bytes.fromhex("1604b000330103").ljust(22, b"\0")
    assert sequence[6] == bytes.fromhex("1604b000300108").ljust(22, b"\0")
    assert all(len(w) == 22 for w in sequence[2:])
    assert wii.encode_output(wii.SetReportMode(0x33)) == bytes.fromhex("120433")
    assert wii.encode_output(wii.IrPixelClock(True, ack=False)) == bytes.fromhex("1304")
    assert wii.encode_output(wii.IrLogic(True, ack=False)) == bytes.fromhex("1a04")
    assert wii.decode_input(bytes.fromhex("2200001600")) == wii.Ack(0, 0x16, 0)


def test_report_33_one_blob_at_the_centre() -> None:
    report = wii.decode_input(bytes.fromhex("330000808080008063ffffffffffffffffff"))
    assert isinstance(report, wii.IrReport)
    assert report.dots == (wii.Dot(512, 384, 3), None, None, None)
    assert report.accel == (512, 512, 512)


def test_report_36_basic_ir_and_up_button() -> None:
    data = bytes.fromhex("36 08 00 64 C8 0B E8 BC FF FF FF FF FF 00 00 00 00 00 00 00 00 00")
    report = wii.decode_input(data)
    assert isinstance(report, wii.IrReport)
    assert report.dots == (wii.Dot(100, 200), wii.Dot(1000, 700), None, None)
    assert report.buttons == 0x0800  # byte 0 = 0x08: Up


def test_report_37_edge_dot_is_visible_and_accel_bits() -> None:
    report = wii.decode_input(bytes.fromhex("37 60 60 80 80 9A 00 00 0B FF FF FF FF FF FF FF 00 00 00 00 00 00"))
    assert isinstance(report, wii.IrReport)
    assert report.dots[:2] == (wii.Dot(0, 0), wii.Dot(1023, 767))
    assert report.accel == (515, 514, 618)
    assert report.buttons == 0


def test_status_report() -> None:
    report = wii.decode_input(bytes.fromhex("200000180000c8"))
    assert report == wii.StatusReport(0, 0x18, 0xC8)
    assert isinstance(report, wii.StatusReport)
    assert report.ir_on


coordinate = st.integers(0, 1023)
row = st.integers(0, 766)  # 767 is the last visible row; 1023 means empty
buttons = st.integers(0, 0xFFFF).map(lambda b: b & wii.BUTTON_MASK)
accel = st.tuples(
    st.integers(0, 1023), st.integers(0, 511).map(lambda v: 2 * v), st.integers(0, 511).map(lambda v: 2 * v)
)
basic_dot = st.none() | st.builds(wii.Dot, coordinate, row)
extended_dot = st.none() | st.builds(wii.Dot, coordinate, row, st.integers(0, 15))
full_dot = st.none() | st.builds(
    wii.Dot, coordinate, row, st.integers(0, 15), st.tuples(*[st.integers(0, 127)] * 4), st.integers(0, 255)
)
reports = st.one_of(
    st.builds(wii.IrReport, st.just(0x33), buttons, st.tuples(*[extended_dot] * 4), accel),
    st.builds(wii.IrReport, st.just(0x37), buttons, st.tuples(*[basic_dot] * 4), accel, st.none(),
              st.binary(min_size=6, max_size=6)),
    st.builds(wii.IrReport, st.just(0x36), buttons, st.tuples(*[basic_dot] * 4), st.none(), st.none(),
              st.binary(min_size=9, max_size=9)),
    st.builds(wii.IrReport, st.sampled_from([0x3E, 0x3F]), buttons, st.tuples(full_dot, full_dot), st.none(),
              st.integers(0, 255)),
    st.builds(wii.StatusReport, buttons, st.integers(0, 255), st.integers(0, 255)),
    st.builds(wii.Ack, buttons, st.sampled_from(sorted(wii.OUTPUT_LENGTHS)), st.integers(0, 15)),
    st.builds(wii.ReadReply, buttons, st.integers(1, 16), st.integers(0, 15), st.integers(0, 0xFFFF),
              st.binary(min_size=16, max_size=16)),
)  # fmt: skip


@given(reports)
def test_input_round_trip(report: wii.InputReport) -> None:
    data = wii.encode_input(report)
    assert len(data) == wii.INPUT_LENGTHS[data[0]]
    assert wii.decode_input(data) == report


@given(st.lists(reports, min_size=1, max_size=6), st.data())
def test_any_split_gives_the_same_reports(records: list[wii.InputReport], data: st.DataObject) -> None:
    stream = b"".join(wii.encode_input(r) for r in records)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=8)))
    decoder = wii.InputDecoder()
    found = []
    for start, end in zip([0, *cuts], [*cuts, len(stream)], strict=True):
        found += decoder.feed(stream[start:end])
    assert found == records


def test_byte_by_byte() -> None:
    stream = bytes.fromhex("330000808080008063ffffffffffffffffff") + bytes.fromhex("200000180000c8")
    decoder = wii.InputDecoder()
    found = [r for b in stream for r in decoder.feed(bytes([b]))]
    assert len(found) == 2
    assert isinstance(found[1], wii.StatusReport)


@given(st.binary(max_size=64), reports)
def test_garbage_then_a_report_resyncs(garbage: bytes, report: wii.InputReport) -> None:
    decoder = wii.InputDecoder()
    decoder.feed(garbage)  # never raises
    decoder.reset()
    assert decoder.feed(wii.encode_input(report)) == [report]


@given(st.binary(max_size=40))
def test_decode_input_raises_only_protocol_errors(data: bytes) -> None:
    with contextlib.suppress(ProtocolError):
        wii.decode_input(data)


outputs = st.one_of(
    st.builds(wii.SetLeds, st.integers(0, 15), st.booleans()),
    st.builds(wii.SetReportMode, st.sampled_from([0x33, 0x36, 0x37, 0x3E]), st.booleans(), st.booleans()),
    st.builds(wii.IrPixelClock, st.booleans(), st.booleans(), st.booleans()),
    st.builds(wii.IrLogic, st.booleans(), st.booleans(), st.booleans()),
    st.builds(wii.StatusRequest, st.booleans()),
    st.builds(wii.WriteMemory, st.integers(0, 0xFFFFFF), st.binary(min_size=1, max_size=16), st.booleans(),
              st.booleans()),
    st.builds(wii.ReadMemory, st.integers(0, 0xFFFFFF), st.integers(0, 0xFFFF), st.booleans(), st.booleans()),
)  # fmt: skip


@given(outputs, st.integers(0, 20))
def test_output_round_trip_with_padding(report: wii.OutputReport, padding: int) -> None:
    data = wii.encode_output(report)
    assert wii.decode_output(data + bytes(padding)) == report
    with pytest.raises(ProtocolError):
        wii.decode_output(data[:-1])
