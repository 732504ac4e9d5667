"""Forward kinematics over whole takes (``capd.takes.joints``) against scipy's rotations, joint by joint."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from capd.quat import inverted, quaternion_products, rotated
from capd.takes.joints import Skeleton, SkeletonJoint


def _tree() -> Skeleton:
    """Two roots, branches, a joint that translates and end sites: every case ``forward`` walks."""
    return Skeleton(
        (
            SkeletonJoint("hips", -1, (0.0, 0.0, 1.0), translates=True),
            SkeletonJoint("spine", 0, (0.0, 0.0, 0.1)),
            SkeletonJoint("left", 1, (0.2, 0.0, 0.3), end_site=(0.0, 0.1, 0.0)),
            SkeletonJoint("right", 1, (-0.2, 0.0, 0.3), translates=True),
            SkeletonJoint("hand", 3, (0.0, -0.3, 0.0), end_site=(0.05, 0.0, 0.0)),
            SkeletonJoint("prop", -1, (1.0, 1.0, 0.0)),
        )
    )


def _scipy_forward(skeleton: Skeleton, local: np.ndarray, translations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What ``forward`` computed with scipy's products before: the reference."""
    positions = np.zeros(translations.shape)
    globals_: list[Rotation] = []
    for index, joint in enumerate(skeleton.joints):
        rotation = Rotation.from_quat(local[:, index])
        if joint.parent < 0:
            positions[:, index] = translations[:, index]
        else:
            parent = globals_[joint.parent]
            rotation = parent * rotation
            positions[:, index] = positions[:, joint.parent] + parent.apply(translations[:, index])
        globals_.append(rotation)
    return positions, np.stack([r.as_quat() for r in globals_], axis=1)


def _motion(frames: int, joints: int, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    local = rng.normal(size=(frames, joints, 4)) * rng.uniform(0.5, 2.0, size=(frames, joints, 1))  # not unit length
    translations = rng.uniform(-1.0, 1.0, size=(frames, joints, 3))
    return local, translations


def test_forward_gives_scipys_positions_and_rotations() -> None:
    skeleton = _tree()
    local, translations = _motion(500, len(skeleton))
    positions, rotations = skeleton.forward(local, translations)
    expected_positions, expected_rotations = _scipy_forward(skeleton, local, translations)
    np.testing.assert_allclose(positions, expected_positions, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(rotations * expected_rotations, axis=2)), 1.0, atol=1e-12)  # q or -q
    np.testing.assert_allclose(np.linalg.norm(rotations, axis=2), 1.0, atol=1e-12)


def test_local_translations_undo_forward_and_end_sites_follow_their_joints() -> None:
    skeleton = _tree()
    local, translations = _motion(200, len(skeleton), seed=8)
    positions, rotations = skeleton.forward(local, translations)
    np.testing.assert_allclose(skeleton.local_translations(positions, rotations), translations, atol=1e-12)
    sites = skeleton.end_site_positions(positions, rotations)
    assert sorted(sites) == ["hand", "left"]
    for name, offset in (("left", (0.0, 0.1, 0.0)), ("hand", (0.05, 0.0, 0.0))):
        index = skeleton.names.index(name)
        expected = positions[:, index] + Rotation.from_quat(rotations[:, index]).apply(offset)
        np.testing.assert_allclose(sites[name], expected, atol=1e-12)


def test_the_array_helpers_are_scipys_products_rotations_and_inverses() -> None:
    rng = np.random.default_rng(1)
    p, q = Rotation.random(300, rng=rng), Rotation.random(300, rng=rng)
    vectors = rng.normal(size=(300, 3))
    product = quaternion_products(p.as_quat(), q.as_quat())
    np.testing.assert_allclose(np.abs(np.sum(product * (p * q).as_quat(), axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(rotated(p.as_quat(), vectors), p.apply(vectors), atol=1e-12)
    np.testing.assert_allclose(rotated(inverted(p.as_quat()), vectors), p.inv().apply(vectors), atol=1e-12)
