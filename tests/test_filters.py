"""Tests of the One Euro and Butterworth filters on positions and rotations."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.frame import Channel, ChannelKind, Frame, RigLayout
from capd.processing.filters import OneEuro, butterworth_positions, butterworth_rotations
from capd.rig_context import offline_context
from capd.stages.smooth import SPEC as SMOOTH
from capd.stages.smooth import SmoothOptions

RATE = 120.0


def _noisy_circle(frames: int, noise: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(frames) / RATE
    truth = np.stack([0.2 * np.cos(t), 0.2 * np.sin(t), np.full_like(t, 1.0)], axis=1)
    return truth, truth + np.random.default_rng(seed).normal(0.0, noise, truth.shape)


def _run_one_euro(signal: np.ndarray, beta: float) -> np.ndarray:
    filt = OneEuro(1, RATE, min_cutoff_hz=1.0, beta=beta)
    identity = np.array([[0.0, 0.0, 0.0, 1.0]])
    return np.array([filt.step(p[None], identity, np.array([True]))[0][0] for p in signal])


@pytest.mark.slow
def test_one_euro_cuts_jitter_at_rest_and_beta_cuts_lag_when_moving() -> None:
    rng = np.random.default_rng(0)
    rest = np.tile([0.1, 0.2, 1.0], (360, 1))
    t = np.arange(240) / RATE
    moving = rest[-1] + np.stack([1.0 * t, np.zeros_like(t), np.zeros_like(t)], 1)  # 1 m/s
    truth = np.concatenate([rest, moving])
    noisy = truth + rng.normal(0.0, 0.002, truth.shape)
    slow, quick = _run_one_euro(noisy, beta=0.0), _run_one_euro(noisy, beta=20.0)
    jitter_raw = np.std(noisy[120:360] - truth[120:360])
    assert np.std(quick[120:360] - truth[120:360]) < 0.5 * jitter_raw
    lag_slow = np.mean(np.abs(slow[-60:, 0] - truth[-60:, 0]))
    lag_quick = np.mean(np.abs(quick[-60:, 0] - truth[-60:, 0]))
    assert lag_quick < 0.25 * lag_slow


def test_one_euro_on_rotations_stays_on_the_geodesic_and_converges() -> None:
    filt = OneEuro(1, RATE, min_cutoff_hz=5.0)
    start = Rotation.identity().as_quat()[None]
    target = Rotation.from_euler("z", 60, degrees=True).as_quat()[None]
    filt.step(np.zeros((1, 3)), start, np.array([True]))
    for _ in range(240):
        _, rotation = filt.step(np.zeros((1, 3)), target, np.array([True]))
    angle = (Rotation.from_quat(rotation[0]).inv() * Rotation.from_quat(target[0])).magnitude()
    assert np.degrees(angle) < 0.01
    assert np.allclose(Rotation.from_quat(rotation[0]).as_rotvec()[:2], 0.0, atol=1e-9)


def test_butterworth_is_zero_phase_and_smooths_positions_with_gaps() -> None:
    truth, noisy = _noisy_circle(800, 0.002, seed=1)
    positions = noisy[:, None, :]
    valid = np.ones((800, 1), dtype=bool)
    valid[400:410] = False
    out = butterworth_positions(positions, valid, RATE, cutoff_hz=6.0)
    inner = np.r_[50:350, 450:750]
    assert np.sqrt(np.mean((out[inner, 0] - truth[inner]) ** 2)) < 0.5 * np.sqrt(
        np.mean((noisy[inner] - truth[inner]) ** 2)
    )
    assert np.all(out[400:410] == positions[400:410])
    lag = np.argmax(
        np.correlate(out[inner, 0, 0] - out[inner, 0, 0].mean(), truth[inner, 0] - truth[inner, 0].mean(), "full")
    )
    assert lag == len(inner) - 1  # no delay


def test_butterworth_rotations_smooth_in_tangent_space_across_the_sign_flip() -> None:
    frames = 400
    angles = np.linspace(0.0, 3.5 * np.pi, frames)  # past 180°: the raw quaternions change hemisphere
    truth = Rotation.from_rotvec(np.stack([np.zeros(frames), np.zeros(frames), angles], 1))
    noise = Rotation.from_rotvec(np.random.default_rng(2).normal(0.0, 0.01, (frames, 3)))
    noisy = (truth * noise).as_quat()
    signs = np.where(np.arange(frames) % 7 == 0, -1.0, 1.0)[:, None]
    out = butterworth_rotations((noisy * signs)[:, None, :], np.ones((frames, 1), dtype=bool), RATE)
    error = (Rotation.from_quat(out[30:-30, 0]).inv() * truth[30:-30]).magnitude()
    raw = (Rotation.from_quat(noisy[30:-30]).inv() * truth[30:-30]).magnitude()
    assert np.sqrt(np.mean(error**2)) < 0.5 * np.sqrt(np.mean(raw**2))


def test_smooth_stage_filters_valid_channels_only() -> None:
    layout = RigLayout("rig", [Channel(f"m{i}", ChannelKind.MARKER, "cam", i) for i in range(2)])
    stage = SMOOTH.build(SmoothOptions(), offline_context(layout, RATE))
    for step in range(3):
        frame = Frame.empty(2, seq=step)
        frame.valid[0] = True
        frame.positions[0] = [step * 0.01, 0.0, 0.0]
        frame.positions[1] = [9.0, 9.0, 9.0]
        out = stage.process(frame)
    assert 0.0 < out.positions[0, 0] < 0.02
    assert np.all(out.positions[1] == 9.0)


def test_one_euro_rotation_steps_are_scipy_geodesic_steps() -> None:
    """Each filtered rotation is the last one moved by the cutoff's share of the rotation vector
    to the new one (scipy's, w ≥ 0); channels drop out and come back, quaternions flip sign."""
    rng = np.random.default_rng(7)
    frames, channels, beta = 60, 3, 0.7
    rotations = Rotation.from_rotvec(np.cumsum(rng.normal(0.0, 0.2, (frames * channels, 3)), axis=0))
    quaternions = rotations.as_quat().reshape(frames, channels, 4) * rng.choice([-1.0, 1.0], (frames, channels, 1))
    valid = rng.random((frames, channels)) > 0.2
    filt = OneEuro(channels, RATE, min_cutoff_hz=2.0, beta=beta)
    last: list[Rotation | None] = [None] * channels
    speed = np.zeros((channels, 3))
    dt = 1.0 / RATE
    for t in range(frames):
        _, out = filt.step(np.zeros((channels, 3)), quaternions[t], valid[t])
        for n in range(channels):
            new = Rotation.from_quat(quaternions[t, n])
            previous = last[n]
            if not valid[t, n]:
                assert np.array_equal(out[n], quaternions[t, n])
                continue
            current = new
            if previous is not None:
                step = (previous.inv() * new).as_rotvec()
                speed[n] += (1.0 / (1.0 + RATE / (2.0 * np.pi))) * (step / dt - speed[n])
                cutoff = 2.0 + beta * np.linalg.norm(speed[n])
                alpha = 1.0 / (1.0 + RATE / (2.0 * np.pi * cutoff))
                current = previous * Rotation.from_rotvec(alpha * step)
            last[n] = current
            assert np.allclose(out[n], current.as_quat(), atol=1e-12)
