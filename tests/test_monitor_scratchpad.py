"""The scratchpad's recipes evaluated by the motion library on real BVH motions: frame count, the
clips untouched outside the transition, markers moved with their clip, refusals in the library's
words, and the recipe file ``capd motion compose`` reads."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from capd.formats.convert import load
from capd.motion.clip import from_take
from capd.motion.recipe import evaluate, parse_recipe
from capd.takes.model import TakeData, TimeMarker
from capd.web.scratchpad import Clip, Recipe, RecipeError, compose, recipe_document, recipe_toml

WALK, RUN, SINE = "bandai_walk_normal_002.bvh", "bandai_run_normal_001.bvh", "fairmotion_sinusoidal.bvh"


@pytest.fixture
def motions(shared_data: Path) -> dict[str, TakeData]:
    return {name: load(shared_data / "bvh" / name) for name in (WALK, RUN, SINE)}


def test_a_transition_overlaps_the_clips_and_leaves_them_whole_outside_it(motions: dict[str, TakeData]) -> None:
    overlap = 6
    result = compose(Recipe([Clip(WALK), Clip(RUN, 2)], [overlap]), motions.__getitem__, "walk-run")
    a, b = motions[WALK].frames.joints, motions[RUN].frames.joints
    joints = result.frames.joints
    assert a is not None and b is not None and joints is not None
    count_a = len(a.local_rotations)
    assert result.frame_count == count_a + (len(b.local_rotations) - 2) - overlap
    start = count_a - overlap
    # Below the root (which the join turns and moves on the floor) every joint keeps its rotations.
    assert np.allclose(joints.local_rotations[:start, 1:], a.local_rotations[:start, 1:], atol=1e-9)
    tail = joints.local_rotations[start + overlap :, 1:]
    assert np.allclose(np.abs(np.sum(tail * b.local_rotations[2 + overlap :, 1:], axis=-1)), 1.0, atol=1e-9)
    # Within the transition each rotation differs from both sources: it is a blend.
    mixed = joints.local_rotations[start : start + overlap, 1:]
    assert not np.allclose(mixed, a.local_rotations[start:, 1:], atol=1e-6)
    assert result.header.rate_hz == pytest.approx(30.0)


def test_a_cut_keeps_its_markers_in_time(motions: dict[str, TakeData]) -> None:
    motions[WALK].header.markers = [TimeMarker("early", 0.05), TimeMarker("strike", 0.5)]
    result = compose(Recipe([Clip(WALK, 3, 20), Clip(WALK)], [0]), motions.__getitem__, "cut")
    assert result.frame_count == 17 + 31
    assert [m.name for m in result.header.markers] == ["strike", "early", "strike"]
    times = [m.time_s for m in result.header.markers]
    assert times == pytest.approx([0.5 - 3 / 30, 17 / 30 + 0.05, 17 / 30 + 0.5], abs=1e-6)


def test_clips_that_cannot_be_joined_are_refused_with_the_librarys_reason(motions: dict[str, TakeData]) -> None:
    with pytest.raises(RecipeError, match="hierarchy differs"):
        compose(Recipe([Clip(WALK), Clip(SINE)], [2]), motions.__getitem__, "x")
    with pytest.raises(RecipeError, match="longer than"):
        compose(Recipe([Clip(WALK), Clip(WALK, 0, 5)], [6]), motions.__getitem__, "x")
    with pytest.raises(RecipeError, match=r"outside the motion|no frame"):
        compose(Recipe([Clip(WALK, 40)], []), motions.__getitem__, "x")
    bad: object
    for bad in (
        [],
        {"clips": [{"motion": WALK}], "transitions": [3]},
        {"clips": [{"motion": WALK, "end": True}]},
        {"clips": [{"motion": 5}]},
        {"clips": [{"motion": WALK}], "extra": 1},
    ):
        with pytest.raises(RecipeError):
            Recipe.from_json(bad)


def test_the_recipe_file_is_one_capd_motion_compose_runs(motions: dict[str, TakeData]) -> None:
    recipe = Recipe([Clip(WALK, 1, 31), Clip(RUN), Clip(WALK, 5)], [4, 0])
    text = recipe_toml(recipe, 30.0)
    document = tomllib.loads(text)
    assert document == recipe_document(recipe, 30.0)
    assert document["nodes"]["clip-1"] == {"op": "cut", "inputs": [WALK], "from": "1f", "to": "31f"}
    assert document["nodes"]["join-2"] == {"op": "concat", "inputs": ["join-1", "clip-3"], "transition": 0.0}
    assert "# 4 frames at 30 Hz" in text
    motion = evaluate(parse_recipe(document, "x"), lambda name: from_take(motions[name], name), "x")
    assert motion.frame_count == compose(recipe, motions.__getitem__, "x").frame_count == 30 + 24 - 4 + 26
    assert tomllib.loads(recipe_toml(Recipe([Clip('a "quoted".bvh')], []), 30.0))["nodes"]["clip-1"]["inputs"] == [
        'a "quoted".bvh'
    ]
