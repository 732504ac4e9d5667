"""The scratchpad's concatenation with a transition on real BVH motions: frame count, the clips
untouched outside the transition, the blend between them, the next clip's root moved on the floor."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.formats.convert import load
from capd.takes.model import TakeData, TimeMarker
from capd.web.scratchpad import Clip, Recipe, RecipeError, compose, recipe_toml, slerp


@pytest.fixture
def motions(shared_data: Path) -> dict[str, TakeData]:
    folder = shared_data / "bvh"
    return {
        name: load(folder / name)
        for name in ("bandai_walk_normal_002.bvh", "bandai_run_normal_001.bvh", "fairmotion_sinusoidal.bvh")
    }


def test_a_transition_overlaps_the_clips_and_blends_them(motions: dict[str, TakeData]) -> None:
    walk, run = "bandai_walk_normal_002.bvh", "bandai_run_normal_001.bvh"
    overlap = 6
    recipe = Recipe([Clip(walk), Clip(run, 2)], [overlap])
    result = compose(recipe, motions.__getitem__, "walk-run")
    a, b = motions[walk].frames.joints, motions[run].frames.joints
    assert a is not None and b is not None
    count_a = len(a.local_rotations)
    joints = result.frames.joints
    assert joints is not None and result.frame_count == count_a + (len(b.local_rotations) - 2) - overlap
    start = count_a - overlap
    assert np.allclose(joints.local_rotations[:start], a.local_rotations[:start], atol=1e-9)
    tail = b.local_rotations[2 + overlap :]
    assert np.allclose(np.abs(np.sum(joints.local_rotations[start + overlap :] * tail, axis=-1)), 1.0, atol=1e-9)
    # Within the transition each rotation lies between its two sources.
    for i in range(overlap):
        mixed = Rotation.from_quat(joints.local_rotations[start + i])
        first = Rotation.from_quat(a.local_rotations[start + i])
        second = Rotation.from_quat(b.local_rotations[2 + i])
        whole = (first.inv() * second).magnitude()
        assert np.all((first.inv() * mixed).magnitude() <= whole + 1e-9)
    # The run's root continues from where the transition began, on the floor (X, Y); its height is its own.
    root_a, root_b = a.positions[:, 0], b.positions[2:, 0]
    moved = joints.positions[start + overlap :, 0]
    shift = root_a[start, :2] - root_b[0, :2]
    assert np.allclose(moved[:, :2], root_b[overlap:, :2] + shift, atol=1e-9)
    assert np.allclose(moved[:, 2], root_b[overlap:, 2], atol=1e-9)
    assert result.header.rate_hz == pytest.approx(30.0, rel=1e-4)


def test_a_cut_keeps_its_markers_in_time(motions: dict[str, TakeData]) -> None:
    walk = "bandai_walk_normal_002.bvh"
    motions[walk].header.markers = [TimeMarker("early", 0.05), TimeMarker("strike", 0.5)]
    result = compose(Recipe([Clip(walk, 3, 20), Clip(walk)], [0]), motions.__getitem__, "cut")
    assert result.frame_count == 17 + 31
    assert [m.name for m in result.header.markers] == ["strike", "early", "strike"]
    times = [m.time_s for m in result.header.markers]
    assert times == pytest.approx([0.5 - 3 / 30, 17 / 30 + 0.05, 17 / 30 + 0.5], abs=1e-4)  # the BVH's 30.00003 Hz


def test_clips_that_cannot_be_joined_are_refused(motions: dict[str, TakeData]) -> None:
    walk, sine = "bandai_walk_normal_002.bvh", "fairmotion_sinusoidal.bvh"
    with pytest.raises(RecipeError, match="one skeleton"):
        compose(Recipe([Clip(walk), Clip(sine)], [2]), motions.__getitem__, "x")
    with pytest.raises(RecipeError, match="longer than a clip"):
        compose(Recipe([Clip(walk), Clip(walk, 0, 5)], [6]), motions.__getitem__, "x")
    with pytest.raises(RecipeError, match="hold no frame"):
        compose(Recipe([Clip(walk, 40)], []), motions.__getitem__, "x")
    bad: object
    for bad in (
        [],
        {"clips": [{"motion": walk}], "transitions": [3]},
        {"clips": [{"motion": walk, "end": True}]},
        {"clips": [{"motion": 5}]},
        {"clips": [{"motion": walk}], "extra": 1},
    ):
        with pytest.raises(RecipeError):
            Recipe.from_json(bad)


def test_slerp_goes_the_short_way_and_stays_unit() -> None:
    q0 = np.array([[0.0, 0.0, 0.0, 1.0]])
    q1 = -Rotation.from_euler("z", 90, degrees=True).as_quat()[None]  # the same rotation, the other sign
    half = slerp(q0, q1, np.array([[0.5]]))
    assert Rotation.from_quat(half[0]).magnitude() == pytest.approx(np.radians(45))
    assert np.allclose(np.linalg.norm(half, axis=-1), 1.0)
    assert np.allclose(slerp(q0, q0, np.array([[0.3]])), q0)


def test_the_recipe_file_is_a_motion_recipe() -> None:
    recipe = Recipe([Clip('a "quoted" name.bvh', 0, 10), Clip("b.bvh"), Clip("c.bvh", 5)], [4, 0])
    data = tomllib.loads(recipe_toml(recipe, 120.0))
    assert data == {
        "result": "join-2",
        "nodes": {
            "clip-1": {"op": "cut", "inputs": ['a "quoted" name.bvh'], "from": "0f", "to": "10f"},
            "clip-2": {"op": "cut", "inputs": ["b.bvh"], "from": "0f"},
            "clip-3": {"op": "cut", "inputs": ["c.bvh"], "from": "5f"},
            "join-1": {"op": "concat", "inputs": ["clip-1", "clip-2"], "transition": 4 / 120},
            "join-2": {"op": "concat", "inputs": ["join-1", "clip-3"], "transition": 0.0},
        },
    }
    assert tomllib.loads(recipe_toml(Recipe([Clip("a.bvh")], []), 30.0))["result"] == "clip-1"
