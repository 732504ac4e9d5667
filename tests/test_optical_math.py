"""Tests of the optical math: projection and distortion, triangulation, epipolar matching, Kabsch."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from capd.optical.camera import Camera, CameraRig, Intrinsics, UndistortTable
from capd.optical.epipolar import NO_BLOB, match
from capd.optical.rigid import RigidBody
from capd.optical.triangulate import triangulate
from capd.simulators.volume import ring_of_cameras

LENS = Intrinsics(640, 480, 600.0, 602.0, 321.0, 238.5, (-0.12, 0.03, 0.001, -0.0015, 0.0))


def _rig(count: int = 6) -> CameraRig:
    return CameraRig(ring_of_cameras(count, LENS, centre=(0.0, 0.0, 1.0), radius_m=3.5, height_m=2.4))


def test_undistort_inverts_distort() -> None:
    rng = np.random.default_rng(1)
    normalised = rng.uniform(-0.5, 0.5, size=(200, 2))
    pixels = LENS.distort(normalised)
    assert np.allclose(LENS.undistort(pixels), normalised, atol=1e-9)


def test_undistort_table_matches_the_iteration() -> None:
    rng = np.random.default_rng(8)
    pixels = rng.uniform([0.0, 0.0], [640.0, 480.0], size=(500, 2))
    table = UndistortTable(LENS)
    assert np.max(np.abs(table.undistort(pixels) - LENS.undistort(pixels)) * LENS.fx) < 1e-3


def test_looking_at_puts_the_target_on_the_principal_point() -> None:
    lens = Intrinsics.from_fov(640, 480, 50.0)
    camera = Camera.looking_at("c", lens, np.array([3.0, 1.0, 2.0]), np.array([0.0, 0.0, 1.0]))
    pixels, in_front = camera.project(np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]]))
    assert in_front.all()
    assert np.allclose(pixels[0], [lens.cx, lens.cy])
    assert pixels[1, 1] < lens.cy  # higher in the world is up in the image (v smaller)
    assert np.allclose(camera.centre, [3.0, 1.0, 2.0])


def test_rays_pass_through_the_point() -> None:
    camera = _rig().cameras[2]
    points = np.array([[0.1, -0.2, 1.3], [0.5, 0.4, 0.2]])
    pixels, _ = camera.project(points)
    rays = camera.rays(pixels)
    towards = points - camera.centre
    towards /= np.linalg.norm(towards, axis=1, keepdims=True)
    assert np.allclose(rays, towards, atol=1e-9)


def _rays_of(rig: CameraRig, points: np.ndarray, noise_px: float, rng: np.random.Generator) -> np.ndarray:
    pixels, _ = rig.project(points)
    pixels = pixels + rng.normal(0.0, noise_px, pixels.shape)
    directions = np.stack([rig.directions(c, cam.intrinsics.undistort(pixels[c])) for c, cam in enumerate(rig.cameras)])
    return directions.transpose(1, 0, 2)


def test_triangulation_is_exact_without_noise_and_small_with() -> None:
    rig = _rig()
    rng = np.random.default_rng(2)
    points = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.8], size=(50, 3))
    mask = np.ones((50, len(rig)), dtype=bool)
    exact, residual = triangulate(rig.centres, _rays_of(rig, points, 0.0, rng), mask)
    assert np.allclose(exact, points, atol=1e-9)
    assert residual.max() < 1e-9
    noisy, residual = triangulate(rig.centres, _rays_of(rig, points, 0.1, rng), mask)
    assert np.sqrt(np.mean(np.sum((noisy - points) ** 2, axis=1))) < 0.0008
    assert 0 < np.median(residual) < 0.001


def test_triangulation_needs_two_rays() -> None:
    rig = _rig()
    rng = np.random.default_rng(3)
    points = np.array([[0.0, 0.0, 1.0], [0.2, 0.1, 1.1]])
    mask = np.zeros((2, len(rig)), dtype=bool)
    mask[0, [1, 4]] = True
    mask[1, 3] = True
    found, residual = triangulate(rig.centres, _rays_of(rig, points, 0.0, rng), mask)
    assert np.allclose(found[0], points[0], atol=1e-9)
    assert np.isnan(found[1]).all()
    assert residual[1] == np.inf


def test_epipolar_matching_recovers_shuffled_points() -> None:
    rig = _rig()
    rng = np.random.default_rng(4)
    points = rng.uniform([-0.8, -0.8, 0.0], [0.8, 0.8, 1.8], size=(41, 3))
    pixels, _ = rig.project(points)
    directions = []
    order = []
    for c, camera in enumerate(rig.cameras):
        keep = rng.permutation(41)[: 41 - c]  # each camera misses a few markers
        order.append(keep)
        noisy = pixels[c, keep] + rng.normal(0.0, 0.1, (len(keep), 2))
        directions.append(rig.directions(c, camera.intrinsics.undistort(noisy)))
    found = match(rig, directions, tolerance_px=1.5)
    assert len(found.positions) == 41
    nearest = np.linalg.norm(found.positions[:, None] - points[None], axis=2).argmin(axis=1)
    assert sorted(nearest) == list(range(41))
    assert np.max(np.linalg.norm(found.positions - points[nearest], axis=1)) < 0.002
    for p, marker in enumerate(nearest):
        for c in range(len(rig)):
            if found.views[p, c] != NO_BLOB:
                assert order[c][found.views[p, c]] == marker


def test_rigid_body_found_among_clutter() -> None:
    body = RigidBody("prop", np.array([[0.0, 0.0, 0.0], [0.12, 0.0, 0.0], [0.0, 0.2, 0.0], [0.05, 0.07, 0.09]]))
    rotation = Rotation.from_euler("zyx", [40, -20, 10], degrees=True)
    shift = np.array([0.3, -0.1, 1.2])
    world = rotation.apply(body.markers) + shift
    clutter = np.array([[1.0, 1.0, 1.0], [0.31, -0.05, 1.25], [-0.4, 0.2, 0.9]])
    points = np.concatenate([clutter[:2], world[[2, 0]], clutter[2:], world[[3, 1]]])
    pose = body.solve(points)
    assert pose is not None
    assert np.allclose(pose.position, shift, atol=1e-9)
    found = Rotation.from_quat(pose.quaternion)
    assert (found.inv() * rotation).magnitude() < 1e-9
    assert list(pose.markers) == [3, 6, 2, 5]
    assert body.solve(points[[0, 1, 4]]) is None
    three = body.solve(points[[2, 3, 6]])
    assert three is not None
    assert list(three.markers) == [1, 2, 0, -1]
