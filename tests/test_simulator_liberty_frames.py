"""The simulated Liberty's frames, encoded a batch of cycles at a time, are the bytes the protocol
module's per-record encoder gives for each record (``record_for`` then ``lp.encode_pno``)."""

from __future__ import annotations

import pytest

from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import output_list
from capd.simulators.liberty import CYCLES_AHEAD, USB_BAUD_EQUIVALENT, LibertyModel

ORIGIN_NS = 123_456_789_012  # a monotonic clock's time, not a round number
EVERY_ITEM = (2, 4, 6, 7, 8, 9, 10, 11, 12, 0, 1)  # every value the unit sends, and both separators


def streaming(model: LibertyModel, *commands: str) -> int:
    """``model`` set up by ``commands`` and streaming; the time it started (ns)."""
    model.set_origin(ORIGIN_NS)
    now = ORIGIN_NS + 1_000_003
    for command in (*commands, "C"):
        model.receive(command.encode("ascii") + b"\r", now)
    return now


def one_at_a_time(model: LibertyModel, sampled_ns: int, command: int = lp.CMD_CONTINUOUS) -> list[bytes]:
    """The frames the per-record encoder gives for every connected station sampled at ``sampled_ns``."""
    frames = []
    for station in sorted(model.connected):
        record = model.record_for(station, sampled_ns, command)
        if model.binary:
            frames.append(lp.encode_pno(record, model.lists.get(station, lp.DEFAULT_OUTPUT_LIST)))
        else:
            values = (*(record.position or ()), *(record.euler or ()))
            frames.append((f"{station:2d}" + "".join(f"{v:9.3f}" for v in values)).encode("ascii") + lp.CRLF)
    return frames


def each_cycle(model: LibertyModel, started_ns: int, cycles: int) -> list[tuple[bytes, bytes]]:
    """(what the model sent, what the per-record encoder gives) for each of ``cycles`` cycles,
    polled 2 ms after each was sampled (the USB line carries 16 frames of every item in 1.4 ms)."""
    first = model.frame_count_at(started_ns) + 1
    pairs = []
    for cycle in range(first, first + cycles):
        sampled = model.cycle_start_ns(cycle)
        pairs.append((model.poll(sampled + 2_000_000), b"".join(one_at_a_time(model, sampled))))
    return pairs


@pytest.mark.parametrize(
    "items", [output_list("quaternion"), output_list("euler"), EVERY_ITEM], ids=["quaternion", "euler", "every item"]
)
def test_streamed_binary_cycles_are_the_per_record_bytes(items: tuple[int, ...]) -> None:
    model = LibertyModel(sensors=16, baud=USB_BAUD_EQUIVALENT)
    listed = ",".join(map(str, items))
    started = streaming(model, "F1", f"O*,{listed}", "O7,2,7,9,0", "H3,-1,0,0", "U1")
    pairs = each_cycle(model, started, 3 * CYCLES_AHEAD + 5)  # several batches, one cut short
    assert all(sent == expected for sent, expected in pairs)
    assert len(pairs[0][0]) == 15 * (lp.HEADER_LENGTH + sum(map(lp.item_size, items))) + 8 + 12 + 16 + 4 + 1
    assert model.sent[-1] == (16, model.cycle_start_ns(model.frame_count_at(started) + len(pairs)))


def test_a_change_of_set_up_while_streaming_is_in_the_next_cycle() -> None:
    model = LibertyModel(sensors=16, baud=USB_BAUD_EQUIVALENT)
    started = streaming(model, "F1", f"O*,{','.join(map(str, output_list('quaternion')))}")
    before = each_cycle(model, started, 5)
    model.connect_sensor(5, False)
    now = model.cycle_start_ns(model.frame_count_at(started) + 6) - 1000
    model.receive(b"Q\r", now)  # the timestamps count from here
    model.receive(b"H1,0,0,1\r", now)
    after = each_cycle(model, now, 5)
    assert all(sent == expected for sent, expected in before + after)
    assert all(len(sent) == 15 * 45 for sent, _ in after)


def test_streamed_ascii_cycles_are_the_per_record_text() -> None:
    model = LibertyModel(sensors=3, baud=USB_BAUD_EQUIVALENT)
    started = streaming(model, "H2,0,-1,0")
    pairs = each_cycle(model, started, CYCLES_AHEAD + 2)
    assert all(sent == expected for sent, expected in pairs)
    assert pairs[0][0].count(lp.CRLF) == 3


def test_a_single_poll_sends_each_station_s_frame_as_the_per_record_encoder_does() -> None:
    model = LibertyModel(sensors=4)  # the RS-232 line: each frame is on the line in turn
    model.set_origin(ORIGIN_NS)
    now = ORIGIN_NS + 7_654_321
    model.receive(b"F1\r", now)
    model.receive(b"P", now)
    sampled = model.cycle_start_ns(model.frame_count_at(now))
    expected = one_at_a_time(model, sampled, lp.CMD_SINGLE)
    first_done = model.next_event_ns()  # the first frame has finished going out
    assert first_done is not None
    assert model.poll(first_done) == expected[0]
    assert model.poll(now + 1_000_000_000) == b"".join(expected[1:])
