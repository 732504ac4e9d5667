"""BVH round trip: joint positions by forward kinematics, fed back through angle extraction."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.cli import main
from capd.formats.bvh import bvh_to_take, read_bvh
from capd.processing.paper_angles import relative_angles
from capd.skeleton import Skeleton, load_sdf
from capd.stages.angles import JointModel
from capd.takes.model import TakeData

BVH = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bvh"
FILES = ["bandai_walk_normal_002.bvh", "bandai_run_normal_001.bvh", "fairmotion_sinusoidal.bvh"]

needs_data = pytest.mark.skipif(not BVH.is_dir(), reason=f"BVH files not found at {BVH}")


def _sdf_for(take: TakeData, folder: Path) -> Skeleton:
    """An SDF written from a take's skeleton, end sites as ``<joint>_end`` joints."""
    skeleton = take.header.skeleton
    assert skeleton is not None
    joints, links, mapping = [], [], []
    for joint in skeleton.joints:
        joints.append(f"{joint.name} = {{ offset = {list(joint.offset)} }}")
        mapping.append(f'{joint.name} = "{joint.name}"')
        if joint.parent >= 0:
            links.append(f'{joint.name} = {{ from = "{skeleton.joints[joint.parent].name}", to = "{joint.name}" }}')
        if joint.end_site is not None:
            joints.append(f"{joint.name}_end = {{ offset = {list(joint.end_site)} }}")
            links.append(f'{joint.name}_end = {{ from = "{joint.name}", to = "{joint.name}_end" }}')
            mapping.append(f'{joint.name}_end = "{joint.name}_end"')
    text = "\n".join(
        [
            "[skeleton]",
            f'root = "{skeleton.joints[0].name}"',
            "[joints]",
            *joints,
            "[links]",
            *links,
            "[sources.bvh]",
            'kind = "joints"',
            "[sources.bvh.joints]",
            *mapping,
        ]
    )
    path = folder / "from_bvh.toml"
    path.write_text(text + "\n", encoding="utf-8")
    return load_sdf(path)


def _channels(take: TakeData) -> tuple[list[str], np.ndarray]:
    """Joint and end-site names and their FK positions (T, C, 3)."""
    skeleton = take.header.skeleton
    block = take.frames.joints
    assert skeleton is not None and block is not None
    sites = skeleton.end_site_positions(block.positions, block.global_rotations)
    names = list(skeleton.names) + [f"{name}_end" for name in sites]
    ends = [site[:, None, :] for site in sites.values()]
    return names, np.concatenate([block.positions, *ends], axis=1)


@needs_data
@pytest.mark.parametrize("name", FILES)
def test_bone_directions_survive_angle_extraction(name: str, tmp_path: Path) -> None:
    take = bvh_to_take(read_bvh(BVH / name), name)
    skeleton = _sdf_for(take, tmp_path)
    names, positions = _channels(take)
    model = JointModel(skeleton, skeleton.source("bvh"), names)
    angles = model.angles(positions, np.ones(positions.shape[:2], dtype=bool))
    assert angles.rotations_valid.all()
    worst = 0.0
    for joint, parent in enumerate(model.parents):
        if parent < 0:
            continue
        actual = angles.positions[:, joint] - angles.positions[:, parent]
        if np.linalg.norm(model.rest[joint]) < 1e-6:
            continue
        rebuilt = Rotation.from_quat(angles.global_rotations[:, parent]).apply(model.rest[joint])
        cosine = np.sum(actual * rebuilt, axis=1) / np.linalg.norm(actual, axis=1) / np.linalg.norm(rebuilt, axis=1)
        worst = max(worst, float(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))).max()))
    assert worst < 0.5, f"worst bone direction error {worst:.3f}°"


@needs_data
@pytest.mark.parametrize("name", FILES)
def test_paper_relative_angles_agree_with_the_files_rotations(name: str, tmp_path: Path) -> None:
    take = bvh_to_take(read_bvh(BVH / name), name)
    skeleton = _sdf_for(take, tmp_path)
    names, positions = _channels(take)
    model = JointModel(skeleton, skeleton.source("bvh"), names)
    angles = model.angles(positions, np.ones(positions.shape[:2], dtype=bool), min_projection_m=1e-4)
    file_skeleton = take.header.skeleton
    block = take.frames.joints
    assert file_skeleton is not None and block is not None
    translations = file_skeleton.local_translations(block.positions, block.global_rotations)
    index = {n: i for i, n in enumerate(file_skeleton.names)}
    vectors = np.full(angles.link_vectors.shape, np.nan)
    for link, (proximal, distal) in enumerate(model.link_ends):
        parent = index[model.names[proximal]]
        child = model.names[distal]
        local = (
            translations[:, index[child]]
            if child in index
            else np.asarray(file_skeleton.joints[parent].end_site)[None, :]
        )
        vectors[:, link] = Rotation.from_quat(block.global_rotations[:, parent]).apply(local)
    entering = np.where((model.entering >= 0)[None, :, None], vectors[:, np.maximum(model.entering, 0)], np.nan)
    expected = relative_angles(entering, vectors, 1e-4)
    both = np.isfinite(expected) & np.isfinite(angles.relative_deg)
    assert both.sum() > 0
    assert np.array_equal(np.isfinite(expected), np.isfinite(angles.relative_deg))
    difference = np.abs((angles.relative_deg[both] - expected[both] + 180.0) % 360.0 - 180.0)
    assert difference.max() < 1e-6


@needs_data
def test_shipped_bandai_sdf_matches_the_files_skeleton() -> None:
    take = bvh_to_take(read_bvh(BVH / FILES[0]), FILES[0])
    shipped = load_sdf("bandai-bvh")
    assert take.header.skeleton is not None
    for joint in take.header.skeleton.joints:
        assert np.allclose(shipped.joints[joint.name].offset, joint.offset, atol=1e-6)


@needs_data
def test_angles_command_on_bvh_uses_the_files_rotations(tmp_path: Path) -> None:
    out = tmp_path / "walk.csv"
    assert main(["angles", str(BVH / FILES[0]), "--sdf", "bandai-bvh", "-o", str(out)]) == 0
    lines = [line for line in out.read_text(encoding="utf-8").splitlines() if not line.startswith("#")]
    header = lines[0].split(",")
    assert len(lines) == 1 + 31
    column = header.index("LowerLeg_L:Y:deg")
    bvh = read_bvh(BVH / FILES[0])
    take = bvh_to_take(bvh, FILES[0])
    block = take.frames.joints
    assert block is not None
    knee = list(block.names).index("LowerLeg_L")
    # The SDF restates the file's Z X Y order about capd's axes with signs that give back its angles.
    first_angle = bvh.values[:, sum(len(j.channels) for j in bvh.joints[:knee]) + 3]
    values = np.array([float(line.split(",")[column]) for line in lines[1:]])
    assert np.allclose(values, first_angle, atol=1e-3)
