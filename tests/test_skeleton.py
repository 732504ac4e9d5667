"""Tests of the SDF loader: every shipped file loads, and a bad file reports all its problems."""

from __future__ import annotations

from pathlib import Path

import pytest

from capd.config import build_config
from capd.errors import ConfigError, SkeletonError
from capd.formats.c3d import read_c3d
from capd.options import parse_options
from capd.skeleton import load_sdf, resolve_sdf, shipped_names
from capd.stages import stage_spec

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "c3d"


def test_every_shipped_sdf_loads_with_its_root_first() -> None:
    names = shipped_names()
    expected = {"capd-human", "cmu-41", "plug-in-gait", "bandai-bvh", "cmu-asf", "fastrak-4"}
    assert expected | {"liberty-8", "liberty-16", "unity-humanoid"} <= set(names)
    for name in names:
        skeleton = load_sdf(name)
        assert skeleton.joint_names[0] == skeleton.root
        parents = skeleton.parent_indices()
        assert parents[0] == -1
        assert all(0 <= p < i for i, p in enumerate(parents) if i > 0)


def test_short_name_and_path_give_the_same_skeleton() -> None:
    by_name = load_sdf("cmu-41")
    by_path = load_sdf(str(resolve_sdf("cmu-41")))
    assert by_name.joint_names == by_path.joint_names
    assert by_name.sources["c3d"].links == by_path.sources["c3d"].links


def test_fastrak_rig_maps_the_simulated_channels() -> None:
    channels = load_sdf("fastrak-4").source(kind="sensors").channels
    assert channels == {
        "fastrak-1": "pelvis",
        "fastrak-2": "head",
        "fastrak-3": "left_wrist",
        "fastrak-4": "right_wrist",
    }


def test_unity_mapping_names_unity_bones_for_default_joints() -> None:
    unity = load_sdf("unity-humanoid")
    mapping = unity.sources["capd-human"].joint_names
    default = load_sdf("capd-human")
    assert set(mapping) <= set(default.joints)
    assert mapping["pelvis"] == "Hips"
    assert mapping["left_knee"] == "LeftLowerLeg"
    assert set(mapping.values()) <= set(unity.joints)


@pytest.mark.skipif(not DATA.is_dir(), reason=f"real takes not found at {DATA}")
def test_cmu_marker_set_covers_the_cmu_take_with_its_prefix() -> None:
    source = load_sdf("cmu-41").source(kind="markers")
    labels = read_c3d(DATA / "cmu_85_02.c3d").labels
    keys = {source.label_key(label) for label in labels}
    assert set(source.link_of_marker()) == keys
    assert len(keys) == 41


def test_an_unknown_short_name_lists_the_shipped_files() -> None:
    with pytest.raises(SkeletonError, match=r"shipped SDFs: .*cmu-41"):
        load_sdf("no-such-skeleton")


def test_a_bad_sdf_reports_every_problem_at_once(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(
        """
[skeleton]
name = "bad"

[joints]
a = { offset = [0, 0, 1] }
b = { offset = [0, 0, "far"] }
c = { offset = [0, 0, 1], euler_order = "XXY" }
d = {}
e = {}

[links]
ab = { from = "a", to = "b" }
bz = { from = "b", to = "zed" }
cd = { from = "c", to = "d" }
dc = { from = "d", to = "c" }

[sources.mk]
kind = "markers"
[sources.mk.links]
ab = ["M1", "M2"]
cd = ["M2"]
nolink = ["M3"]
""",
        encoding="utf-8",
    )
    with pytest.raises(SkeletonError) as caught:
        load_sdf(bad)
    text = "\n".join(caught.value.lines())
    assert all(line.startswith(str(bad)) for line in caught.value.lines())
    assert "skeleton.root: missing" in text
    assert "joints.b.offset: expected a list of 3 numbers" in text
    assert "joints.c.euler_order" in text
    assert "links.bz.to: unknown joint 'zed'" in text
    assert "cycle" in text
    assert "marker 'M2' is on two links" in text
    assert "sources.mk.links.nolink: unknown link" in text


def test_a_cycle_and_a_disconnected_joint_are_named(tmp_path: Path) -> None:
    bad = tmp_path / "cycle.toml"
    bad.write_text(
        """
[skeleton]
root = "r"
[joints]
r = {}
x = {}
y = {}
lonely = {}
[links]
rx = { from = "r", to = "x" }
xy = { from = "x", to = "y" }
yx = { from = "y", to = "x" }
""",
        encoding="utf-8",
    )
    with pytest.raises(SkeletonError) as caught:
        load_sdf(bad)
    text = "\n".join(caught.value.lines())
    assert "joint 'x' already has parent 'r'" in text
    assert "joints.lonely: not connected to the root" in text


def test_toml_syntax_error_is_one_problem(tmp_path: Path) -> None:
    bad = tmp_path / "syntax.toml"
    bad.write_text("[skeleton\nroot = 1\n", encoding="utf-8")
    with pytest.raises(SkeletonError, match="not valid TOML"):
        load_sdf(bad)


def test_the_rigs_sdf_is_checked_once_and_stages_that_need_one_say_so() -> None:
    device = {"name": "f", "driver": "fastrak", "link": "sim://fastrak"}
    with pytest.raises(ConfigError) as sensors:  # a fill stage fills markers, with or without an SDF
        build_config({"device": [device], "stage": [{"kind": "fill"}]}, "rig.toml")
    assert [p.where for p in sensors.value.problems] == ["stage[0].kind"]
    kind = "angles"
    with pytest.raises(ConfigError) as missing:
        build_config({"rig": {"sdf": "nope"}, "device": [device], "stage": [{"kind": kind}]}, "rig.toml")
    assert [p.where for p in missing.value.problems] == ["rig.sdf"]
    with pytest.raises(ConfigError) as unset:
        build_config({"device": [device], "stage": [{"kind": kind}]}, "rig.toml")
    assert [p.where for p in unset.value.problems] == ["stage[0]"] and "[rig] sdf" in unset.value.problems[0].what
    with pytest.raises(ConfigError) as moved:
        build_config({"rig": {"sdf": "cmu-41"}, "device": [device], "stage": [{"kind": kind, "sdf": "cmu-41"}]},
                     "rig.toml")  # fmt: skip
    assert [p.where for p in moved.value.problems] == ["stage[0].sdf"]
    good = build_config({"rig": {"sdf": "cmu-41"}, "device": [device], "stage": [{"kind": kind}]}, "rig.toml")
    assert good.rig.sdf == "cmu-41"
    smooth = stage_spec("smooth")
    assert smooth is not None and parse_options(smooth.options, {"beta": -1}, "s")[0] is None
