"""The live filler's regression on a synthetic leg: a marker across the knee, with no rigid partner,
predicted from the markers of both segments while it is hidden."""

from __future__ import annotations

import numpy as np

from capd.frame import Frame
from capd.processing.donors import every_other
from capd.processing.fill import LiveFiller
from capd.ring import Ring

RATE_HZ = 100.0
THIGH_M, SHANK_M = 0.45, 0.42


def _rotation_about_x(angles: np.ndarray) -> np.ndarray:
    """(T, 3, 3) rotations about the x axis (the knee's and hip's flexion axis)."""
    cos, sin = np.cos(angles), np.sin(angles)
    rotation = np.zeros((angles.size, 3, 3))
    rotation[:, 0, 0] = 1.0
    rotation[:, 1, 1], rotation[:, 1, 2] = cos, -sin
    rotation[:, 2, 1], rotation[:, 2, 2] = sin, cos
    return rotation


def walking_leg(seconds: float) -> tuple[np.ndarray, list[str]]:
    """Positions (T, 7, 3) of a leg walking at 1.3 m/s along y with a 1 Hz stride: a hip marker,
    three on the thigh and two on the shank (each segment rigid), and a knee marker on the skin
    over the joint, halfway between a thigh point and a shank point, so that its distance to
    every other marker changes with the knee's angle."""
    t = np.arange(round(seconds * RATE_HZ)) / RATE_HZ
    hip = np.stack([np.zeros_like(t), 1.3 * t, 0.9 + 0.02 * np.sin(4 * np.pi * t)], axis=1)
    thigh = _rotation_about_x(0.4 * np.sin(2 * np.pi * t))
    knee_angle = 0.6 * (1.0 - np.cos(2 * np.pi * t + 1.0))  # 0 to 1.2 rad, out of phase with the hip
    shank = thigh @ _rotation_about_x(-knee_angle)
    down = np.array([0.0, 0.0, -1.0])
    joint = hip + THIGH_M * thigh @ down

    def on(segment: np.ndarray, origin: np.ndarray, offset: list[float]) -> np.ndarray:
        placed: np.ndarray = origin + segment @ np.asarray(offset)
        return placed

    markers = {
        "hip": hip,
        "thigh_front": on(thigh, hip, [0.0, 0.08, -0.15]),
        "thigh_side": on(thigh, hip, [0.07, 0.0, -0.25]),
        "thigh_low": on(thigh, hip, [0.06, 0.03, -0.38]),
        "shank_front": on(shank, joint, [0.0, 0.05, -0.12]),
        "ankle": on(shank, joint, [0.05, 0.0, -SHANK_M]),
        "knee": 0.5 * (on(thigh, hip, [0.06, 0.05, -0.4]) + on(shank, joint, [0.06, 0.05, -0.05])),
    }
    return np.stack(list(markers.values()), axis=1), list(markers)


def live_fill(positions: np.ndarray, marker: int, start: int, frames: int, *, regressors: int) -> np.ndarray:
    """The live filler's estimates of ``marker`` over a gap of ``frames`` from ``start``, stepped
    from the take's first frame over a rig's ring; donors ranked by the filler itself."""
    count = positions.shape[1]
    candidates, peers = every_other(count)
    filler = LiveFiller(candidates, RATE_HZ, link_peers=peers, regressors=regressors)
    ring = Ring(filler.history_frames + 1, count)
    frame = Frame.empty(count)
    estimates = []
    for t in range(start + frames):
        valid = np.ones(count, dtype=bool)
        valid[marker] = t < start
        frame.positions, frame.valid = positions[t], valid
        ring.push(frame)
        out, filled = filler.step(positions[t], valid, ring.history(skip=1))
        if t >= start:
            assert filled[marker]
            estimates.append(out[marker])
    return np.array(estimates)


def test_the_knee_marker_has_no_rigid_partner() -> None:
    positions, labels = walking_leg(6.0)
    knee = labels.index("knee")
    distances = np.linalg.norm(positions - positions[:, knee : knee + 1], axis=2)
    spread_mm = np.delete(distances.std(axis=0), knee) * 1e3
    assert spread_mm.min() > 1.5  # 1.9 to 5.1 mm, where each segment's own markers keep theirs exactly


def test_a_marker_across_a_joint_is_predicted_from_both_segments() -> None:
    """100 ms gaps of the knee marker after three seconds of walking: the regression learnt on
    the history carries it within about half a millimetre (0.53 median), where the rigid and
    constant-velocity predictions alone (the same filler without it) miss by 9.4."""
    positions, labels = walking_leg(6.0)
    knee = labels.index("knee")
    frames = 10
    errors: dict[int, list[float]] = {0: [], 8: []}
    for start in range(300, 560, 37):  # gaps at every phase of the stride
        truth = positions[start : start + frames, knee]
        for regressors, found in errors.items():
            estimate = live_fill(positions, knee, start, frames, regressors=regressors)
            found.append(float(np.sqrt(np.mean(np.sum((estimate - truth) ** 2, axis=1)))) * 1e3)
    with_regression, without = np.median(errors[8]), np.median(errors[0])
    assert with_regression < 1.5
    assert without > 3.0 * with_regression
