"""Tests of the TrackIR protocol module against protocols.md §8.6, round trips, garbage, blobs."""

from __future__ import annotations

import contextlib
import random

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from capd.drivers.trackir import protocol as tir
from capd.drivers.trackir.blobs import stripes_to_blobs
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
    blobs = stripes_to_blobs(tir.stripe_table(stripes))
    assert blobs.shape == (2, 3)
    assert np.allclose(blobs[0, :2], [321.37, 210.81], atol=0.06)
    assert np.allclose(blobs[1, :2], [100.5, 400.25], atol=0.06)
    assert blobs[0, 2] > blobs[1, 2] > 4


def test_touching_runs_join_and_separate_runs_do_not() -> None:
    stripes = [tir.Stripe.uniform(10, 5, 8), tir.Stripe.uniform(11, 8, 9), tir.Stripe.uniform(11, 20, 22)]
    blobs = stripes_to_blobs(tir.stripe_table(stripes))
    assert len(blobs) == 2
    assert blobs[0, 2] == 6
    assert blobs[1].tolist() == [21.0, 11.0, 3.0]
    assert stripes_to_blobs(tir.stripe_table([])).shape == (0, 3)


def _blobs_by_definition(stripes: list[tir.Stripe]) -> list[tuple[float, float, int]]:
    """Blobs straight from the definition: stripes joined while any two on neighbouring lines share
    a column, numbered by their first stripe in line and column order; centroids by intensity."""
    ordered = sorted(stripes, key=lambda s: (s.line, s.hstart))
    group = list(range(len(ordered)))
    changed = True
    while changed:
        changed = False
        for i, a in enumerate(ordered):
            for j, b in enumerate(ordered):
                if abs(a.line - b.line) == 1 and a.hstart <= b.hstop and b.hstart <= a.hstop and group[j] > group[i]:
                    group[j] = group[i]
                    changed = True
    blobs = []
    for label in dict.fromkeys(group):
        members = [s for s, g in zip(ordered, group, strict=True) if g == label]
        total = sum(s.weight for s in members)
        u = sum(s.hstart * s.weight + s.x_sum for s in members) / total
        v = sum(s.line * s.weight for s in members) / total
        blobs.append((u, v, sum(s.hstop - s.hstart + 1 for s in members)))
    return blobs


# Stripes crowded onto a few lines and columns, so that runs touch, nest and chain.
crowded = st.builds(
    lambda row, start, count, x_sum, weight: tir.Stripe(row, start, start + count - 1, x_sum, weight),
    st.integers(0, 6), st.integers(0, 30), st.integers(1, 8), st.integers(0, 200), st.integers(1, 50),
)  # fmt: skip


@given(st.lists(crowded, max_size=30), st.randoms())
def test_blobs_are_the_definitions_whatever_the_stripes_order(stripes: list[tir.Stripe], order: random.Random) -> None:
    order.shuffle(stripes)
    expected = _blobs_by_definition(stripes)  # after the shuffle: runs that start together keep its order
    blobs = stripes_to_blobs(tir.stripe_table(stripes))
    assert blobs.shape == (len(expected), 3)
    assert np.allclose(blobs, np.array(expected).reshape(-1, 3))


def test_a_frame_renumbered_is_the_frame_encoded_under_that_number() -> None:
    stripes = [tir.Stripe(100, 300, 303, 10, 40), tir.Stripe(101, 299, 304, 20, 60)]
    once = tir.encode_frame(tir.Frame.from_stripes(0, tir.SUBTYPE_STRIPES8, stripes))
    for counter in (1, 0x12, 255, 256 + 7):
        expected = tir.encode_frame(tir.Frame.from_stripes(counter, tir.SUBTYPE_STRIPES8, stripes))
        assert tir.with_counter(once, counter) == expected
        assert tir.decode_packet(tir.with_counter(once, counter)) == tir.decode_packet(expected)
