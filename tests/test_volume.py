"""The virtual capture volume: interpolated paths, occlusion by capsules, edge loss, merging, dropouts."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from capd.optical.camera import Camera, Intrinsics
from capd.simulators.volume import CapsuleSet, RigidBodyPath, TakePaths, Volume, segment_distances

LENS = Intrinsics.from_fov(640, 480, 50.0)
CAMERA = Camera.looking_at("c", LENS, np.array([3.0, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]))


def _paths(points: np.ndarray) -> TakePaths:
    return TakePaths(
        ["a", "b", "c"][: len(points)], 120.0, points[None].repeat(2, axis=0), np.ones((2, len(points)), bool)
    )


def test_take_paths_interpolate_and_loop() -> None:
    positions = np.array([[[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]]])
    paths = TakePaths(["a"], 10.0, positions, np.ones((2, 1), bool))
    assert np.allclose(paths.at(0.05)[0], [[0.5, 0.0, 0.0]])
    assert np.allclose(paths.at(0.2)[0], positions[0])  # the take loops after 2 frames


def test_segment_distances_pairs() -> None:
    p0 = np.array([[0.0, 0.0, 0.0]])
    p1 = np.array([[1.0, 0.0, 0.0]])
    q0 = np.array([[0.5, 1.0, -1.0], [2.0, 0.0, 0.0]])
    q1 = np.array([[0.5, 1.0, 1.0], [3.0, 0.0, 0.0]])
    assert np.allclose(segment_distances(p0[:, None], p1[:, None], q0[None], q1[None]), [[1.0, 1.0]])


def test_a_capsule_between_camera_and_marker_hides_it() -> None:
    points = np.array([[0.0, 0.0, 1.0], [0.0, 0.5, 1.0]])
    # A capsule at x = 1.5 on the sight line of the first marker only: its ends are fixed points,
    # given as weights on two extra "markers" placed there.
    anchors = np.array([[1.5, 0.0, 0.8], [1.5, 0.0, 1.2]])
    every = np.concatenate([points, anchors])
    capsule = CapsuleSet(np.array([[0.0, 0.0, 1.0, 0.0]]), np.array([[0.0, 0.0, 0.0, 1.0]]), np.array([0.1]))
    volume = Volume(_paths(every[:3]), [CAMERA], capsule, noise_px=0.0)
    _, _, seen = volume.visible(CAMERA, every, np.ones(4, dtype=bool))
    assert seen[:2].tolist() == [False, True]


def test_markers_off_the_sensor_are_lost_and_close_ones_merge() -> None:
    points = np.array([[0.0, 0.0, 1.0], [0.0, 0.004, 1.0], [0.0, 3.0, 1.0]])
    volume = Volume(_paths(points), [CAMERA], noise_px=0.0)
    blobs = volume.observe(0, 0.0)
    assert len(blobs.pixels) == 1  # the third is off the image, the first two merged
    assert sorted(blobs.sources[0]) == [0, 1]
    ideal, _ = CAMERA.project(points[:2])
    assert np.allclose(blobs.pixels[0], ideal.mean(axis=0), atol=1e-6)


def test_dropouts_are_seeded() -> None:
    body = RigidBodyPath(
        np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 0.1]]), (0.0, 0.0, 1.0)
    )
    first = Volume(body, [CAMERA], dropout=0.5, seed=4)
    second = Volume(body, [CAMERA], dropout=0.5, seed=4)
    seen = [len(first.observe(0, k / 100).pixels) for k in range(50)]
    assert seen == [len(second.observe(0, k / 100).pixels) for k in range(50)]
    assert 0 < sum(seen) < 4 * 50


def test_the_body_hides_some_markers_of_a_real_take(shared_data: Path) -> None:
    paths = TakePaths.from_c3d(shared_data / "c3d" / "cmu_85_02.c3d")
    capsules = CapsuleSet.from_sdf("cmu-41", paths.labels, paths.positions[0])
    assert len(capsules.radii) > 10
    middle = paths.positions.reshape(-1, 3).mean(axis=0)
    camera = Camera.looking_at("c", LENS, middle + np.array([4.5, 0.0, 1.6]), np.array([middle[0], middle[1], 0.9]))
    open_view = Volume(paths, [camera], noise_px=0.0)
    with_body = Volume(paths, [camera], capsules, noise_px=0.0)
    hidden = 0
    total = 0
    for k in range(0, 810, 30):
        points, exists = paths.at(k / 120)
        _, _, plain = open_view.visible(camera, points, exists)
        _, _, body = with_body.visible(camera, points, exists)
        assert not (body & ~plain).any()
        hidden += int((plain & ~body).sum())
        total += int(plain.sum())
    assert 0.1 < hidden / total < 0.6  # a camera on one side sees the near side of the body
