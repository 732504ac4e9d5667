"""Every ``capd motion`` operation's BVH imported by Blender's own BVH importer (headless); skipped without Blender."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capd.cli import main
from capd.formats.convert import load
from tests.test_bvh_blender import BLENDER, bench_module
from tests.test_motion_cli import OPERATIONS, RECIPE, RUN, WALK

CM_PER_M = 100.0  # Blender keeps the file's units (capd writes these BVHs in centimetres)


def _blender_agrees(out: Path) -> None:
    """Blender finds every joint and frame of ``out``, with bone heads where capd's FK puts them."""
    assert BLENDER is not None
    report = bench_module().run_blender(BLENDER, out)
    take = load(out)
    names = take.header.layout.names
    assert sorted(report["bones"]) == sorted(names)
    assert report["frames"] == len(take.frames)
    worst = 0.0
    for name, heads in report["heads"].items():
        column = names.index(name)
        for row, frame in zip(heads, (0, len(take.frames) - 1), strict=True):
            worst = max(worst, float(np.abs(np.asarray(row) - take.frames.positions[frame, column] * CM_PER_M).max()))
    assert worst < 1e-3, f"{out.name}: Blender's bone heads are {worst:g} cm from capd's"


@pytest.mark.external
@pytest.mark.skipif(BLENDER is None, reason="blender is not installed (apt-get install blender)")
@pytest.mark.parametrize("case", OPERATIONS, ids=lambda case: case[0])
def test_blender_imports_each_operations_bvh(
    shared_data: Path, tmp_path: Path, case: tuple[str, list[str], list[str], int]
) -> None:
    op, inputs, words, _ = case
    out = tmp_path / f"{op}.bvh"
    assert main(["motion", op, *(str(shared_data / i) for i in inputs), "-o", str(out), *words]) == 0
    _blender_agrees(out)


@pytest.mark.external
@pytest.mark.skipif(BLENDER is None, reason="blender is not installed (apt-get install blender)")
def test_blender_imports_a_composed_and_a_synchronised_bvh(shared_data: Path, tmp_path: Path) -> None:
    recipe = tmp_path / "mix.toml"
    recipe.write_text(RECIPE.format(walk=shared_data / WALK, run=shared_data / RUN))
    assert main(["motion", "compose", str(recipe)]) == 0
    _blender_agrees(tmp_path / "mixed.bvh")
    walk, run = tmp_path / "walk.bvh", tmp_path / "run.bvh"
    assert main(["motion", "mark", str(shared_data / WALK), "-o", str(walk), "--add", "a@0.2", "--add", "b@0.7"]) == 0
    assert main(["motion", "mark", str(shared_data / RUN), "-o", str(run), "--add", "a@0.1", "--add", "b@0.5"]) == 0
    synced = tmp_path / "synced.bvh"
    assert main(["motion", "blend", str(walk), str(run), "-o", str(synced), "--sync", "--weights", "1,1"]) == 0
    _blender_agrees(synced)
