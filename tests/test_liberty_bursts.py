"""The Liberty burst path (a read of many frames decoded as arrays, assembled as arrays) gives what
the one-record-at-a-time path gives: the same records, samples, counters and frames."""

from __future__ import annotations

import random

import numpy as np
import pytest

from capd.assembly import SensorAssembler
from capd.clock import FakeClock
from capd.drivers.liberty import protocol as lp
from capd.drivers.liberty.driver import LibertyDriver, LibertyOptions, output_list
from capd.drivers.lifecycle import DeviceRunner, DeviceStatus
from capd.frame import Channel, ChannelKind, Frame, Reading, RigLayout, Sample, SampleBlock
from capd.simulators.liberty import USB_BAUD_EQUIVALENT, LibertyModel
from tests.units import paired_in_memory

ITEMS = output_list("quaternion")
FRAME_BYTES = lp.HEADER_LENGTH + 37  # position, quaternion, timestamp, frame count, space


def stream(frames: int, stations: int, seed: int = 3, missing: int = -1) -> bytes:
    """Frames of ``stations`` stations in turn, with a repeated and a skipped frame count, a
    device error, a zero quaternion (refused as garbage) and two runs of garbage among them."""
    rng = random.Random(seed)
    data = bytearray()
    for i in range(frames):
        station = i % stations + 1
        count = i // stations + (5 if i > frames // 2 else 0)
        q = np.array([rng.uniform(-1, 1) for _ in range(4)])
        wxyz = (0.0, 0.0, 0.0, 0.0) if i == 17 else tuple(float(v) for v in q / np.linalg.norm(q))
        record = lp.PnoRecord(
            station,
            error=ord("A") if i == 11 else 0,
            position=(rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-50, 50)),
            quaternion=wxyz,  # type: ignore[arg-type]
            timestamp_ms=i * 4,
            frame_count=count - 1 if i == 40 else count,
        )
        if i != missing:
            data += lp.encode_pno(record, ITEMS)
        if i in (23, 70):
            data += b"LY\x07garbage"
    return bytes(data)


def decode(data: bytes, bursts: bool, chunk: int) -> tuple[list[lp.Decoded], int, int]:
    decoder = lp.RecordDecoder()
    decoder.set_output_list(ITEMS)
    decoder.bursts = bursts
    records: list[lp.Decoded] = []
    for start in range(0, len(data), chunk):
        records += decoder.feed(data[start : start + chunk])
    return records, decoder.garbage_bytes, decoder.resyncs


def unrolled(records: list[lp.Decoded]) -> list[lp.Decoded]:
    return [
        r.record(i) if isinstance(r, lp.PnoBlock) else r
        for r in records
        for i in range(len(r) if isinstance(r, lp.PnoBlock) else 1)
    ]


@pytest.mark.parametrize("chunk", [1, 7, 35, 280, 1000, 4096])
def test_blocks_hold_the_records_decode_one_gives_for_any_read_size(chunk: int) -> None:
    data = stream(120, 8)
    one_by_one, garbage, resyncs = decode(data, False, chunk)
    bursts = decode(data, True, chunk)
    assert unrolled(bursts[0]) == one_by_one
    assert bursts[1:] == (garbage, resyncs) and resyncs == 3  # two runs of garbage, the zero quaternion
    assert (chunk >= lp.BURST_MIN * FRAME_BYTES) == any(isinstance(r, lp.PnoBlock) for r in bursts[0])


def driver_readings(data: bytes, bursts: bool, chunk: int) -> tuple[list[Reading], DeviceStatus]:
    driver = LibertyDriver("lib", LibertyOptions(sensors=list(range(1, 9))), FakeClock())
    driver.decoder.set_output_list(ITEMS)
    driver.decoder.bursts = bursts
    status = DeviceStatus("lib", "liberty", "memory")
    readings: list[Reading] = []
    for start in range(0, len(data), chunk):
        readings += driver.decode(data[start : start + chunk], 1_000 + start, status)
    return readings, status


def as_samples(readings: list[Reading]) -> list[Sample]:
    return [s for r in readings for s in (r.samples() if isinstance(r, SampleBlock) else [r]) if isinstance(s, Sample)]


@pytest.mark.parametrize("chunk", [800, 1000, 4096])
def test_sample_blocks_hold_the_samples_and_counts_of_the_scalar_path(chunk: int) -> None:
    data = stream(200, 8)
    scalar, scalar_status = driver_readings(data, False, chunk)
    block, block_status = driver_readings(data, True, chunk)
    assert any(isinstance(r, SampleBlock) for r in block)
    expected, got = as_samples(scalar), as_samples(block)
    assert len(got) == len(expected) == 199  # the zero quaternion's frame is refused
    for a, b in zip(expected, got, strict=True):
        assert (a.channel, a.t_host_ns, a.t_device_ns, a.device_seq, a.valid) == (
            b.channel,
            b.t_host_ns,
            b.t_device_ns,
            b.device_seq,
            b.valid,
        )
        assert np.allclose(a.position, b.position, rtol=0, atol=1e-12)
        assert np.allclose(a.orientation or (0.0, 0.0, 0.0, 1.0), b.orientation or (), rtol=0, atol=1e-12)
    counted = ("records", "duplicates", "device_errors", "garbage_bytes", "resyncs", "extra")
    assert [getattr(block_status, k) for k in counted] == [getattr(scalar_status, k) for k in counted]
    assert block_status.duplicates == 1 and block_status.device_errors == 1


def frames_of(readings: list[tuple[str, list[Reading]]], layout: RigLayout) -> list[Frame]:
    assembler = SensorAssembler(layout, "lib")
    frames: list[Frame] = []
    for device, batch in readings:
        frames += assembler.add(device, batch)
    return frames


def test_blocks_assemble_into_the_frames_samples_make() -> None:
    """A leader of 8 stations (one station missing from the rig, one dropping out for a cycle)
    and a second device, in reads that cut cycles anywhere."""
    channels = [Channel(f"lib-{s}", ChannelKind.SENSOR, "lib", s) for s in range(1, 8)]
    channels += [Channel(f"aux-{s}", ChannelKind.SENSOR, "aux", s) for s in (1, 2)]
    layout = RigLayout("bursts", channels)
    data = stream(160, 8, missing=50)  # one frame of station 3 never arrives
    leader, _ = driver_readings(data, True, 1000)
    aux, _ = driver_readings(stream(60, 2, seed=9), True, 1000)
    aux = [
        SampleBlock("aux", r.t_host_ns, r.channels, r.positions, r.rotations, r.valid, r.t_device_ns, r.device_seq)
        for r in aux
        if isinstance(r, SampleBlock)
    ]
    batches: list[tuple[str, list[Reading]]] = [("lib", [r]) for r in leader]
    batches[3:3] = [("aux", [aux[0]])]
    batches[9:9] = [("aux", aux[1:])]
    as_arrays = frames_of(batches, layout)
    one_by_one = frames_of([(device, list(as_samples(b))) for device, b in batches], layout)
    assert len(as_arrays) == len(one_by_one) >= 18
    for a, b in zip(one_by_one, as_arrays, strict=True):
        assert (a.seq, a.t_host_ns, a.t_device_ns, a.t_last_byte_ns) == (
            b.seq,
            b.t_host_ns,
            b.t_device_ns,
            b.t_last_byte_ns,
        )
        assert np.array_equal(a.valid, b.valid)
        assert np.allclose(a.positions, b.positions, atol=1e-12) and np.allclose(a.rotations, b.rotations, atol=1e-12)


def test_a_paired_unit_streams_blocks_once_bursts_are_on() -> None:
    """Set-up reads single records (bursts off while configuring); streaming 16 sensors at the
    USB rate then comes in blocks (a cycle a read), with every sample counted."""
    model = LibertyModel("liberty", sensors=16, baud=USB_BAUD_EQUIVALENT)

    def build(clock: FakeClock) -> LibertyDriver:
        driver = LibertyDriver("lib", LibertyOptions(sensors=list(range(1, 17))), clock)
        driver.bursts = True
        return driver

    runner: DeviceRunner
    runner, _ = paired_in_memory(model, build)
    readings: list[Reading] = []
    for _ in range(20_000):
        readings += runner.step()
        if sum(len(r) if isinstance(r, SampleBlock) else 1 for r in readings) >= 400:
            break
    assert any(isinstance(r, SampleBlock) for r in readings)
    samples = as_samples(readings)
    assert runner.status.samples == len(samples) >= 400
    assert {s.channel for s in samples} == set(range(1, 17))


class OneFrameAtATime(lp.RecordDecoder):
    """The decoder with no run path: every frame through ``decode_one``."""

    def decode_run(self, buffer: bytes | bytearray, start: int) -> tuple[list[lp.Decoded], int] | None:
        return None


@pytest.mark.parametrize("chunk", [1, 45, 100, 360, 4096])
def test_a_run_unpacked_in_one_pass_holds_the_records_decode_one_gives(chunk: int) -> None:
    data = stream(120, 8)
    reference = OneFrameAtATime()
    reference.set_output_list(ITEMS)
    expected = [
        record for start in range(0, len(data), chunk) for record in reference.feed(data[start : start + chunk])
    ]
    records, garbage, resyncs = decode(data, False, chunk)
    assert records == expected
    assert (garbage, resyncs) == (reference.garbage_bytes, reference.resyncs) and resyncs == 3
