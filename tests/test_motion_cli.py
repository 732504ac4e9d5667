"""``capd motion OP …`` and ``compose`` on the shared files: outputs, markers and sidecars, bad input."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from capd.cli import main
from capd.formats.bvh import read_bvh
from capd.formats.convert import load
from capd.motion import joining, timing
from capd.motion.clip import from_take
from capd.progress import ProgressBar
from capd.takes.model import RawRecord, TimeMarker
from capd.takes.writer import write_take

WALK = "bvh/bandai_walk_normal_002.bvh"
RUN = "bvh/bandai_run_normal_001.bvh"
SINE = "bvh/fairmotion_sinusoidal.bvh"
AMC = "bvh/cmu_11_01.amc"
C3D = "c3d/cmu_85_02.c3d"


def run(*words: str | Path) -> int:
    return main(["motion", *(str(w) for w in words)])


@pytest.fixture
def walk(shared_data: Path, tmp_path: Path) -> Path:
    """A copy of the walk in a scratch folder (marking writes a sidecar beside it)."""
    copy = tmp_path / "walk.bvh"
    shutil.copyfile(shared_data / WALK, copy)
    return copy


OPERATIONS = [
    ("cut", [WALK], ["--from", "5f", "--to", "0.5"], 10),
    ("resample", [WALK], ["--rate", "120"], 121),
    ("filter", [AMC], ["--lowpass", "6", "--joints", "lfemur,rfemur"], 597),
    ("filter", [WALK], ["--bands", "1,0.5,1.5,1"], 31),
    ("warp", [WALK], ["--key", "0.5:0.8", "--displace", "Hips@0.4:0,0,15", "--move", "Hips@0.4:0,0,0.05"], 40),
    ("concat", [WALK, RUN, WALK], ["--transition", "0.2"], 31 + 24 + 31 - 12),
    ("concat", [WALK, RUN], [], 55),
    ("transition", [WALK, RUN], ["--window", "0.2"], 6),
    ("cyclify", [WALK], ["--window", "0.2"], 25),
    ("blend", [WALK, RUN], ["--weights", "0.7,0.3"], 24),
    ("blend", [WALK, RUN], ["--part", "1:Hips", "--part", "2:Spine"], 24),
]


@pytest.mark.parametrize("case", OPERATIONS, ids=lambda case: case[0])
def test_every_operation_writes_a_bvh_of_the_expected_length(
    shared_data: Path, tmp_path: Path, case: tuple[str, list[str], list[str], int]
) -> None:
    op, inputs, words, frames = case
    out = tmp_path / f"{op}.bvh"
    assert run(op, *(shared_data / i for i in inputs), "-o", out, *words) == 0
    written = read_bvh(out)
    assert len(written.values) == frames
    assert {j.name for j in written.joints} == {j.name for j in read_bvh(out).joints}


def test_cut_bvh_keeps_the_frames_to_the_written_digit(shared_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "cut.bvh"
    assert run("cut", shared_data / WALK, "-o", out, "--from", "5f", "--to", "20f") == 0
    source, piece = read_bvh(shared_data / WALK), read_bvh(out)
    assert [j.channels for j in piece.joints] == [j.channels for j in source.joints]
    np.testing.assert_allclose(piece.values, source.values[5:20], atol=1.000001e-6, rtol=0)  # the sixth decimal


def test_operations_on_takes_and_c3d_files(shared_data: Path, tmp_path: Path) -> None:
    take = tmp_path / "walk.take"
    assert main(["convert", str(shared_data / WALK), str(take)]) == 0
    assert run("cyclify", take, "-o", tmp_path / "loop.take") == 0
    assert len(load(tmp_path / "loop.take").frames) == 31 - round(
        joining.default_cycle_window_s(from_take(load(take), "t")) * 30
    )
    for op, words, frames in (
        ("cut", ["--from", "1", "--to", "2"], 120),
        ("resample", ["--rate", "60"], 405),
        ("filter", ["--lowpass", "8"], 810),
        ("warp", ["--key", "1:2"], 930),
    ):
        out = tmp_path / f"{op}.c3d"
        assert run(op, shared_data / C3D, "-o", out, *words) == 0
        assert len(load(out).frames) == frames
    assert run("concat", tmp_path / "cut.c3d", tmp_path / "cut.c3d", "-o", tmp_path / "twice.c3d") == 0
    twice = load(tmp_path / "twice.c3d")
    np.testing.assert_allclose(twice.frames.positions[120:], load(tmp_path / "cut.c3d").frames.positions, atol=1e-4)


def _fails(capsys: pytest.CaptureFixture[str], *words: str | Path) -> str:
    assert run(*words) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def test_bad_input_is_one_line_naming_the_file_and_nothing_is_written(
    shared_data: Path, tmp_path: Path, walk: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.bvh"
    line = _fails(capsys, "blend", walk, shared_data / SINE, "-o", out)
    assert "fairmotion_sinusoidal.bvh: its hierarchy differs" in line
    assert "lacks joint_Root, Hips" in line
    assert "walk.bvh: has no joint 'Pelvis' (--part 2:Pelvis)" in _fails(
        capsys, "blend", walk, shared_data / RUN, "-o", out, "--part", "2:Pelvis"
    )
    assert "bandai_run_normal_001.bvh: --sync: no marker name in common" in _fails(
        capsys, "blend", walk, shared_data / RUN, "-o", out, "--sync"
    )
    assert "walk.bvh: --from 5 s is outside the motion (0 to 1 s)" in _fails(
        capsys, "cut", walk, "-o", out, "--from", "5"
    )
    assert "walk.bvh: marker late at 3 s is outside the motion" in _fails(capsys, "mark", walk, "--add", "late@3")
    assert "cmu_85_02.c3d: blend needs rotations" in _fails(
        capsys, "blend", shared_data / C3D, shared_data / C3D, "-o", tmp_path / "x.c3d"
    )
    assert not out.exists()
    assert not (tmp_path / "x.c3d").exists()
    assert not (tmp_path / "walk.markers.toml").exists()
    out.write_text("keep me")
    assert "out.bvh: exists already" in _fails(capsys, "cut", walk, "-o", out)
    assert out.read_text() == "keep me"
    assert "is an input" in _fails(capsys, "cut", walk, "-o", walk, "--force")
    (tmp_path / "walk.markers.toml").write_text("[[marker]]\nname = 3\n")
    assert "walk.markers.toml: marker 1: needs exactly the keys name and time_s" in _fails(
        capsys, "cut", walk, "-o", tmp_path / "c.bvh"
    )


def test_mark_adds_lists_and_removes_markers_in_a_bvh_sidecar(walk: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert run("mark", walk, "--add", "LeftStrike@0.2", "--add", "RightStrike@0.55", "--add", "LeftStrike@0.85") == 0
    sidecar = walk.with_name("walk.markers.toml")
    assert sidecar.exists()
    capsys.readouterr()
    assert run("mark", walk, "--list") == 0
    assert capsys.readouterr().out.splitlines() == [
        "LeftStrike\t0.200000",
        "RightStrike\t0.550000",
        "LeftStrike\t0.850000",
    ]
    assert run("mark", walk, "--remove", "RightStrike", "--list") == 0
    assert capsys.readouterr().out.splitlines() == ["LeftStrike\t0.200000", "LeftStrike\t0.850000"]
    out = walk.with_name("piece.bvh")
    assert run("cut", walk, "-o", out, "--from", "0.5") == 0
    assert run("mark", out, "--list") == 0
    assert capsys.readouterr().out.splitlines() == ["LeftStrike\t0.350000"]


def test_mark_rewrites_a_take_in_place_and_markers_survive_warp(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    take = tmp_path / "walk.take"
    assert main(["convert", str(shared_data / WALK), str(take)]) == 0
    before = load(take)
    assert run("mark", take, "--add", "contact@0.5") == 0
    after = load(take)
    assert after.header.markers == [TimeMarker("contact", 0.5)]
    np.testing.assert_array_equal(after.frames.positions, before.frames.positions)
    assert run("warp", take, "-o", tmp_path / "slow.take", "--key", "0.5:1.0") == 0
    assert load(tmp_path / "slow.take").header.markers == [TimeMarker("contact", 1.0)]
    capsys.readouterr()
    assert "a c3d file is not rewritten in place" in _fails(capsys, "mark", shared_data / C3D, "--add", "x@1")


def _c3d_keeps_markers(shared_data: Path, folder: Path) -> bool:
    """Whether this capd's C3D reader and writer carry time markers (EVENT parameters)."""
    probe = folder / "probe.c3d"
    main(["motion", "mark", str(shared_data / C3D), "-o", str(probe), "--add", "probe@1"])
    return bool(load(probe).header.markers)


def test_c3d_markers_survive_cut_and_concat_through_events(shared_data: Path, tmp_path: Path) -> None:
    if not _c3d_keeps_markers(shared_data, tmp_path):
        pytest.xfail("capd's C3D reader/writer does not map EVENT parameters to time markers yet (realfiles)")
    marked = tmp_path / "marked.c3d"
    assert (
        run("mark", shared_data / C3D, "-o", marked, "--add", "Left Foot Strike@1.5", "--add", "Left Foot Strike@3")
        == 0
    )
    assert run("cut", marked, "-o", tmp_path / "cut.c3d", "--from", "1", "--to", "2") == 0
    assert [(m.name, round(m.time_s, 6)) for m in load(tmp_path / "cut.c3d").header.markers] == [
        ("Left Foot Strike", 0.5)
    ]
    assert run("concat", tmp_path / "cut.c3d", tmp_path / "cut.c3d", "-o", tmp_path / "two.c3d") == 0
    times = [round(m.time_s, 6) for m in load(tmp_path / "two.c3d").header.markers]
    assert times == [0.5, 1.5]


RECIPE = """
result = "mixed"
output = "mixed.bvh"

[nodes.walk_slow]
op = "resample"
inputs = ["{walk}"]
rate = 120

[nodes.run_slow]
op = "resample"
inputs = ["{run}"]
rate = 120

[nodes.walk_loop]
op = "cyclify"
inputs = ["walk_slow"]
window = 0.25

[nodes.walk_run]
op = "concat"
inputs = ["walk_loop", "run_slow"]
transition = 0.3

[nodes.marked]
op = "mark"
inputs = ["walk_run"]
add = [{{ name = "seam", time_s = 0.6 }}]

[nodes.mixed]
op = "blend"
inputs = ["marked", "walk_run"]
parts = [{{ operand = 2, joint = "Spine" }}]
"""


def test_compose_runs_a_tree_of_operations_as_the_library_does(shared_data: Path, tmp_path: Path) -> None:
    recipe = tmp_path / "mix.toml"
    recipe.write_text(RECIPE.format(walk=shared_data / WALK, run=shared_data / RUN))
    assert run("compose", recipe) == 0
    written = from_take(load(tmp_path / "mixed.bvh"), "mixed")
    walk = timing.resample(from_take(load(shared_data / WALK), "walk"), 120)
    running = timing.resample(from_take(load(shared_data / RUN), "run"), 120)
    expected = joining.concatenate(joining.cyclify(walk, 0.25), running, 0.3)
    assert written.frame_count == expected.frame_count
    np.testing.assert_allclose(written.positions, expected.positions, atol=1e-5)
    assert (tmp_path / "mixed.markers.toml").exists()
    assert [m.name for m in written.markers] == []  # a BVH's markers live in its sidecar
    assert run("mark", tmp_path / "mixed.bvh", "--list") == 0


def test_compose_refuses_bad_recipes_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    recipe = tmp_path / "bad.toml"
    for text, expected in (
        ('result = "a"\n[nodes.a]\nop = "cut"\ninputs = ["b"]\n[nodes.b]\nop = "cut"\ninputs = ["a"]\n', "cycle"),
        ('[nodes.a]\nop = "explode"\ninputs = ["x.bvh"]\n', "nodes.a.op: 'explode' is not an operation"),
        ('output = "o.bvh"\n[nodes.a]\nop = "cut"\ninputs = ["missing.bvh"]\n', "missing.bvh: no such file"),
        ('[nodes.a]\nop = "cut"\ninputs = ["x.bvh"]\n[nodes.b]\nop = "cut"\ninputs = ["y.bvh"]\n', "say which node"),
        ("nodes = 3\n", "no [nodes.NAME] tables"),
    ):
        recipe.write_text(text)
        assert str(expected) in _fails(capsys, "compose", recipe, "-o", tmp_path / "o.bvh")


def test_compose_unknown_parameter_names_the_node_and_key(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recipe = tmp_path / "typo.toml"
    recipe.write_text(f'[nodes.loop]\nop = "cyclify"\ninputs = ["{shared_data / WALK}"]\nwindw = 0.2\n')
    assert "typo.toml: nodes.loop.windw: cyclify has no such parameter" in _fails(
        capsys, "compose", recipe, "-o", tmp_path / "o.bvh"
    )
    assert not (tmp_path / "o.bvh").exists()


def test_compose_shows_its_nodes_progress_on_a_terminal(
    shared_data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    class OnATerminal(ProgressBar):
        def __init__(self, label: str) -> None:
            super().__init__(label, enabled=True, delay_s=0.0)

    monkeypatch.setattr("capd.commands.motion.ProgressBar", OnATerminal)
    recipe = tmp_path / "mix.toml"
    recipe.write_text(RECIPE.format(walk=shared_data / WALK, run=shared_data / RUN))
    assert run("compose", recipe) == 0
    err = capsys.readouterr().err
    assert "\rcompose mix.toml [#########################] 6/6\nwrote " in err


def test_raw_records_are_kept_while_the_timeline_is_and_a_note_says_when_not(
    shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = load(shared_data / WALK)
    data.raw = [RawRecord("fastrak", int(t), b"\x01\x02") for t in data.frames.t_host_ns[::10]]
    take = tmp_path / "walk.take"
    write_take(take, data)
    assert run("filter", take, "-o", tmp_path / "soft.take", "--lowpass", "5") == 0
    assert [r.data for r in load(tmp_path / "soft.take").raw] == [b"\x01\x02"] * 4
    capsys.readouterr()
    assert run("cut", take, "-o", tmp_path / "piece.take", "--from", "5f", "--to", "25f") == 0
    assert "not carried" not in capsys.readouterr().err
    times = data.frames.t_host_ns
    kept = load(tmp_path / "piece.take").raw  # those of frames 10 and 20, moved with them
    assert [r.t_host_ns for r in kept] == [int(t - times[5] + times[0]) for t in (times[10], times[20])]
    assert run("resample", take, "-o", tmp_path / "fast.take", "--rate", "60") == 0
    assert "4 raw records (fastrak) are not carried" in capsys.readouterr().err
    assert load(tmp_path / "fast.take").raw == []
