"""Tests of the TrackIR protocol module against protocols.md §8.6, round trips, garbage, blobs."""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from capd.drivers.trackir import protocol as tir
from capd.errors import ProtocolError


def test_status_reply_vector() -> None:
    assert bytes.fromhex("1D") == tir.GET_STATUS
    status = tir.decode_packet(bytes.fromhex("07 20 00 01 AB CD 02"))
    assert status == tir.Status(firmware_loaded=True, checksum=0xABCD, config_state=tir.CONFIG_READY)
    assert tir.encode_status(tir.Status(True, 0xABCD, 2)) == bytes.fromhex("07 20 00 01 AB CD 02")


def test_start_sequence_fragments() -> None:
    assert bytes.fromhex("14 01") == tir.VIDEO_OFF
    assert bytes.fromhex("12") == tir.FIFO_FLUSH
    assert bytes.fromhex("14 00") == tir.VIDEO_ON
    assert tir.decode_command(tir.VIDEO_ON) == tir.Command(0x14, b"\x00")
    assert tir.decode_command(tir.leds_command(0x20, 0x20)) == tir.Command(0x10, b"\x20\x20")


def test_tir5_header_and_length_vector() -> None:
    stripes = (tir.Stripe(100, 300, 303, 10, 40), tir.Stripe(101, 299, 304, 20, 60))
    data = tir.encode_frame(tir.Frame.from_stripes(0x12, tir.SUBTYPE_STRIPES8, stripes))
    assert data[:4] == bytes.fromhex("12 10 05 AD")
    assert len(data) == 24
    assert data[-4:] == bytes.fromhex("00 00 00 10")
    assert tir.decode_packet(data) == tir.Frame.from_stripes(0x12, tir.SUBTYPE_STRIPES8, stripes)


def test_bad_header_or_length_is_refused() -> None:
    data = bytearray(tir.encode_frame(tir.Frame.from_stripes(3, tir.SUBTYPE_STRIPES8, [tir.Stripe(1, 2, 3, 1, 9)])))
    data[3] ^= 1
    with pytest.raises(ProtocolError, match="XOR"):
        tir.decode_packet(bytes(data))
    data[3] ^= 1
    with pytest.raises(ProtocolError, match="payload"):
        tir.decode_packet(bytes(data) + b"\0")


def test_tir4_packet_ends_at_a_zero_word() -> None:
    stripes = [tir.Stripe.uniform(300, 600, 610), tir.Stripe.uniform(301, 599, 611)]
    body = b"".join(tir._encode_stripe4(s) for s in stripes) + b"\0\0\0\0" + b"\x05\x06\x07\x00"
    packet = bytes([2 + len(body), tir.PACKET_TIR4]) + body
    frame = tir.decode_packet(packet)
    assert isinstance(frame, tir.Frame)
    assert list(frame.stripes) == stripes


line = st.integers(0, 479)
stripe8 = st.builds(
    lambda row, start, count, x_sum, weight: tir.Stripe(row, start, start + count - 1, x_sum, weight),
    line, st.integers(0, 600), st.integers(1, 40), st.integers(0, 0xFFFFF), st.integers(1, 0x7FFF),
)  # fmt: skip
stripe4 = st.builds(  # line 0 would allow the all-zero word that ends a TIR4 frame
    lambda row, start, count: tir.Stripe.uniform(row, start, start + count - 1),
    st.integers(1, 479), st.integers(0, 600), st.integers(1, 40),
)  # fmt: skip
frames = st.one_of(
    st.builds(
        tir.Frame.from_stripes, st.integers(0, 255), st.just(tir.SUBTYPE_STRIPES8), st.lists(stripe8, max_size=20)
    ),
    st.builds(
        tir.Frame.from_stripes, st.integers(0, 255), st.just(tir.SUBTYPE_STRIPES4), st.lists(stripe4, max_size=20)
    ),
)


@given(frames)
def test_frame_round_trip(frame: tir.Frame) -> None:
    assert tir.decode_packet(tir.encode_frame(frame)) == frame


@given(frames)
def test_every_truncated_frame_is_refused(frame: tir.Frame) -> None:
    data = tir.encode_frame(frame)
    for end in range(len(data)):
        with pytest.raises(ProtocolError):
            tir.decode_packet(data[:end])


@given(st.binary(max_size=80))
def test_garbage_raises_only_protocol_errors(data: bytes) -> None:
    with contextlib.suppress(ProtocolError):
        tir.decode_packet(data)
    with contextlib.suppress(ProtocolError):
        tir.decode_command(data)


def _render(u: float, v: float, sigma: float) -> list[tir.Stripe]:
    """A Gaussian spot as a camera thresholds it, in 8-byte stripes."""
    stripes = []
    for row in range(int(v) - 6, int(v) + 7):
        xs = np.arange(int(u) - 6, int(u) + 7)
        intensity = np.floor(255 * np.exp(-((xs - u) ** 2 + (row - v) ** 2) / (2 * sigma**2))).astype(int)
        lit = intensity >= 20
        if lit.any():
            run = xs[lit]
            weights = intensity[lit]
            stripes.append(tir.Stripe(row, int(run[0]), int(run[-1]), int(((run - run[0]) * weights).sum()),
                                      int(weights.sum())))  # fmt: skip
    return stripes


def test_weighted_centroid_is_sub_pixel() -> None:
    stripes = _render(321.37, 210.81, 1.6) + _render(100.5, 400.25, 1.2)
    blobs = tir.stripes_to_blobs(tir.stripe_table(stripes))
    assert blobs.shape == (2, 3)
    assert np.allclose(blobs[0, :2], [321.37, 210.81], atol=0.06)
    assert np.allclose(blobs[1, :2], [100.5, 400.25], atol=0.06)
    assert blobs[0, 2] > blobs[1, 2] > 4


def test_touching_runs_join_and_separate_runs_do_not() -> None:
    stripes = [tir.Stripe.uniform(10, 5, 8), tir.Stripe.uniform(11, 8, 9), tir.Stripe.uniform(11, 20, 22)]
    blobs = tir.stripes_to_blobs(tir.stripe_table(stripes))
    assert len(blobs) == 2
    assert blobs[0, 2] == 6
    assert blobs[1].tolist() == [21.0, 11.0, 3.0]
    assert tir.stripes_to_blobs(tir.stripe_table([])).shape == (0, 3)
