"""capd's BVH files in Blender's own BVH importer (Debian's blender, headless); skipped without it."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "bvh"
BLENDER = shutil.which("blender")


def bench_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("blender_bvh_check", ROOT / "bench" / "blender_bvh_check.py")
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.external
@pytest.mark.skipif(BLENDER is None, reason="blender is not installed (apt-get install blender)")
@pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}")
@pytest.mark.parametrize("source", ["bandai_walk_normal_002.bvh", "cmu_11_01.amc"])
@pytest.mark.slow
def test_blender_imports_capd_bvh_with_every_joint_and_frame(tmp_path: Path, source: str) -> None:
    assert BLENDER is not None
    result = bench_module().check(BLENDER, DATA / source, tmp_path)
    assert result["same_joint_names"], result
    assert result["bones_in_blender"] == result["joints_in_capd"]
    assert result["frames_in_blender"] == result["frames_in_capd"]
    assert result["largest_head_difference_cm"] < 1e-3
