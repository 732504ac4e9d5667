"""BVH motion files: parse and format the text, and convert to and from takes; no other formats.

A file is read as a stream (``BvhStream``: the hierarchy first, then the motion in blocks) and
written the same way (``write_bvh_chunks``; ``BvhExport`` turns any block of a take's frames
into motion values), so a long motion converts in flat memory.

Any channel order is read, and joints of any subset of the position, rotation and scale channels
(3-, 6- and 9-channel joints; scale channels must hold 1, as capd's skeletons are rigid, and are
written back as 1); the rotation order of a written file is the source file's (a BVH take
written back keeps every channel) or the one asked for. ``Frames:`` and ``Frame Time:`` may come
in either order, and a motion without ``Frames:`` holds the frames it has values for (with a
warning, ``BvhStream.warnings``); lines may end in CRLF, words be split by tabs, numbers be in
scientific notation. A joint with position channels
takes its translation from them (they replace its OFFSET, as Blender and the Bandai files have
it); others sit at their OFFSET. Euler rotations are intrinsic in the listed order
(``Zrotation Xrotation Yrotation`` is R = Rz·Rx·Ry).

Units and axes convert here, at the boundary: BVH does not state them, so the caller says
(``length_unit``, default centimetres; ``up``, default Y, as most BVH files are) and the take
records what was used in ``header.source`` so an export goes back the same way. Inside the take,
joints are in capd's Z-up metres; euler angles are re-expressed about capd's axes exactly (a
rotation about BVH's Z is one about capd's -Y), so a round trip changes no digit.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, BinaryIO

import numpy as np
from scipy.spatial.transform import Rotation

from capd.errors import FormatError
from capd.files import open_regular, write_atomically
from capd.formats.numbers import first_bad_number, fixed_point_rows, strict_count, strict_float, whitespace_floats
from capd.frame import FloatArray
from capd.quat import quaternion_products
from capd.takes.joints import Skeleton, SkeletonJoint
from capd.takes.model import FrameBlock, JointBlock, ProgressCallback, TakeData, TakeHeader
from capd.takes.motion import JointMotion, motion_to_take

METRES_PER_UNIT = {"mm": 1e-3, "cm": 1e-2, "m": 1.0, "in": 0.0254}
POSITION_CHANNELS = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
ROTATION_CHANNELS = {"Xrotation": "X", "Yrotation": "Y", "Zrotation": "Z"}
SCALE_CHANNELS = ("Xscale", "Yscale", "Zscale")
"""Scale channels (the 9-channel joints some exporters write) are read when they hold 1 in every
frame, and written back as 1: capd's skeletons are rigid, so a joint that scales is refused."""
_SCALE_TOLERANCE = 1e-6
DEFAULT_ORDER = "ZXY"
_AXIS = {"X": 0, "Y": 1, "Z": 2}
_LETTER = "XYZ"
_DECIMALS = 6


@dataclass(frozen=True, slots=True)
class BvhJoint:
    """One joint as the file states it: offset and end site in the file's units and axes."""

    name: str
    parent: int
    offset: tuple[float, float, float]
    channels: tuple[str, ...]
    end_site: tuple[float, float, float] | None = None

    @property
    def rotation_order(self) -> str:
        return "".join(ROTATION_CHANNELS[c] for c in self.channels if c in ROTATION_CHANNELS)


@dataclass(frozen=True)
class BvhFile:
    """A whole BVH file: joints in file order and the motion, (T, C) values in channel order."""

    joints: tuple[BvhJoint, ...]
    frame_time_s: float
    values: FloatArray

    @property
    def channel_count(self) -> int:
        return sum(len(j.channels) for j in self.joints)


# ------------------------------------------------------------------------------ text


MAX_DEPTH = 256
"""Joints nested deeper than this are refused: a body has a few dozen levels; a file nesting
thousands is broken or hostile, and every tool that walks the hierarchy would pay for it."""
TAKE_BYTES_PER_JOINT_FRAME = 256  # what one joint of one frame costs once read into a take
MEMORY_FLOOR_BYTES = 128 * 2**20  # any file may use this much in memory ...
MEMORY_PER_FILE_BYTE = 64  # ... and more only in proportion to its size
_FRAME_TIME_S = (1e-7, 1e4)  # 10 MHz to one frame in almost three hours
_WORD = re.compile(r"\S+")
_SPACES = (b" ", b"\n", b"\t", b"\r", b"\f", b"\v")
_HEAD_BYTES = 1 << 16  # the first piece read for the hierarchy (doubled until it is whole)
_MOTION_BYTES = 1 << 22  # motion text parsed at a time
_FRAMES_PER_CHUNK = 4096


class _NeedMore(Exception):
    """The hierarchy read so far ends before the motion: read more of the file."""


class _Tokens:
    """The words of a BVH file's hierarchy, one at a time; the motion is read in blocks after them.

    ``complete`` says whether ``text`` is the whole file: when it is not, running out of words
    means more must be read (``_NeedMore``), not that the file ends."""

    def __init__(self, text: str, path: str, complete: bool = True) -> None:
        self.text = text
        self.path = path
        self.complete = complete
        self.count = 0
        self.end = 0
        self._words = _WORD.finditer(text)
        self._ahead: re.Match[str] | None = next(self._words, None)

    def fail(self, what: str) -> FormatError:
        return FormatError(self.path, f"not a readable BVH file: {what}")

    def next(self, what: str) -> str:
        found = self._ahead
        if found is None:
            if not self.complete:
                raise _NeedMore
            raise self.fail(f"the file ends where {what} should be")
        self._ahead = next(self._words, None)
        self.count += 1
        self.end = found.end()
        return found.group()

    def expect(self, word: str) -> None:
        found = self.next(repr(word))
        if found != word:
            raise self.fail(f"expected {word!r}, found {found!r} (word {self.count})")

    def number(self, what: str) -> float:
        word = self.next(what)
        value = strict_float(word)
        if value is None:
            raise self.fail(f"expected a number for {what} (finite, in ASCII decimal), found {word!r}")
        return value

    def count_of(self, what: str) -> int:
        word = self.next(what)
        value = strict_count(word)
        if value is None:
            raise self.fail(f"{what} is {word!r}, not a count in digits 0-9")
        return value

    def vector(self, what: str) -> tuple[float, float, float]:
        return (self.number(what), self.number(what), self.number(what))

    def peek(self) -> str | None:
        if self._ahead is None and not self.complete:
            raise _NeedMore
        return None if self._ahead is None else self._ahead.group()


_KNOWN_CHANNELS = {*POSITION_CHANNELS, *ROTATION_CHANNELS, *SCALE_CHANNELS}


def _open_joint(tokens: _Tokens, name: str, parent: int, joints: list[BvhJoint]) -> int:
    tokens.expect("{")
    tokens.expect("OFFSET")
    offset = tokens.vector(f"the OFFSET of {name}")
    channels: tuple[str, ...] = ()
    if tokens.peek() == "CHANNELS":
        tokens.next("CHANNELS")
        count = tokens.count_of(f"the channel count of {name}")
        if count > len(POSITION_CHANNELS) + len(ROTATION_CHANNELS) + len(SCALE_CHANNELS):
            raise tokens.fail(f"joint {name} declares {count} channels (at most 9)")
        channels = tuple(tokens.next(f"a channel of {name}") for _ in range(count))
        unknown = [c for c in channels if c not in _KNOWN_CHANNELS]
        if unknown or len(set(channels)) != len(channels):
            raise tokens.fail(f"joint {name} has channels {' '.join(channels)}")
    joints.append(BvhJoint(name, parent, offset, channels))
    return len(joints) - 1


def _parse_hierarchy(tokens: _Tokens) -> list[BvhJoint]:
    """Every joint in file order, read without recursion (the open joints are a list)."""
    joints: list[BvhJoint] = []
    open_joints: list[int] = []
    while True:
        if not open_joints:
            if tokens.peek() != "ROOT":
                return joints
            tokens.next("ROOT")
            open_joints.append(_open_joint(tokens, tokens.next("the root's name"), -1, joints))
            continue
        index = open_joints[-1]
        joint = joints[index]
        word = tokens.next(f"the end of joint {joint.name}")
        if word == "}":
            open_joints.pop()
        elif word == "JOINT":
            if len(open_joints) >= MAX_DEPTH:
                raise tokens.fail(f"joints nested more than {MAX_DEPTH} deep (at {joint.name})")
            open_joints.append(_open_joint(tokens, tokens.next("a joint name"), index, joints))
        elif word == "End":
            tokens.expect("Site")
            tokens.expect("{")
            tokens.expect("OFFSET")
            site = tokens.vector(f"the End Site of {joint.name}")
            tokens.expect("}")
            joints[index] = BvhJoint(joint.name, joint.parent, joint.offset, joint.channels, site)
        else:
            raise tokens.fail(f"unexpected {word!r} inside joint {joint.name}")


@dataclass(frozen=True)
class _Head:
    """What comes before the motion: the joints, the frame count and time, where the motion starts."""

    joints: tuple[BvhJoint, ...]
    frames: int | None  # None: no Frames: line
    frame_time_s: float
    motion_offset: int  # bytes


def _parse_head(tokens: _Tokens) -> tuple[list[BvhJoint], int | None, float]:
    """The joints, the frame count (None when the file has no ``Frames:`` line: then the motion
    holds as many frames as it has values for) and the frame time."""
    if tokens.peek() != "HIERARCHY":
        raise FormatError(tokens.path, "not a BVH file (it does not start with HIERARCHY)")
    tokens.next("HIERARCHY")
    joints = _parse_hierarchy(tokens)
    if not joints:
        raise tokens.fail("no ROOT joint")
    names = [j.name for j in joints]
    if len(set(names)) != len(names):
        raise tokens.fail("two joints have the same name")
    tokens.expect("MOTION")
    frames: int | None = None
    frame_time: float | None = None
    while frames is None or frame_time is None:  # in either order; a motion may have no Frames: line
        word = tokens.peek()
        if word == "Frames:" and frames is None:
            tokens.next("'Frames:'")
            frames = tokens.count_of("the frame count")
        elif word == "Frame" and frame_time is None:
            tokens.next("'Frame Time:'")
            tokens.expect("Time:")
            frame_time = tokens.number("the frame time")
        elif frame_time is not None:
            break
        else:
            found = tokens.next("'Frame Time:'")
            raise tokens.fail(f"expected 'Frames:' or 'Frame Time:' after MOTION, found {found!r}")
    assert frame_time is not None  # the loop ends only once it is read
    if not _FRAME_TIME_S[0] <= frame_time <= _FRAME_TIME_S[1]:
        raise tokens.fail(f"frame time is {frame_time:g} s (expected {_FRAME_TIME_S[0]:g} to {_FRAME_TIME_S[1]:g})")
    return joints, frames, frame_time


def _last_space(data: bytes) -> int:
    """The index after the last ASCII whitespace byte of ``data`` (0 when there is none)."""
    return max(data.rfind(space) for space in _SPACES) + 1


def _not_text(path: str) -> FormatError:
    return FormatError(path, "not a BVH file (not UTF-8 text)")


def _read_head(handle: BinaryIO, size: int, path: str) -> _Head:
    """The hierarchy and motion header, read in growing pieces until they are whole."""
    head = b""
    while True:
        piece = handle.read(max(_HEAD_BYTES, len(head)))
        head += piece
        complete = not piece or len(head) >= size
        cut = head if complete else head[: _last_space(head)]  # a word cut by the piece waits for more
        try:
            text = cut.decode("utf-8")
        except UnicodeDecodeError:
            raise _not_text(path) from None
        tokens = _Tokens(text, path, complete)
        try:
            joints, frames, frame_time = _parse_head(tokens)
        except _NeedMore:
            continue
        return _Head(tuple(joints), frames, frame_time, len(text[: tokens.end].encode("utf-8")))


class BvhStream:
    """A BVH file opened for reading its motion in chunks: ``joints``, ``frame_time_s`` and
    ``frame_count`` are read on opening, ``chunks()`` gives the motion, (k, C) values in channel
    order, and checks at the end that it holds what the header says. ``FormatError`` naming the
    file for anything unreadable, when opened or while reading.

    The frame count is checked against the bytes that could hold it before anything is read, and
    the memory (or the take file) it would need against the file's size, so no declared size is
    trusted."""

    def __init__(self, handle: BinaryIO, size: int, path: str) -> None:
        self.path, self.handle, self.size = path, handle, size
        head = _read_head(handle, size, path)
        self.joints, self.frame_time_s = head.joints, head.frame_time_s
        self.motion_offset = head.motion_offset
        self.warnings: list[str] = []
        if head.frames is None:
            self.frame_count = self._counted_frames()
            self.warnings.append(f"no 'Frames:' line: the {self.frame_count} frames the motion holds were read")
        else:
            self.frame_count = head.frames
        motion = size - head.motion_offset
        if self.frame_count > motion:
            raise self._fail(f"the header says {self.frame_count} frames; {motion} bytes of motion cannot hold them")
        need = self.frame_count * len(self.joints) * TAKE_BYTES_PER_JOINT_FRAME
        if need > max(MEMORY_FLOOR_BYTES, MEMORY_PER_FILE_BYTE * size):
            raise self._fail(
                f"{self.frame_count} frames of {len(self.joints)} joints would take {need / 2**20:.0f} MB"
                f" from a {size}-byte file"
            )

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> BvhStream:
        handle = open_regular(path)
        try:
            return cls(handle, os.fstat(handle.fileno()).st_size, str(path))
        except OSError as error:
            handle.close()
            raise FormatError(str(path), f"cannot read: {error.strerror or error}") from None
        except BaseException:
            handle.close()
            raise

    @property
    def channel_count(self) -> int:
        return sum(len(j.channels) for j in self.joints)

    def _fail(self, what: str) -> FormatError:
        return FormatError(self.path, f"not a readable BVH file: {what}")

    def _counted_frames(self) -> int:
        """The frames the motion holds, from its count of words (checked as numbers when read)."""
        self.handle.seek(self.motion_offset)
        words = 0
        after_space = True
        while piece := self.handle.read(_MOTION_BYTES):
            data = np.frombuffer(piece, dtype=np.uint8)
            space = (data == 32) | ((data >= 9) & (data <= 13))
            starts = ~space & np.concatenate([[after_space], space[:-1]])
            words += int(np.count_nonzero(starts))
            after_space = bool(space[-1])
        width = self.channel_count
        if words % max(width, 1) or (words and not width):
            raise self._fail(f"the motion holds {words} values, not whole frames of {width} channels")
        return words // width if width else 0

    def _values(self) -> Iterator[FloatArray]:
        """The motion's numbers in blocks, each cut at whitespace."""
        self.handle.seek(self.motion_offset)
        carried = b""
        while True:
            try:
                piece = self.handle.read(_MOTION_BYTES)
            except OSError as error:
                raise FormatError(self.path, f"cannot read: {error.strerror or error}") from None
            data = carried + piece
            cut = len(data) if not piece else _last_space(data)
            if cut == 0 and piece:
                carried = data  # no whitespace yet: one long word, read on
                continue
            block, carried = data[:cut], data[cut:]
            try:
                text = block.decode("utf-8")
            except UnicodeDecodeError:
                raise _not_text(self.path) from None
            values = whitespace_floats(text)
            if values is None:
                raise self._fail(f"a motion value is {first_bad_number(text.split())!r}, not a finite number")
            yield values
            if not piece:
                return

    def chunks(self, frames_per_chunk: int | None = None) -> Iterator[FloatArray]:
        """The motion in (k, C) blocks of at most ``frames_per_chunk`` frames (default 4096)."""
        frames_per_chunk = frames_per_chunk or _FRAMES_PER_CHUNK
        width, frames = self.channel_count, self.frame_count
        if width == 0:
            held = sum(len(values) for values in self._values())
            if held:
                raise self._padded(held)
            for begin in range(0, frames, frames_per_chunk):
                yield np.zeros((min(frames_per_chunk, frames - begin), 0))
            return
        step = frames_per_chunk * width
        pending = np.zeros(0)
        read = 0
        blocks = self._values()
        for values in blocks:
            read += len(values)
            if read > frames * width:
                raise self._padded(read + sum(len(more) for more in blocks))
            done = (read - len(values) - len(pending)) // width  # frames yielded before this block
            pending = np.concatenate([pending, values]) if len(pending) else values
            whole = len(pending) // width * width
            for begin in range(0, whole, step):
                chunk = pending[begin : min(begin + step, whole)].reshape(-1, width)
                self._check_scales(chunk, done + begin // width)
                yield chunk
            pending = pending[whole:]
        if read != frames * width:
            raise self._padded(read)

    def _check_scales(self, values: FloatArray, first_frame: int) -> None:
        """FormatError at the first scale channel value of ``values`` that is not 1."""
        column = 0
        for joint in self.joints:
            for channel in joint.channels:
                if channel in SCALE_CHANNELS:
                    off = np.flatnonzero(np.abs(values[:, column] - 1.0) > _SCALE_TOLERANCE)
                    if len(off):
                        value, frame = values[off[0], column], first_frame + int(off[0]) + 1
                        raise self._fail(
                            f"joint {joint.name} scales ({channel} {value:g} in frame {frame}): capd's skeletons "
                            "are rigid, so it reads scale channels only when they hold 1"
                        )
                column += 1

    def _padded(self, held_values: int) -> FormatError:
        held = held_values / self.channel_count if self.channel_count else 0
        return self._fail(
            f"truncated or padded: the header says {self.frame_count} frames of {self.channel_count} values,"
            f" the file holds {held:g}"
        )

    def read(self) -> BvhFile:
        """The whole file in memory."""
        parts = list(self.chunks())
        values = np.concatenate(parts) if parts else np.zeros((0, self.channel_count))
        return BvhFile(self.joints, self.frame_time_s, values)

    def close(self) -> None:
        self.handle.close()

    def __enter__(self) -> BvhStream:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()


def parse_bvh(text: str, path: str = "<bvh>") -> BvhFile:
    """Parse BVH text; ``FormatError`` naming ``path`` and the problem for anything else."""
    data = text.encode("utf-8")
    with BvhStream(io.BytesIO(data), len(data), path) as stream:
        return stream.read()


def depth_first_order(parents: Sequence[int]) -> list[int]:
    """Joint indices in the order a BVH hierarchy lists them (each subtree in full, in turn)."""
    children: list[list[int]] = [[] for _ in parents]
    roots: list[int] = []
    for index, parent in enumerate(parents):
        (roots if parent < 0 else children[parent]).append(index)
    order: list[int] = []
    pending = roots[::-1]
    while pending:
        index = pending.pop()
        order.append(index)
        pending.extend(reversed(children[index]))
    return order


def hierarchy_text(joints: Sequence[BvhJoint], frames: int, frame_time_s: float) -> tuple[str, list[int]]:
    """The text up to the motion (tabs for nesting, joints depth first) and the order of the
    motion's columns that follows."""
    lines = ["HIERARCHY"]

    def vector(values: Sequence[float]) -> str:
        return fixed_point_rows(np.asarray([values], dtype=np.float64), _DECIMALS, " ", trim=True).decode()[:-1]

    order = depth_first_order([j.parent for j in joints])
    depth = [0] * len(joints)
    first_column = np.cumsum([0] + [len(j.channels) for j in joints])
    columns: list[int] = []
    open_joints: list[int] = []

    def close_until(parent: int) -> None:
        while open_joints and open_joints[-1] != parent:
            closed = open_joints.pop()
            pad = "\t" * depth[closed]
            site = joints[closed].end_site
            if site is not None:
                lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {vector(site)}", f"{pad}\t}}"])
            lines.append(pad + "}")

    for index in order:
        joint = joints[index]
        close_until(joint.parent)
        depth[index] = 0 if joint.parent < 0 else depth[joint.parent] + 1
        pad = "\t" * depth[index]
        lines.append(f"{pad}{'ROOT' if joint.parent < 0 else 'JOINT'} {joint.name}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {vector(joint.offset)}")
        if joint.channels:
            lines.append(f"{pad}\tCHANNELS {len(joint.channels)} {' '.join(joint.channels)}")
        open_joints.append(index)
        columns.extend(range(first_column[index], first_column[index + 1]))
    close_until(-1)
    lines.append("MOTION")
    lines.append(f"Frames: {frames}")
    lines.append(f"Frame Time: {frame_time_s:.10g}")
    return "\n".join(lines) + "\n", columns


def motion_text(values: FloatArray) -> bytes:
    """Motion lines of (k, C) values in file column order: six decimals, trailing zeros cut."""
    return fixed_point_rows(values, _DECIMALS, " ", trim=True)


def format_bvh(bvh: BvhFile) -> str:
    """The BVH text of ``bvh``; joints are written depth first and the motion's columns follow that order."""
    head, columns = hierarchy_text(bvh.joints, len(bvh.values), bvh.frame_time_s)
    return head + motion_text(bvh.values[:, columns]).decode("ascii")


def write_bvh_chunks(
    path: str | os.PathLike[str],
    joints: Sequence[BvhJoint],
    frame_time_s: float,
    frames: int,
    chunks: Iterable[FloatArray],
    *,
    force: bool = False,
    progress: ProgressCallback | None = None,
) -> None:
    """Write a BVH file atomically, its motion chunk by chunk ((k, C) values in channel order),
    so memory does not grow with its length; ``chunks`` must give ``frames`` frames."""
    head, columns = hierarchy_text(joints, frames, frame_time_s)

    def write(handle: BinaryIO) -> None:
        handle.write(head.encode("utf-8"))
        done = 0
        for values in chunks:
            for begin in range(0, len(values), _FRAMES_PER_CHUNK):
                part = values[begin : begin + _FRAMES_PER_CHUNK]
                handle.write(motion_text(part[:, columns]))
                done += len(part)
                if progress is not None:
                    progress(done, frames)
        if done != frames:
            raise FormatError(str(path), f"{done} frames were given where {frames} were announced")

    write_atomically(path, write, force)


def read_bvh(path: str | os.PathLike[str]) -> BvhFile:
    with BvhStream.open(path) as stream:
        return stream.read()


def write_bvh(
    path: str | os.PathLike[str], bvh: BvhFile, force: bool = False, progress: ProgressCallback | None = None
) -> None:
    write_bvh_chunks(path, bvh.joints, bvh.frame_time_s, len(bvh.values), [bvh.values], force=force, progress=progress)


# ------------------------------------------------------------------------------ axes


def axis_matrix(up: str) -> FloatArray:
    """The matrix taking a file's axes to capd's Z-up axes: Y-up files turn +90° about X."""
    if up == "z":
        return np.eye(3)
    if up == "y":
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    raise ValueError(f"up axis must be 'y' or 'z', not {up!r}")


def euler_to_internal(order: str, axes: FloatArray) -> tuple[str, FloatArray]:
    """The capd-axis letters and angle signs that state the file's ``order`` rotations exactly."""
    letters = []
    signs = []
    for letter in order:
        mapped = axes[:, _AXIS[letter]]
        target = int(np.argmax(np.abs(mapped)))
        letters.append(_LETTER[target])
        signs.append(float(np.sign(mapped[target])))
    return "".join(letters), np.array(signs)


def rotations_to_internal(rotations: Rotation, axes: FloatArray) -> FloatArray:
    """Quaternions of rotations stated in file axes, re-stated in capd's axes (A·R·Aᵀ)."""
    return conjugated(np.asarray(rotations.as_quat()), axes)


def conjugated(quaternions: FloatArray, axes: FloatArray) -> FloatArray:
    """The quaternions of A·R·Aᵀ for a proper rotation A that permutes axes and flips their signs:
    the axis (vector part) turned by A, the angle (scalar part) kept, so no digit changes."""
    result = np.array(quaternions, dtype=np.float64, copy=True)
    result[..., :3] = result[..., :3] @ axes.T
    return result


def rotations_to_file(quaternions: FloatArray, axes: FloatArray) -> Rotation:
    return Rotation.from_quat(conjugated(quaternions, axes.T))


def euler_quaternions(letters: str, degrees: FloatArray) -> FloatArray:
    """(..., 4) quaternions of intrinsic rotations about ``letters`` (e.g. ``"ZXY"``) by (..., n)
    ``degrees``: the same products, in the same order, as scipy's ``Rotation.from_euler``, so
    the same bits, at a fifth of its cost on long motions (see ``bench/convert.py``)."""
    half = np.radians(degrees) / 2.0
    result: FloatArray | None = None
    for k, letter in enumerate(letters):
        about = np.zeros((*degrees.shape[:-1], 4))
        about[..., _AXIS[letter]] = np.sin(half[..., k])
        about[..., 3] = np.cos(half[..., k])
        result = about if result is None else quaternion_products(result, about)
    assert result is not None
    return result


# ------------------------------------------------------------------------------ takes


def bvh_to_take(bvh: BvhFile, name: str, length_unit: str = "cm", up: str = "y", first_frame: int = 0) -> TakeData:
    """A take of ``bvh``'s joints in capd's conventions; the file's units and axes go in the header.

    ``first_frame`` numbers the frames of a chunk of a longer motion (seq and times go on from
    there), so a file converted chunk by chunk gives the take converted whole, value for value."""
    scale = METRES_PER_UNIT[length_unit]
    axes = axis_matrix(up)
    frame_count = len(bvh.values)
    joint_count = len(bvh.joints)
    offsets = np.asarray([joint.offset for joint in bvh.joints], dtype=np.float64).reshape(1, joint_count, 3)
    file_translations = np.tile(offsets, (frame_count, 1, 1))
    local = np.zeros((frame_count, joint_count, 4))
    local[..., 3] = 1.0  # joints without rotation channels
    euler = np.zeros((frame_count, joint_count, 3))
    orders: list[str] = []
    joints: list[SkeletonJoint] = []
    by_order: dict[str, tuple[list[int], list[list[int]]]] = {}  # joints and their angle columns
    column = 0
    for index, joint in enumerate(bvh.joints):
        letters = ""
        angle_columns: list[int] = []
        for channel in joint.channels:
            if channel in POSITION_CHANNELS:
                file_translations[:, index, POSITION_CHANNELS[channel]] = bvh.values[:, column]
            elif channel in ROTATION_CHANNELS:
                letters += ROTATION_CHANNELS[channel]
                angle_columns.append(column)
            column += 1  # a scale channel holds 1 (``BvhStream`` refuses others)
        if letters:
            members = by_order.setdefault(letters, ([], []))
            members[0].append(index)
            members[1].append(angle_columns)
        orders.append(euler_to_internal(letters, axes)[0] if letters else "")
        joints.append(
            SkeletonJoint(
                name=joint.name,
                parent=joint.parent,
                offset=_to_vector(scale * axes @ np.asarray(joint.offset)),
                end_site=None if joint.end_site is None else _to_vector(scale * axes @ np.asarray(joint.end_site)),
                translates=any(c in POSITION_CHANNELS for c in joint.channels),
            )
        )
    for letters, (indices, columns) in by_order.items():  # every joint of one rotation order at once
        angles = bvh.values[:, columns]  # (T, joints, letters)
        local[:, indices] = euler_quaternions(letters, angles)
        euler[:, indices, : len(letters)] = angles * euler_to_internal(letters, axes)[1]
    local = conjugated(local, axes)
    translations = scale * file_translations @ axes.T
    motion = JointMotion(Skeleton(tuple(joints)), 1.0 / bvh.frame_time_s, local, translations, euler, orders)
    source = {
        "format": "bvh",
        "file": name,
        "length_unit": length_unit,
        "up": up,
        "frame_time_s": bvh.frame_time_s,
        "channels": {j.name: list(j.channels) for j in bvh.joints},
    }
    take = motion_to_take(motion, "bvh", source)
    if first_frame:
        numbers = first_frame + np.arange(frame_count, dtype=np.int64)
        take.frames.seq = numbers
        take.frames.t_host_ns = np.round(numbers * (1e9 / motion.rate_hz)).astype(np.int64)
    return take


def _to_vector(values: FloatArray) -> tuple[float, float, float]:
    return (float(values[0]), float(values[1]), float(values[2]))


def header_frame_time(header: TakeHeader) -> float | None:
    """The frame time a take's header gives (its source file's, or one over its rate), or None."""
    source_time = header.source.get("frame_time_s")
    if source_time:
        return float(source_time)
    return 1.0 / header.rate_hz if header.rate_hz else None


def _frame_time(data: TakeData) -> float:
    stated = header_frame_time(data.header)
    if stated is not None:
        return stated
    times = data.frames.t_host_ns
    if len(times) > 1:
        return float(np.median(np.diff(times))) / 1e9
    return 1.0 / 30.0


@dataclass(frozen=True)
class BvhExport:
    """How a take's joints become a BVH file's channels: the file's joints (units and axes of the
    take's BVH source, else centimetres and Y up) and each joint's rotation letters; ``values``
    turns any block of the take's frames into motion values, so a take is written chunk by chunk."""

    joints: tuple[BvhJoint, ...]
    skeleton: Skeleton
    scale: float
    axes: FloatArray
    path: str
    internal: tuple[tuple[str, FloatArray], ...]  # each joint's rotation letters and signs about capd's axes

    @classmethod
    def of(cls, header: TakeHeader, path: str, order: str | None = None) -> BvhExport:
        """``order`` (e.g. ``"ZXY"``) sets every joint's rotation channels, else each keeps the
        source file's (``ZXY`` when the take has none)."""
        skeleton = header.skeleton
        if skeleton is None:
            raise FormatError(path, "the take has no skeleton (BVH needs one: convert from BVH or ASF/AMC)")
        source = header.source
        from_bvh = source.get("format") == "bvh"
        length_unit = str(source.get("length_unit", "cm")) if from_bvh else "cm"
        up = str(source.get("up", "y")) if from_bvh else "y"
        scale = METRES_PER_UNIT[length_unit]
        axes = axis_matrix(up)
        source_channels: dict[str, list[str]] = source.get("channels", {}) if from_bvh else {}
        joints: list[BvhJoint] = []
        for joint in skeleton.joints:
            channels = list(source_channels.get(joint.name, []))
            if not channels:
                channels = list(POSITION_CHANNELS) if joint.parent < 0 or joint.translates else []
                channels += [f"{letter}rotation" for letter in DEFAULT_ORDER]
            if order is not None:
                positions_first = [c for c in channels if c in POSITION_CHANNELS]
                scales_last = [c for c in channels if c in SCALE_CHANNELS]
                channels = positions_first + [f"{letter}rotation" for letter in order] + scales_last
            site = joint.end_site
            joints.append(
                BvhJoint(
                    name=joint.name,
                    parent=joint.parent,
                    offset=_to_vector(axes.T @ np.asarray(joint.offset) / scale),
                    channels=tuple(channels),
                    end_site=None if site is None else _to_vector(axes.T @ np.asarray(site) / scale),
                )
            )
        internal = tuple(euler_to_internal(joint.rotation_order, axes) for joint in joints)
        return cls(tuple(joints), skeleton, scale, axes, path, internal)

    def values(self, frames: FrameBlock) -> FloatArray:
        """(k, C) motion values of ``frames`` in channel order (frames without joints: rest pose)."""
        skeleton = self.skeleton
        block = frames.joints
        if block is None:  # frames recorded before a solve, as a take read whole fills them in
            block = JointBlock.missing(skeleton.names, [""] * len(skeleton), len(frames))
        if block.names != skeleton.names:
            raise FormatError(self.path, "the take's joints do not match its skeleton")
        translations = skeleton.local_translations(block.positions, block.global_rotations)
        file_translations = translations @ self.axes / self.scale
        columns: list[FloatArray] = []
        for index, joint in enumerate(self.joints):
            angles = _file_angles(
                block, index, joint.rotation_order, self.axes, self.path, internal=self.internal[index]
            )
            rotation_position = 0
            for channel in joint.channels:
                if channel in POSITION_CHANNELS:
                    columns.append(file_translations[:, index, POSITION_CHANNELS[channel]])
                elif channel in ROTATION_CHANNELS:
                    columns.append(angles[:, rotation_position])
                    rotation_position += 1
                else:
                    columns.append(np.ones(len(frames)))  # a scale channel: rigid joints scale by 1
        return np.stack(columns, axis=1) if columns else np.zeros((len(frames), 0))


def take_to_bvh(data: TakeData, path: str, order: str | None = None) -> BvhFile:
    """The BVH of a take with a skeleton; ``order`` (e.g. ``"ZXY"``) sets every joint's rotation
    channels, else each keeps the source file's (``ZXY`` when the take has none)."""
    export = BvhExport.of(data.header, path, order)
    if data.frames.joints is None:
        raise FormatError(path, "the take has no skeleton (BVH needs one: convert from BVH or ASF/AMC)")
    return BvhFile(export.joints, _frame_time(data), export.values(data.frames))


def _file_angles(
    joints: JointBlock, index: int, letters: str, axes: FloatArray, path: str, *, internal: tuple[str, FloatArray]
) -> FloatArray:
    """(T, len(letters)) degrees: exactly the stored angles when they are in this order (``internal``:
    ``euler_to_internal`` of it), else computed from the local rotations."""
    if not letters:
        return np.zeros((len(joints.positions), 0))
    internal_order, signs = internal
    if joints.euler_orders[index] == internal_order:
        return np.asarray(joints.euler_deg[:, index, : len(letters)] * signs)
    if len(letters) != 3:
        raise FormatError(path, f"cannot state a joint's rotation in the {len(letters)} channels {letters}")
    rotation: Any = rotations_to_file(joints.local_rotations[:, index], axes)  # scipy-stubs want a literal order
    return np.asarray(rotation.as_euler(letters, degrees=True, suppress_warnings=True))
