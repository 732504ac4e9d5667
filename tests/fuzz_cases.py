"""Hostile inputs for capd's readers, made by hypothesis from valid files, and one way to run them.

Each strategy starts from a file capd's own writers (or a hand-written valid text) produce and
then breaks it where a reader must look: a take keeps valid CRCs while its header, index or a
chunk's head says something else; a BVH, ASF/AMC or TOML file keeps its structure while a number,
a count, a nesting or a name goes wrong; a C3D's header words and parameter section are bent. A
case is run through the real command line in this process (``capd.cli.main``), under a time limit
and with tracemalloc, and classed by how it ended. Used by ``tests/test_fuzz.py`` (a bounded run)
and ``bench/fuzz.py`` (a long one with figures); nothing here asserts.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import math
import re
import signal
import struct
import tempfile
import time
import tracemalloc
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

from capd.assembly import ASSEMBLERS
from capd.cli import main
from capd.formats.bvh import BvhFile, BvhJoint, format_bvh
from capd.formats.c3d import MarkerData, write_c3d
from capd.frame import Channel, ChannelKind, RigLayout
from capd.outputs import OUTPUTS
from capd.stages import STAGES
from capd.takes import chunks
from capd.takes.chunks import Kind
from capd.takes.model import FrameBlock, TakeData, TakeHeader
from capd.takes.writer import write_take

NET_MESSAGE = "a bug in capd"
OUTPUT_NAME = "out.take"

HOSTILE_WORDS = [
    "²",
    "١٢",
    "1_0",
    "inf",
    "-inf",
    "nan",
    "1e999",
    "0x10",
    "{",
    "}",
    "JOINT",
    "End",
    "ROOT",
    "MOTION",
    "99999999999999999999",
    "-1",
    "4294967296",
    "9" * 40,
    "\x00",
    "é",
    "Frames:",
    "CHANNELS",
    "0",
    "-0.0",
]
HOSTILE_JSON: list[Any] = [
    None,
    "x",
    "",
    -1,
    0,
    2**70,
    -(2**70),
    1e308,
    -1e308,
    float("nan"),
    float("inf"),
    [],
    {},
    True,
    [1, 2],
    {"a": 1},
    "9999999999999999999999",
    253_402_300_800 * 10**9,
]
HOSTILE_U32 = [0, 1, 2, 3, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 0xFFFFFFFE, 1000, 65536]


@dataclass(frozen=True)
class Case:
    """Files to write in an empty folder and the command to run on them (``{dir}`` is that folder)."""

    format: str
    mutation: str
    files: dict[str, bytes]
    argv: tuple[str, ...]
    output: str | None = OUTPUT_NAME  # the file the command would write, absent after a failure
    may_fail_with_1: bool = False  # ``takes verify`` exits 1 for a damaged take, by design


@dataclass
class Outcome:
    case: Case
    kind: str  # ok, refused, damaged | net, traceback, hang, output-left, unclear
    status: int | None
    message: str
    seconds: float
    peak_bytes: int

    @property
    def clean(self) -> bool:
        return self.kind in ("ok", "refused", "damaged")


def warm_up() -> None:
    """Import every module a case can reach (stages, outputs, rig kinds, their scipy parts) once,
    before any case is timed: an import cut short by the alarm would leave a half-made module that
    every later case then trips on, and a cold import of scipy.signal takes seconds on a busy machine."""
    for registry in (STAGES, OUTPUTS, ASSEMBLERS):
        for module in registry.values():
            importlib.import_module(module)
    importlib.import_module("capd.formats.csv_export")


class _Hang(BaseException):
    """Raised by the alarm in a case that ran past its limit (a BaseException: no handler catches it)."""


def run_case(case: Case, limit_s: float, folder: Path | None = None) -> Outcome:
    """Write the case's files, run its command in this process, and class how it ended."""
    with contextlib.ExitStack() as stack:
        if folder is None:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="capd-fuzz-")))
        for name, data in case.files.items():
            (folder / name).write_bytes(data)
        argv = [a.replace("{dir}", str(folder)) for a in case.argv]
        stdout, stderr = io.StringIO(), io.StringIO()
        status: int | None = None
        error: BaseException | None = None

        def on_alarm(signum: int, frame: object) -> None:
            raise _Hang()

        previous = signal.signal(signal.SIGALRM, on_alarm)
        tracemalloc.start()
        started = time.perf_counter()
        signal.setitimer(signal.ITIMER_REAL, limit_s)
        try:
            with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
                status = main(argv)
        except _Hang as hang:
            error = hang
        except SystemExit as exit_:
            status = exit_.code if isinstance(exit_.code, int) else 2
        except BaseException as escaped:  # a traceback is what this looks for
            error = escaped
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            seconds = time.perf_counter() - started
            peak = tracemalloc.get_traced_memory()[1]
            tracemalloc.stop()
            signal.signal(signal.SIGALRM, previous)
        message = stderr.getvalue().strip()
        left = sorted(p.name for p in folder.iterdir() if p.name not in case.files)
        if isinstance(error, _Hang):
            kind, message = "hang", f"ran past {limit_s:g} s"
        elif error is not None:
            kind, message = "traceback", f"{type(error).__name__}: {error}"
        elif NET_MESSAGE in message:
            kind = "net"
        elif status == 0:
            kind = "ok"
        elif left:
            kind, message = "output-left", f"{', '.join(left)} left after exit {status}: {message}"
        elif status == 2 and message and all(line.startswith("capd") for line in message.splitlines()):
            kind = "refused"
        elif status == 1 and case.may_fail_with_1:
            kind = "damaged"
        else:
            kind = "unclear"
        return Outcome(case, kind, status, message, seconds, peak)


# ------------------------------------------------------------------------------ text mutations


def _mutate_words(draw: Any, text: str) -> tuple[str, str]:
    """One word of ``text`` replaced, removed or doubled, or the text cut short."""
    parts = text.split(" ") if " " in text else [text]
    action = draw(st.sampled_from(["replace", "remove", "double", "truncate", "bad-byte"]))
    if action == "truncate":
        return text[: draw(st.integers(0, max(0, len(text) - 1)))], "truncate"
    if action == "bad-byte":
        at = draw(st.integers(0, max(0, len(text) - 1)))
        return text[:at] + draw(st.sampled_from(["\x00", "\ufffd", "\u00b2", "\t\t", "\n"])) + text[
            at + 1 :
        ], "bad-byte"
    index = draw(st.integers(0, len(parts) - 1))
    if action == "replace":
        parts[index] = draw(st.sampled_from(HOSTILE_WORDS))
    elif action == "remove":
        del parts[index]
    else:
        parts.insert(index, parts[index])
    return " ".join(parts), f"word-{action}"


# ------------------------------------------------------------------------------ BVH

_ROTATIONS = ["Xrotation", "Yrotation", "Zrotation"]
_POSITIONS = ["Xposition", "Yposition", "Zposition"]


@st.composite
def bvh_files(draw: Any) -> BvhFile:
    count = draw(st.integers(1, 6))
    joints: list[BvhJoint] = []
    for index in range(count):
        parent = -1 if index == 0 else draw(st.integers(0, index - 1))
        rotations = draw(st.permutations(_ROTATIONS))[: draw(st.integers(0 if index else 1, 3))]
        positions = list(_POSITIONS) if index == 0 or draw(st.booleans()) else []
        x, y, z = (draw(st.floats(-50, 50, allow_nan=False)) for _ in range(3))
        site = (0.0, 5.0, 0.0) if draw(st.booleans()) else None
        joints.append(BvhJoint(f"j{index}", parent, (x, y, z), tuple(positions + list(rotations)), site))
    width = sum(len(j.channels) for j in joints)
    frames = draw(st.integers(0, 12))
    values = np.array(
        draw(st.lists(st.floats(-180, 180, allow_nan=False), min_size=frames * width, max_size=frames * width))
    )
    return BvhFile(tuple(joints), draw(st.sampled_from([1 / 30, 1 / 120, 0.01])), values.reshape(frames, width))


def _deep_bvh(depth: int, frames: int, channels: bool) -> str:
    channel_text = "CHANNELS 3 Zrotation Xrotation Yrotation" if channels else ""
    head = "".join(f"JOINT j{i} {{ OFFSET 0 1 0 {channel_text}\n" for i in range(depth))
    tail = "}\n" * depth
    width = 3 * (depth + 1) if channels else 0
    motion = "\n".join(" ".join(["0"] * width) for _ in range(frames))
    root_channels = "CHANNELS 3 Zrotation Xrotation Yrotation" if channels else ""
    hierarchy = f"HIERARCHY\nROOT r {{ OFFSET 0 0 0 {root_channels}\n{head}{tail}}}\n"
    return f"{hierarchy}MOTION\nFrames: {frames}\nFrame Time: 0.01\n{motion}\n"


@st.composite
def bvh_cases(draw: Any, large: bool = False) -> Case:
    """BVH cases; ``large`` adds inputs near the memory budget and near 1 MB (seconds each: the bench's)."""
    kinds = ["valid", "words", "words", "words", "deep", "zero-width", "frames", "wide"]
    kind = draw(st.sampled_from(kinds + (["budget", "megabyte"] if large else [])))
    if kind == "deep":
        text, mutation = _deep_bvh(draw(st.sampled_from([10, 255, 256, 300, 5000])), 1, draw(st.booleans())), "deep"
    elif kind == "zero-width":
        text, mutation = (
            _deep_bvh(0, 0, False).replace("Frames: 0", f"Frames: {draw(st.sampled_from(['10000000', '97', '0']))}"),
            "zero-width",
        )
    elif kind == "wide":
        joints = draw(st.sampled_from([200, 2000]))
        body = "".join(f"JOINT z{i} {{ OFFSET 0 0 0 }}\n" for i in range(joints))
        frames = draw(st.sampled_from([1000, 30000]))
        text = (
            f"HIERARCHY\nROOT r {{ OFFSET 0 0 0 CHANNELS 1 Zrotation\n{body}}}\nMOTION\nFrames: {frames}\n"
            f"Frame Time: 0.01\n" + "0\n" * frames
        )
        mutation = "many-still-joints"
    elif kind == "budget":  # still joints cost memory but no bytes: at and just past the budget
        joints, frames = 100, draw(st.sampled_from([5000, 5242, 5300]))
        body = "".join(f"JOINT z{i} {{ OFFSET 0 0 0 }}\n" for i in range(joints - 1))
        text = (
            f"HIERARCHY\nROOT r {{ OFFSET 0 0 0 CHANNELS 1 Zrotation\n{body}}}\nMOTION\nFrames: {frames}\n"
            f"Frame Time: 0.01\n" + "0\n" * frames
        )
        mutation = f"budget {frames} frames of {joints} joints"
    elif kind == "megabyte":  # a valid file just under 1 MB
        bvh = draw(bvh_files())
        width = bvh.values.shape[1]
        frames = 2**20 // (8 * width + 1) if width else 1
        values = np.resize(np.round(bvh.values, 2), (frames, width)) if len(bvh.values) else np.zeros((frames, width))
        text, mutation = format_bvh(BvhFile(bvh.joints, bvh.frame_time_s, values)), f"~1 MB, {frames} frames"
    else:
        text = format_bvh(draw(bvh_files()))
        mutation = "valid"
        if kind == "words":
            text, mutation = _mutate_words(draw, text.replace("\n", " \n "))
        elif kind == "frames":
            word = draw(st.sampled_from(["²", "1²", "１", "99999999999", "-1", "1e3", "4294967297"]))
            text = re.sub(r"Frames: [0-9]+", f"Frames: {word}", text)
            mutation = f"frames={word!r}"
    return Case(
        "bvh",
        mutation,
        {"case.bvh": text.encode("utf-8", "surrogatepass")},
        ("convert", "{dir}/case.bvh", f"{{dir}}/{OUTPUT_NAME}"),
    )


# ------------------------------------------------------------------------------ ASF/AMC


def _asf_text(parents: list[int], dofs: list[str], axis: list[str], root_axis: str, root_order: str) -> str:
    lines = [
        ":version 1.10",
        ":name fuzz",
        ":units",
        "  mass 1.0",
        "  length 0.45",
        "  angle deg",
        ":root",
        f"  order {root_order}",
        f"  axis {root_axis}",
        "  position 0 0 0",
        "  orientation 0 0 0",
        ":bonedata",
    ]
    for index, (bone_dofs, bone_axis) in enumerate(zip(dofs, axis, strict=True)):
        lines += [
            "  begin",
            f"    id {index + 1}",
            f"    name b{index}",
            "    direction 0 1 0",
            "    length 2.5",
            f"    axis 0 0 0 {bone_axis}",
        ]
        if bone_dofs:
            lines += [f"    dof {bone_dofs}", "    limits (-180.0 180.0)"]
        lines.append("  end")
    lines += [":hierarchy", "  begin"]
    children: dict[str, list[str]] = {}
    for index, parent in enumerate(parents):
        children.setdefault("root" if parent < 0 else f"b{parent}", []).append(f"b{index}")
    lines += [f"    {parent} {' '.join(kids)}" for parent, kids in children.items()]
    lines.append("  end")
    return "\n".join(lines) + "\n"


def _amc_text(frames: int, root_values: int, moving: list[tuple[str, int]], value: Callable[[], str]) -> str:
    lines = [":FULLY-SPECIFIED", ":DEGREES"]
    for number in range(1, frames + 1):
        lines.append(str(number))
        lines.append("root " + " ".join(value() for _ in range(root_values)))
        lines += [f"{name} " + " ".join(value() for _ in range(count)) for name, count in moving]
    return "\n".join(lines) + "\n"


@st.composite
def asf_amc_cases(draw: Any) -> Case:
    bones = draw(st.integers(1, 5))
    kind = draw(st.sampled_from(["valid", "asf-words", "amc-words", "amc-words", "axis", "dofs", "chain", "amc-inf"]))
    if kind == "chain":
        bones = draw(st.sampled_from([200, 3000]))
    parents = [i - 1 if kind == "chain" else draw(st.integers(-1, i - 1)) for i in range(bones)]
    dofs = [draw(st.sampled_from(["rx ry rz", "rx", "rz ry", ""])) for _ in range(bones)]
    axis = [draw(st.sampled_from(["XYZ", "ZYX", "YXZ"])) for _ in range(bones)]
    root_axis, root_order = "XYZ", "TX TY TZ RX RY RZ"
    if kind == "axis":
        bad = draw(st.sampled_from(["XXY", "ABC", "xy", "XYZW", "X", "xyzxyz"]))
        if draw(st.booleans()):
            root_axis = bad
        else:
            axis[draw(st.integers(0, bones - 1))] = bad
    if kind == "dofs":
        bad = draw(st.sampled_from(["rx rx", "tx", "rw", "rx ry rz rx", "l", "RX RY"]))
        if draw(st.booleans()):
            root_order = draw(st.sampled_from(["TX TX", "RX RY RZ RX", "TW", "TX TY TZ RX RY RZ RZ"]))
        else:
            dofs[draw(st.integers(0, bones - 1))] = bad
    asf = _asf_text(parents, dofs, axis, root_axis, root_order)
    moving = [(f"b{i}", len(d.split())) for i, d in enumerate(dofs) if d]
    special = draw(st.sampled_from(["inf", "-inf", "nan", "1e999", "²"])) if kind == "amc-inf" else None
    numbers = iter(draw(st.lists(st.floats(-90, 90, allow_nan=False), min_size=200, max_size=200)))

    def value() -> str:
        if special is not None and draw(st.integers(0, 5)) == 0:
            return str(special)
        return f"{next(numbers, 1.5):.4f}"

    amc = _amc_text(draw(st.integers(1, 6)), len(root_order.split()), moving, value)
    mutation = kind
    if kind == "asf-words":
        asf, mutation = _mutate_words(draw, asf)
    elif kind == "amc-words":
        amc, mutation = _mutate_words(draw, amc)
    files = {"case.asf": asf.encode("utf-8", "surrogatepass"), "case.amc": amc.encode("utf-8", "surrogatepass")}
    argv = ("convert", "{dir}/case.amc", f"{{dir}}/{OUTPUT_NAME}", "--asf", "{dir}/case.asf")
    return Case("asf/amc", mutation, files, argv)


# ------------------------------------------------------------------------------ takes


def _take_bytes(draw: Any) -> bytes:
    channel_count = draw(st.integers(0, 3))
    frames = draw(st.integers(0, 30))
    kinds = [draw(st.sampled_from([ChannelKind.SENSOR, ChannelKind.MARKER])) for _ in range(channel_count)]
    layout = RigLayout("fuzz", [Channel(f"c{i}", kind, "dev", i + 1) for i, kind in enumerate(kinds)])
    header = TakeHeader(
        layout=layout,
        rate_hz=draw(st.sampled_from([None, 120.0, 30.0])),
        host_start_ns=10**9,
        wall_start_ns=1_700_000_000 * 10**9,
        devices=[{"name": "dev"}],
        meta={"k": "v"},
    )
    block = FrameBlock.of_size(frames, channel_count)
    block.t_host_ns = 10**9 + np.arange(frames, dtype=np.int64) * 8_333_333
    block.valid[:] = True
    if frames > 5 and draw(st.booleans()):
        block.seq = np.concatenate([np.arange(3), np.arange(5, frames + 2)]).astype(np.int64)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "t.take"
        write_take(path, TakeData(header, block))
        return path.read_bytes()


@dataclass
class _Chunk:
    kind: int
    payload: bytes
    start: int  # where it was in the original file


def _split(data: bytes) -> list[_Chunk]:
    found = []
    for item in chunks.walk(data, chunks.PREAMBLE.size):
        if isinstance(item, chunks.Chunk):
            found.append(_Chunk(item.kind, bytes(item.payload), item.start))
    return found


def _join(parts: list[_Chunk], keep_index_offsets: bool) -> bytes:
    """The chunks as a file again, with the index's offsets moved to where their chunks now are."""
    out = bytearray(chunks.encode_preamble())
    moved: dict[int, int] = {}
    index_at: int | None = None
    for part in parts:
        moved[part.start] = len(out)
        payload = part.payload
        if part.kind == Kind.INDEX and not keep_index_offsets:
            payload = _moved_index(payload, moved)
        if part.kind == Kind.INDEX:
            index_at = len(out)
        head = chunks.CHUNK_HEAD.pack(len(payload), part.kind, 0)  # any kind, known or not
        out += head + payload + chunks.CRC.pack(zlib.crc32(payload, zlib.crc32(head)))
    if index_at is not None:
        out += chunks.encode_trailer(index_at)
    return bytes(out)


def _moved_index(payload: bytes, moved: dict[int, int]) -> bytes:
    try:
        index = chunks.decode_index(memoryview(payload))
    except ValueError:
        return payload
    offsets = np.array([moved.get(int(o), int(o)) for o in index.offsets], dtype=np.int64)
    summary = dict(index.summary)
    if isinstance(summary.get("joint_layout_offsets"), list):
        summary["joint_layout_offsets"] = [moved.get(o, o) for o in summary["joint_layout_offsets"]]
    return chunks.encode_index(chunks.Index(index.frames, index.t_host_ns, offsets, summary))


def _json_paths(value: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    if isinstance(value, dict):
        for key, item in value.items():
            yield (*prefix, key)
            yield from _json_paths(item, (*prefix, key))
    elif isinstance(value, list):
        for number, item in enumerate(value):
            yield (*prefix, number)
            yield from _json_paths(item, (*prefix, number))


def _mutate_json(draw: Any, value: Any, hostile: list[Any] = HOSTILE_JSON) -> tuple[Any, str]:
    paths = list(_json_paths(value))
    if not paths or draw(st.integers(0, 9)) == 0:
        return draw(st.sampled_from([[], "x", 5, None, _deep_list(100_000)])), "json-whole"
    path = draw(st.sampled_from(paths))
    holder = value
    for key in path[:-1]:
        holder = holder[key]
    if draw(st.booleans()) and isinstance(holder, dict):
        del holder[path[-1]]
        return value, f"json-delete {'.'.join(map(str, path))}"
    replacement = draw(st.sampled_from(hostile))
    holder[path[-1]] = replacement
    return value, f"json-set {'.'.join(map(str, path))}={replacement!r}"[:80]


def _deep_list(depth: int) -> Any:
    return json.loads("[" * depth + "]" * depth) if depth < 500 else _DeepJson(depth)


class _DeepJson:
    """JSON text nested too deep for Python's json to build as a value; encoded by ``_encode``."""

    def __init__(self, depth: int) -> None:
        self.depth = depth


def _encode(value: Any) -> bytes:
    if isinstance(value, _DeepJson):
        return b"[" * value.depth + b"]" * value.depth
    return json.dumps(value, default=_deep_default).encode()


def _deep_default(value: Any) -> Any:
    if isinstance(value, _DeepJson):
        return [[[[]]]]
    raise TypeError(type(value).__name__)


@st.composite
def take_cases(draw: Any) -> Case:
    data = _take_bytes(draw)
    parts = _split(data)
    kind = draw(
        st.sampled_from(
            [
                "valid",
                "header",
                "header",
                "index",
                "index",
                "entries",
                "frames-head",
                "truncate",
                "joints",
                "raw",
                "drop",
                "wall",
                "kind",
            ]
        )
    )
    mutation = kind
    keep_offsets = False
    by_kind = {k: [p for p in parts if p.kind == k] for k in Kind}
    if kind == "header":
        header = json.loads(by_kind[Kind.HEADER][0].payload)
        header, mutation = _mutate_json(draw, header)
        by_kind[Kind.HEADER][0].payload = _encode(header)
    elif kind == "wall":
        header = json.loads(by_kind[Kind.HEADER][0].payload)
        header["clock"]["wall_start_ns"] = draw(
            st.sampled_from([2**63 - 1, -(2**63), 10**30, -1, 253_402_300_800 * 10**9])
        )
        by_kind[Kind.HEADER][0].payload = _encode(header)
        mutation = f"wall={header['clock']['wall_start_ns']}"
    elif kind == "index" and by_kind[Kind.INDEX]:
        part = by_kind[Kind.INDEX][0]
        (count,) = struct.unpack_from("<I", part.payload)
        summary = json.loads(part.payload[4 + count * 24 :])
        summary, mutation = _mutate_json(draw, summary)
        part.payload = part.payload[: 4 + count * 24] + _encode(summary)
        keep_offsets = True
    elif kind == "entries" and by_kind[Kind.INDEX]:
        part = by_kind[Kind.INDEX][0]
        payload = bytearray(part.payload)
        (count,) = struct.unpack_from("<I", payload)
        if count and draw(st.booleans()):
            at = 4 + 24 * draw(st.integers(0, count - 1)) + 8 * draw(st.integers(0, 2))
            struct.pack_into("<Q", payload, at, draw(st.sampled_from([0, 2**63, 2**64 - 1, 12, 10**12])))
        else:
            struct.pack_into("<I", payload, 0, draw(st.sampled_from(HOSTILE_U32)))
        part.payload = bytes(payload)
        keep_offsets = True
        mutation = "index-entries"
    elif kind == "frames-head" and by_kind[Kind.FRAMES]:
        part = draw(st.sampled_from(by_kind[Kind.FRAMES]))
        payload = bytearray(part.payload)
        field_number = draw(st.integers(0, 3))
        struct.pack_into("<I", payload, 4 * field_number, draw(st.sampled_from(HOSTILE_U32)))
        part.payload = bytes(payload)
        mutation = f"frames-head[{field_number}]"
    elif kind == "truncate":
        part = draw(st.sampled_from(parts))
        part.payload = part.payload[: draw(st.integers(0, max(0, len(part.payload) - 1)))]
        mutation = f"truncate {Kind(part.kind).name}"
    elif kind == "joints":
        parts.insert(
            1 + draw(st.integers(0, len(parts) - 1)),
            _Chunk(Kind.JOINTS, _encode(_mutate_json(draw, {"names": ["a"], "euler_orders": ["ZXY"]})[0]), -1),
        )
    elif kind == "raw":
        parts.insert(1 + draw(st.integers(0, len(parts) - 1)), _Chunk(Kind.RAW, draw(st.binary(max_size=20)), -1))
    elif kind == "drop" and len(parts) > 1:
        del parts[draw(st.integers(0, len(parts) - 1))]
    elif kind == "kind":
        draw(st.sampled_from(parts)).kind = draw(st.sampled_from([1, 2, 3, 4, 5, 6, 7, 0, 65535]))
    command = draw(st.sampled_from([("takes", "info"), ("takes", "verify"), ("convert",), ("takes", "list")]))
    if command == ("convert",):
        argv: tuple[str, ...] = ("convert", "{dir}/case.take", f"{{dir}}/{OUTPUT_NAME}.csv")
        output: str | None = f"{OUTPUT_NAME}.csv"
    elif command == ("takes", "list"):
        argv, output = ("takes", "list", "--takes", "{dir}"), None
    else:
        argv, output = (*command, "{dir}/case.take"), None
    return Case(
        "take",
        mutation,
        {"case.take": _join(parts, keep_offsets)},
        argv,
        output,
        may_fail_with_1=command[-1] == "verify",
    )


# ------------------------------------------------------------------------------ C3D


def _c3d_bytes(frames: int, markers: int) -> bytes:
    shape = (frames, markers)
    data = MarkerData(
        labels=[f"M{i}" for i in range(markers)],
        rate_hz=100.0,
        positions=np.arange(frames * markers * 3, dtype=np.float64).reshape(frames, markers, 3) / 1000,
        valid=np.ones(shape, dtype=bool),
        residual=np.full(shape, 0.001),
        filled=np.zeros(shape, dtype=bool),
    )
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "c.c3d"
        write_c3d(path, data)
        return path.read_bytes()


@st.composite
def c3d_cases(draw: Any) -> Case:
    data = bytearray(_c3d_bytes(draw(st.integers(1, 8)), draw(st.integers(1, 4))))  # c3d cannot write 0 markers
    kind = draw(
        st.sampled_from(["valid", "header-word", "header-word", "parameter", "parameter", "truncate", "points-frames"])
    )
    mutation = kind
    words = [0, 1, 1000, 0x7FFF, 0x8000, 0xFFFF, 0xFFFE, 2, 255]
    if kind == "header-word":
        at = 2 * draw(st.integers(0, 11))
        struct.pack_into("<H", data, at, draw(st.sampled_from(words)))
        mutation = f"header word {at // 2 + 1}"
    elif kind == "points-frames":
        struct.pack_into("<H", data, 2, 0)  # no points
        struct.pack_into("<H", data, 6, 1)
        struct.pack_into("<H", data, 8, 0xFFFF)  # last frame
        mutation = "zero points, many frames"
    elif kind == "parameter":
        start = 512 * (max(1, data[0]) - 1)
        end = min(len(data), start + 512 * 2)
        for _ in range(draw(st.integers(1, 4))):
            at = draw(st.integers(start, max(start, end - 1)))
            data[at] = draw(st.sampled_from([0, 1, 0x7F, 0x80, 0xFF, 0xFE, 3, 0x40]))
        mutation = "parameter bytes"
    elif kind == "truncate":
        del data[draw(st.integers(0, len(data) - 1)) :]
    return Case("c3d", mutation, {"case.c3d": bytes(data)}, ("convert", "{dir}/case.c3d", f"{{dir}}/{OUTPUT_NAME}"))


# ------------------------------------------------------------------------------ TOML


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else "inf"
            if value == math.inf
            else "-inf"
            if value == -math.inf
            else repr(value)
        )
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(type(value).__name__)


def _toml_text(document: dict[str, Any]) -> str:
    lines = []
    for name, value in document.items():
        if isinstance(value, dict):
            lines.append(f"[{json.dumps(name)}]")
            lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in value.items()]
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            for table in value:
                lines.append(f"[[{json.dumps(name)}]]")
                lines += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in table.items()]
        else:
            lines.insert(0, f"{json.dumps(name)} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


HOSTILE_TOML: list[Any] = [
    0,
    -1,
    0.0,
    -0.5,
    2**63 - 1,
    math.inf,
    math.nan,
    "",
    "x",
    "/dev/zero",
    "serail://x",
    "serial:///dev/ttyUSB0?baud=11520O",
    [],
    {},
    True,
    [1, "a"],
    65536,
    "127.0.0.1:0",
]


@st.composite
def toml_cases(draw: Any) -> Case:
    document: dict[str, Any] = {
        "rig": {"name": "studio", "ring_frames": 1024},
        "device": [
            {
                "name": "torso",
                "driver": draw(st.sampled_from(["fastrak", "liberty", "flock"])),
                "link": "sim://fastrak?stations=2",
            }
        ],
        "output": [{"kind": "osc", "destinations": ["127.0.0.1:9000"]}],
        "status": {"interval_s": 10.0, "refresh_s": 0.5},
    }
    if draw(st.booleans()):
        document["stage"] = [{"kind": "smooth"}]
    kind = draw(st.sampled_from(["valid", "value", "value", "value", "deep", "unknown", "bytes"]))
    mutation = kind
    if kind == "value":
        document, mutation = _mutate_json(draw, document, HOSTILE_TOML)
        if not isinstance(document, dict):
            document = {"rig": {"name": document if isinstance(document, str | int) else "x"}}
    text = _toml_text(document)
    if kind == "deep":
        depth = draw(st.sampled_from([20, 3000]))
        text += (
            "deep = " + "[" * depth + "]" * depth + "\n"
            if draw(st.booleans())
            else "[" + ".".join(["a"] * depth) + "]\n"
        )
        mutation = "deep"
    elif kind == "unknown":
        text += f"[{draw(st.sampled_from(['rigg', 'statuss', 'é', 'device']))}]\nx = 1\n"
    elif kind == "bytes":
        text, mutation = _mutate_words(draw, text)
    return Case(
        "toml", mutation, {"case.toml": text.encode("utf-8", "surrogatepass")}, ("check", "{dir}/case.toml"), None
    )


FORMATS: dict[str, Any] = {
    "take": take_cases,
    "bvh": bvh_cases,  # bench/fuzz.py adds bvh_cases(large=True)
    "asf/amc": asf_amc_cases,
    "c3d": c3d_cases,
    "toml": toml_cases,
}


@dataclass
class Tally:
    """Figures over many outcomes: cases and classes per format, the worst time and memory."""

    cases: dict[str, int] = field(default_factory=dict)
    classes: dict[str, dict[str, int]] = field(default_factory=dict)
    worst_s: tuple[float, str] = (0.0, "")
    worst_bytes: tuple[int, str] = (0, "")
    failures: list[Outcome] = field(default_factory=list)

    def add(self, outcome: Outcome) -> None:
        name = outcome.case.format
        self.cases[name] = self.cases.get(name, 0) + 1
        per_format = self.classes.setdefault(name, {})
        per_format[outcome.kind] = per_format.get(outcome.kind, 0) + 1
        where = f"{name} {outcome.case.mutation}"
        if outcome.seconds > self.worst_s[0]:
            self.worst_s = (outcome.seconds, where)
        if outcome.peak_bytes > self.worst_bytes[0]:
            self.worst_bytes = (outcome.peak_bytes, where)
        if not outcome.clean:
            self.failures.append(outcome)
