"""BVH files as other tools write them, and malformed ones, through ``capd convert``.

Channel orders per joint (``Zrotation Xrotation Yrotation`` and others), 3-, 6- and 9-channel
joints (scale channels), a root with position channels only, End Sites, CRLF line ends, tabs,
scientific notation, a motion with a ``Frame Time:`` and no ``Frames:`` line. Joint positions are
checked against forward kinematics written here with scipy, in the file's own axes; every
malformed file gives one line naming it, exit 2, and no output (an existing one untouched).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from capd.cli import main
from capd.formats.bvh import axis_matrix, parse_bvh, read_bvh
from capd.formats.convert import ConvertOptions, convert, load

# name, parent, offset (cm, Y up), channels
JOINTS: list[tuple[str, int, tuple[float, float, float], list[str]]] = [
    ("root", -1, (0.0, 90.0, 0.0), ["Xposition", "Yposition", "Zposition"]),  # position only
    ("pelvis", 0, (0.0, 5.0, 0.0), ["Zrotation", "Xrotation", "Yrotation"]),
    ("thigh", 1, (10.0, -5.0, 0.0), ["Yrotation", "Xrotation", "Zrotation"]),
    ("shin", 2, (0.0, -40.0, 1.5), ["Xrotation", "Zrotation", "Yrotation"]),
    ("chest", 1, (0.0, 20.0, 0.0), ["Zrotation", "Yrotation", "Xrotation", "Xposition", "Zposition", "Yposition"]),
    (
        "head",
        4,
        (0.0, 25.0, 0.0),
        ["Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation", "Xscale", "Yscale", "Zscale"],
    ),
]
SITES = {"shin": (0.0, -42.0, 5.0), "head": (0.0, 12.0, 0.0)}
WIDTH = sum(len(channels) for *_, channels in JOINTS)
FRAMES = 40


def motion(frames: int = FRAMES) -> np.ndarray:
    """Values in channel order: angles within ±80°, positions in cm, scales 1; all exact in binary
    at four decimals or fewer, so every notation states the same numbers."""
    t = np.arange(frames)[:, None]
    values = np.round(60.0 * np.sin(0.1 * t + np.arange(WIDTH)) * 16) / 16
    column = 0
    for _, _, _, channels in JOINTS:
        for channel in channels:
            if channel.endswith("scale"):
                values[:, column] = 1.0
            column += 1
    return values


def bvh_text(
    values: np.ndarray,
    *,
    newline: str = "\n",
    indent: str = "  ",
    number: str = "{:.4f}",
    frames_line: bool = True,
) -> str:
    lines = ["HIERARCHY"]
    depth: dict[int, int] = {}
    open_joints: list[int] = []

    def close_to(parent: int) -> None:
        while open_joints and open_joints[-1] != parent:
            closed = open_joints.pop()
            pad = indent * depth[closed]
            name = JOINTS[closed][0]
            if name in SITES:
                site = " ".join(number.format(v) for v in SITES[name])
                lines.extend([f"{pad}{indent}End Site", f"{pad}{indent}{{", f"{pad}{indent * 2}OFFSET {site}"])
                lines.append(f"{pad}{indent}}}")
            lines.append(pad + "}")

    for index, (name, parent, offset, channels) in enumerate(JOINTS):
        close_to(parent)
        depth[index] = 0 if parent < 0 else depth[parent] + 1
        pad = indent * depth[index]
        lines.append(f"{pad}{'ROOT' if parent < 0 else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}{indent}OFFSET\t{' '.join(number.format(v) for v in offset)}")
        lines.append(f"{pad}{indent}CHANNELS {len(channels)} {' '.join(channels)}")
        open_joints.append(index)
    close_to(-1)
    lines.append("MOTION")
    if frames_line:
        lines.append(f"Frames:\t{len(values)}")
    lines.append("Frame Time: 0.0083333")
    lines.extend(indent.join(number.format(v) for v in row) for row in values)
    return newline.join(lines) + newline


def file_positions(values: np.ndarray) -> np.ndarray:
    """(T, J, 3) joint positions in the file's units and axes: each joint's euler angles intrinsic
    in its listed order, position channels replacing its offset."""
    frames = len(values)
    rotations: list[Rotation] = []
    positions = np.zeros((frames, len(JOINTS), 3))
    column = 0
    for index, (_, parent, offset, channels) in enumerate(JOINTS):
        translation = np.tile(np.asarray(offset), (frames, 1))
        letters, angles = "", []
        for channel in channels:
            if channel.endswith("position"):
                translation[:, "XYZ".index(channel[0])] = values[:, column]
            elif channel.endswith("rotation"):
                letters += channel[0]
                angles.append(values[:, column])
            column += 1
        local = Rotation.from_euler(letters, np.stack(angles, axis=1), degrees=True) if letters else None
        if parent < 0:
            rotation = local if local is not None else Rotation.identity(frames)
            positions[:, index] = translation
        else:
            rotation = rotations[parent] * local if local is not None else rotations[parent]
            positions[:, index] = positions[:, parent] + rotations[parent].apply(translation)
        rotations.append(rotation)
    return positions


def _capd_positions(path: Path) -> np.ndarray:
    take = load(path)
    return np.asarray(take.frames.positions)


def test_joints_of_any_channel_order_and_count_are_where_forward_kinematics_puts_them(tmp_path: Path) -> None:
    values = motion()
    path = tmp_path / "walk.bvh"
    path.write_text(bvh_text(values))
    expected = 0.01 * file_positions(values) @ axis_matrix("y").T  # cm, Y up → capd's metres, Z up
    np.testing.assert_allclose(_capd_positions(path), expected, atol=1e-9)


def test_crlf_tabs_and_scientific_notation_read_as_the_plain_file(tmp_path: Path) -> None:
    values = motion()
    plain, odd = tmp_path / "plain.bvh", tmp_path / "odd.bvh"
    plain.write_text(bvh_text(values))
    odd.write_bytes(bvh_text(values, newline="\r\n", indent="\t", number="{:.6e}").encode("ascii"))
    a, b = read_bvh(plain), read_bvh(odd)
    assert a.joints == b.joints
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(b.values, values)


def test_every_channel_comes_back_in_its_order_scale_channels_as_one(tmp_path: Path) -> None:
    values = motion()
    source, take, back = tmp_path / "walk.bvh", tmp_path / "walk.take", tmp_path / "back.bvh"
    source.write_text(bvh_text(values))
    convert(str(source), str(take), ConvertOptions())
    convert(str(take), str(back), ConvertOptions())
    written = read_bvh(back)
    assert [j.channels for j in written.joints] == [tuple(channels) for *_, channels in JOINTS]
    assert [j.end_site for j in written.joints if j.end_site is not None] == list(SITES.values())
    np.testing.assert_allclose(written.values, values, atol=1e-4)


def test_a_motion_with_a_frame_time_and_no_frame_count_holds_the_frames_it_has(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    values = motion(25)
    source, target = tmp_path / "noframes.bvh", tmp_path / "noframes.csv"
    source.write_text(bvh_text(values, frames_line=False))
    assert len(read_bvh(source).values) == 25
    assert main(["convert", str(source), str(target)]) == 0
    err = capsys.readouterr().err
    assert f"warning: {source}: no 'Frames:' line: the 25 frames the motion holds were read" in err
    assert len(target.read_text().splitlines()) == 1 + 25
    swapped = bvh_text(values).replace("Frames:\t25\nFrame Time: 0.0083333", "Frame Time: 0.0083333\nFrames: 25")
    parsed = parse_bvh(swapped)
    assert parsed.frame_time_s == 0.0083333 and len(parsed.values) == 25


def _with_value(text: str, row: int, column: int, value: str) -> str:
    lines = text.split("\n")
    motion_at = lines.index("Frame Time: 0.0083333") + 1
    cells = lines[motion_at + row].split("  ")
    cells[column] = value
    lines[motion_at + row] = "  ".join(cells)
    return "\n".join(lines)


GOOD = bvh_text(motion(6))
SCALE_COLUMN = WIDTH - 2  # head's Yscale


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        pytest.param(GOOD.replace("HIERARCHY", "HIERARCH"), "does not start with HIERARCHY", id="no-hierarchy"),
        pytest.param(GOOD.replace("Xrotation Yrotation\n", "Xrotation Wrotation\n", 1), "channels", id="channel"),
        pytest.param(GOOD.replace("CHANNELS 9", "CHANNELS 10"), "at most 9", id="ten-channels"),
        pytest.param(GOOD.replace("Frames:\t6", "Frames:\t7"), "truncated or padded", id="truncated"),
        pytest.param(GOOD.replace("Frames:\t6", "Frames:\t5"), "truncated or padded", id="padded"),
        pytest.param(GOOD.replace("Frame Time: 0.0083333", "Frame Time: 0"), "frame time", id="frame-time"),
        pytest.param(_with_value(GOOD, 2, 3, "abc"), "'abc', not a finite number", id="word"),
        pytest.param(_with_value(GOOD, 4, 0, "inf"), "'inf', not a finite number", id="infinity"),
        pytest.param(_with_value(GOOD, 5, 7, "1.0.0"), "'1.0.0', not a finite number", id="two-points"),
        pytest.param(GOOD[: GOOD.index("JOINT chest")], "ends where", id="cut-in-hierarchy"),
        pytest.param(GOOD.replace("JOINT shin", "JOINT thigh"), "same name", id="same-name"),
        pytest.param(GOOD.replace("MOTION\n", ""), "expected 'MOTION'", id="no-motion"),
        pytest.param(
            GOOD.replace("Frames:\t6\n", "").removesuffix("  1.0000\n") + "\n", "not whole frames", id="part-frame"
        ),
        pytest.param(
            _with_value(GOOD, 3, SCALE_COLUMN, "1.5"), "joint head scales (Yscale 1.5 in frame 4)", id="scale"
        ),
        pytest.param("HIERARCHY\nROOT \xff\n", "not UTF-8", id="not-text"),
    ],
)
@pytest.mark.parametrize("target", ["out.take", "out.csv", "out.c3d", "out.bvh"])
def test_a_malformed_bvh_is_one_line_exit_2_and_no_output(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, problem: str, target: str
) -> None:
    source = tmp_path / "bad.bvh"
    source.write_bytes(text.encode("latin-1"))
    out = tmp_path / target
    assert main(["convert", str(source), str(out)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"capd: {source}: ") and problem in lines[0], lines
    assert not out.exists()
    out.write_bytes(b"the user's file")
    assert main(["convert", str(source), str(out), "--force"]) == 2
    assert out.read_bytes() == b"the user's file"
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["bad.bvh", target])  # no temporary left
