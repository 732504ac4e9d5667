"""Helpers for tests of simulated tracker units and their drivers; no tests here.

``paired_in_memory`` runs a driver against a simulator model on a fake clock and ``collect``
steps it; ``ServedUnit`` serves a model on a pseudo-terminal from a test thread, ``pty_runner``
reads it through pyserial and ``read_samples`` / ``read_and_close`` / ``step_until_error`` step
that runner on the real clock; ``error_to_truth`` compares a decoded sample with the poses the
simulator really sent.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Iterable
from pathlib import Path

from capd import quat
from capd.clock import FakeClock, MonotonicClock
from capd.drivers.lifecycle import Backoff, DeviceRunner, DeviceState, Driver
from capd.drivers.links.serial import SerialLink
from capd.drivers.wire import SerialSettings
from capd.frame import Sample
from capd.simulators.faults import FaultableModel
from capd.simulators.memory import ModelLink
from capd.simulators.motion import Pose
from capd.simulators.pty import PtyServer, SerialModel

WAIT_S = 10.0


def paired_in_memory(
    model: FaultableModel, build: Callable[[FakeClock], Driver], max_backoff_s: float = 1.0
) -> tuple[DeviceRunner, ModelLink]:
    """A runner for the driver ``build`` makes, linked in memory to ``model`` (its motion starting
    now) on a new fake clock."""
    clock = FakeClock()
    model.set_origin(clock.now_ns())
    link = ModelLink(model, clock)
    return DeviceRunner(build(clock), link, clock, Backoff(0.25, max_backoff_s)), link


def state_now(runner: DeviceRunner) -> DeviceState:
    """The runner's state, read again (a step may have changed it)."""
    return runner.state


def collect(runner: DeviceRunner, count: int, max_steps: int = 40_000) -> list[Sample]:
    """Step ``runner`` (on a fake clock) until it has decoded ``count`` samples."""
    samples: list[Sample] = []
    for _ in range(max_steps):
        samples += [s for s in runner.step() if isinstance(s, Sample)]
        if len(samples) >= count:
            return samples
    raise AssertionError(f"only {len(samples)} samples after {max_steps} steps; status {runner.status}")


def read_samples(runner: DeviceRunner, count: int, timeout_s: float = WAIT_S) -> list[Sample]:
    """Step ``runner`` (on the real clock) until it has decoded ``count`` samples."""
    clock = MonotonicClock()
    deadline = clock.now_ns() + timeout_s * 1e9
    samples: list[Sample] = []
    while len(samples) < count and clock.now_ns() < deadline:
        samples += [s for s in runner.step() if isinstance(s, Sample)]
    assert len(samples) >= count, f"{len(samples)} samples in {timeout_s} s; status {runner.status}"
    return samples


def read_and_close(runner: DeviceRunner, count: int) -> list[Sample]:
    """``read_samples``, then close the runner's link whatever happened."""
    try:
        return read_samples(runner, count)
    finally:
        runner.close()


def step_until_error(runner: DeviceRunner, timeout_s: float = WAIT_S) -> float:
    """Step ``runner`` (on the real clock) until it reports an error or ``timeout_s`` passes, then
    close it; the seconds that took."""
    clock = MonotonicClock()
    started = clock.now_ns()
    try:
        while runner.status.last_error is None and clock.now_ns() < started + timeout_s * 1e9:
            runner.step()
    finally:
        runner.close()
    return (clock.now_ns() - started) / 1e9


def pty_runner(driver: Driver, path: str | Path, baud: int) -> DeviceRunner:
    """A runner for ``driver`` on its own clock, reading the pty at ``path`` through pyserial at ``baud``."""
    link = SerialLink(str(path), SerialSettings(baud=baud))
    return DeviceRunner(driver, link, driver.clock, Backoff(0.05, 0.2))


class ServedUnit:
    """A simulator model on a pty at ``link_path``, served by a test thread until ``close``."""

    def __init__(self, model: SerialModel, link_path: Path) -> None:
        self.model = model
        self.server = PtyServer(model, MonotonicClock(), link_path)
        self.path = str(link_path)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self.server.serve, args=(self.stop,), name="test-sim")
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.server.close()


def error_to_truth(
    sample: Sample,
    sent: Iterable[tuple[int, int]],
    pose_at: Callable[[int, int], Pose],
    window_ns: int = 1_000_000_000,
    mirrored: bool = False,
) -> tuple[float, float]:
    """Position (m) and angle (degrees) error of ``sample`` against the closest (in both) of the
    poses the unit sent for its sensor in the ``window_ns`` before the sample arrived (a reader
    may lag the unit by a few records); ``mirrored`` compares with the pose seen through the
    source."""
    sign = -1.0 if mirrored else 1.0
    errors = []
    for sensor, sampled in sent:
        if sensor != sample.channel or not sample.t_host_ns - window_ns <= sampled <= sample.t_host_ns:
            continue
        truth = pose_at(sensor, sampled)
        assert sample.orientation is not None
        errors.append(
            (
                math.dist(sample.position, tuple(sign * v for v in truth.position)),
                quat.angle_between_degrees(sample.orientation, truth.orientation),
            )
        )
    assert errors, f"the unit sent nothing for sensor {sample.channel} before the sample arrived"
    return min(errors, key=lambda e: max(e[0] / 1e-3, e[1] / 0.1))  # 1 mm weighs as much as 0.1°
