"""Conversion round trips on every real file in ../shared/data, through takes on disk.

C3D → take → C3D keeps values within the storage resolution, gaps, labels and rate; capd's
C3D files read the same in ezc3d and the ``c3d`` package; BVH → take → BVH keeps every channel
within 1e-4; ASF/AMC → take → BVH gives the ASF/AMC's own joint positions (forward kinematics
written out here, independently of capd's) within 0.1 mm.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import c3d as c3d_package
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.formats.bvh import axis_matrix, read_bvh
from capd.formats.c3d import read_c3d
from capd.formats.convert import ConvertOptions, convert, load
from capd.frame import Channel, ChannelKind, RigLayout
from capd.takes.model import FrameBlock, TakeData, TakeHeader, regular_times_ns
from capd.takes.reader import read_take
from capd.takes.writer import write_take

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
C3D_FILES = sorted((DATA / "c3d").glob("*.c3d")) if DATA.is_dir() else []
BVH_FILES = sorted((DATA / "bvh").glob("*.bvh")) if DATA.is_dir() else []
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}")


@needs_data
@pytest.mark.parametrize("source", C3D_FILES, ids=lambda p: p.name)
def test_c3d_to_take_to_c3d_keeps_values_gaps_labels_and_rate(tmp_path: Path, source: Path) -> None:
    take_path = tmp_path / "x.take"
    back_path = tmp_path / "back.c3d"
    convert(str(source), str(take_path), ConvertOptions())
    convert(str(take_path), str(back_path), ConvertOptions())
    original = read_c3d(source)
    back = read_c3d(back_path)
    assert back.labels == original.labels
    assert back.rate_hz == original.rate_hz
    assert back.first_frame == original.first_frame
    np.testing.assert_array_equal(back.valid, original.valid)
    assert np.all(back.positions[~back.valid] == 0.0)
    # capd writes float32 millimetres: half a unit in the last place of the largest coordinate
    resolution_m = float(np.spacing(np.float32(np.abs(original.positions).max() * 1e3))) * 1e-3
    np.testing.assert_allclose(back.positions, original.positions, rtol=0, atol=resolution_m)
    # one residual step: the file's own POINT:SCALE (kept when the residuals fit it), or one byte of steps
    own_step_m = abs(original.parameters.get("POINT:SCALE").number()) * original.metres_per_unit  # type: ignore[union-attr]
    residual_step_m = max(1e-5, float(original.residual.max()) / 255, own_step_m) * 1.001
    np.testing.assert_allclose(back.residual, original.residual, rtol=0, atol=residual_step_m)


@pytest.mark.slow
def test_a_take_longer_than_65535_frames_goes_to_c3d_and_back(tmp_path: Path) -> None:
    count = 70_000
    layout = RigLayout("long", [Channel(name, ChannelKind.MARKER, "cam", i) for i, name in enumerate("AB")])
    block = FrameBlock.of_size(count, 2)
    block.t_host_ns = regular_times_ns(0, count, 240.0)
    block.positions = np.random.default_rng(3).uniform(-2, 2, size=(count, 2, 3))
    block.valid[:] = True
    block.valid[1000:1010, 1] = False
    block.positions[~block.valid] = 0.0
    write_take(tmp_path / "long.take", TakeData(TakeHeader(layout, 240.0, 0, 0), block))
    convert(str(tmp_path / "long.take"), str(tmp_path / "long.c3d"), ConvertOptions())
    back = read_c3d(tmp_path / "long.c3d")
    assert back.frame_count == count
    assert back.rate_hz == 240.0
    np.testing.assert_array_equal(back.valid, block.valid)
    np.testing.assert_allclose(back.positions, block.positions, rtol=0, atol=1e-6)


@needs_data
def test_intel_float_and_mips_integer_takes_hold_the_same_values(tmp_path: Path) -> None:
    takes = []
    for name in ("pc_real.c3d", "sgi_int.c3d"):
        convert(str(DATA / "c3d" / name), str(tmp_path / f"{name}.take"), ConvertOptions())
        takes.append(read_take(tmp_path / f"{name}.take"))
    intel, mips = takes
    assert intel.header.layout.names == mips.header.layout.names
    np.testing.assert_array_equal(intel.frames.valid, mips.frames.valid)
    difference = np.abs(intel.frames.positions - mips.frames.positions)[intel.frames.valid]
    assert difference.max() <= 0.29e-3


@needs_data
@pytest.mark.parametrize("source", C3D_FILES[:2] + C3D_FILES[-1:], ids=lambda p: p.name)
def test_capd_c3d_reads_the_same_in_ezc3d_and_the_c3d_package(tmp_path: Path, source: Path) -> None:
    ezc3d = pytest.importorskip("ezc3d")
    written = tmp_path / "capd.c3d"
    convert(str(source), str(tmp_path / "x.take"), ConvertOptions())
    convert(str(tmp_path / "x.take"), str(written), ConvertOptions())
    by_ezc3d = ezc3d.c3d(str(written))
    ez_points = np.asarray(by_ezc3d["data"]["points"])[:3]  # (3, N, T) in the file's units
    ez_labels = list(by_ezc3d["parameters"]["POINT"]["LABELS"]["value"])
    with written.open("rb") as handle, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = c3d_package.Reader(handle)
        package_points = np.stack([points[:, :4] for _, points, _ in reader.read_frames()])  # (T, N, 4)
        package_labels = [label.strip() for label in reader.point_labels]
    assert ez_labels == package_labels
    ez = np.transpose(ez_points, (2, 1, 0))
    present = ~np.isnan(ez).any(axis=2)
    # Both mark the same samples missing (residual -1; the package's writer leaves stale
    # coordinates under that mark, which every reader ignores) and agree on every value.
    np.testing.assert_array_equal(present, package_points[:, :, 3] >= 0)
    np.testing.assert_array_equal(ez[present], package_points[:, :, :3][present])
    np.testing.assert_array_equal(present, read_c3d(written).valid)


@needs_data
@pytest.mark.parametrize("source", BVH_FILES, ids=lambda p: p.name)
def test_bvh_to_take_to_bvh_keeps_every_channel(tmp_path: Path, source: Path) -> None:
    convert(str(source), str(tmp_path / "x.take"), ConvertOptions())
    convert(str(tmp_path / "x.take"), str(tmp_path / "back.bvh"), ConvertOptions())
    original = read_bvh(source)
    back = read_bvh(tmp_path / "back.bvh")
    assert [j.name for j in back.joints] == [j.name for j in original.joints]
    assert [j.channels for j in back.joints] == [j.channels for j in original.joints]
    assert back.values.shape == original.values.shape
    assert abs(back.frame_time_s - original.frame_time_s) < 1e-9
    np.testing.assert_allclose(back.values, original.values, rtol=0, atol=1e-4)
    for a, b in zip(original.joints, back.joints, strict=True):
        np.testing.assert_allclose(a.offset, b.offset, rtol=0, atol=1e-4)
        assert (a.end_site is None) == (b.end_site is None)


@needs_data
@pytest.mark.parametrize("order", ["XYZ", "YZX"])
def test_bvh_written_in_another_order_has_the_same_joint_positions(tmp_path: Path, order: str) -> None:
    source = DATA / "bvh" / "bandai_walk_normal_002.bvh"
    reordered = tmp_path / "reordered.bvh"
    convert(str(source), str(reordered), ConvertOptions(order=order))
    assert all(j.rotation_order == order for j in read_bvh(reordered).joints)
    original = load(source)
    back = load(reordered)
    np.testing.assert_allclose(back.frames.positions, original.frames.positions, rtol=0, atol=1e-6)


def _amc_positions_by_independent_fk(asf: Path, amc: Path) -> dict[str, np.ndarray]:
    """Each bone's end point per frame (metres, capd's axes), computed from the ASF/AMC text alone
    with the CMU convention: G = G_parent · C · M · C⁻¹, end = start + length · G · direction."""
    bones: dict[str, dict[str, object]] = {}
    parents: dict[str, str] = {}
    section = ""
    current: dict[str, object] = {}
    for raw in asf.read_text().splitlines():
        words = raw.split()
        if not words or words[0].startswith("#"):
            continue
        if words[0].startswith(":"):
            section = words[0]
            continue
        if section == ":bonedata":
            if words[0] == "begin":
                current = {"dof": []}
            elif words[0] == "end":
                bones[str(current["name"])] = current
            elif words[0] in ("name", "direction", "length", "axis", "dof"):
                current[words[0]] = words[1] if words[0] == "name" else words[1:]
        elif section == ":hierarchy" and words[0] not in ("begin", "end"):
            for child in words[1:]:
                parents[child] = words[0]
    scale = 0.0254 / 0.45
    frames: list[dict[str, list[float]]] = []
    for raw in amc.read_text().splitlines():
        words = raw.split()
        if not words or words[0].startswith(("#", ":")):
            continue
        if len(words) == 1 and words[0].isdigit():
            frames.append({})
        else:
            frames[-1][words[0]] = [float(w) for w in words[1:]]
    to_capd = axis_matrix("y")
    ends: dict[str, np.ndarray] = {name: np.zeros((len(frames), 3)) for name in bones}
    for t, frame in enumerate(frames):
        root = frame["root"]
        matrices = {"root": Rotation.from_euler("xyz", root[3:], degrees=True).as_matrix()}
        points = {"root": np.array(root[:3])}
        pending = list(bones)
        while pending:
            for name in list(pending):
                parent = parents[name]
                if parent not in matrices:
                    continue
                bone = bones[name]
                axis_values = [float(v) for v in bone["axis"][:3]]  # type: ignore[index]
                c = Rotation.from_euler("xyz", axis_values, degrees=True).as_matrix()
                angles = dict.fromkeys(("rx", "ry", "rz"), 0.0)
                for dof, value in zip(bone["dof"], frame.get(name, []), strict=False):  # type: ignore[call-overload]
                    angles[dof] = value
                m = Rotation.from_euler("xyz", [angles["rx"], angles["ry"], angles["rz"]], degrees=True).as_matrix()
                matrices[name] = matrices[parent] @ c @ m @ c.T
                direction = np.array([float(v) for v in bone["direction"]])  # type: ignore[attr-defined]
                length = float(bone["length"][0])  # type: ignore[index]
                points[name] = points[parent] + length * matrices[name] @ direction
                pending.remove(name)
        for name in bones:
            ends[name][t] = to_capd @ (points[name] * scale)
    return ends


@needs_data
@pytest.mark.slow
def test_asf_amc_to_take_to_bvh_gives_the_asf_amc_joint_positions(tmp_path: Path) -> None:
    amc = DATA / "bvh" / "cmu_11_01.amc"
    asf = DATA / "bvh" / "cmu_11.asf"
    convert(str(amc), str(tmp_path / "x.take"), ConvertOptions())
    convert(str(tmp_path / "x.take"), str(tmp_path / "x.bvh"), ConvertOptions())
    expected = _amc_positions_by_independent_fk(asf, amc)
    exported = load(tmp_path / "x.bvh")
    skeleton = exported.header.skeleton
    joints = exported.frames.joints
    assert skeleton is not None
    assert joints is not None
    names = skeleton.names
    sites = skeleton.end_site_positions(joints.positions, joints.global_rotations)
    assert len(exported.frames) == len(next(iter(expected.values())))
    for bone, ends in expected.items():
        children = [j.name for j in skeleton.joints if j.parent == names.index(bone)]
        found = joints.positions[:, names.index(children[0])] if children else sites[bone]
        error_mm = np.abs(found - ends).max() * 1e3
        assert error_mm <= 0.1, f"{bone}: {error_mm:.4f} mm"
