"""Acclaim ASF skeletons and AMC motions (the CMU database's format), read into takes; no writing.

Forward kinematics follows the Acclaim convention as the CMU files use it: a bone's global
rotation is ``G = G_parent · C · M · C⁻¹`` where ``C`` is the bone's ``axis`` rotation and ``M``
the frame's rotation from its ``dof`` values, each applied about fixed axes in the order listed;
the bone's end is its start plus ``length · G · direction``. The root's rotation uses its
``axis`` order and ``orientation``; its AMC values follow its ``order`` line and give its
position directly (the ASF's root ``position``, zero in the CMU files, is not added).

In the take each bone becomes a joint placed at the bone's start (its parent's end) with the
bone's rotation, so the bone's vector is the offset of its children (and the end site of a leaf):
this is the form BVH can carry. Lengths convert to metres by ``:units length`` (CMU's 0.45 means
a unit is 1/0.45 inch) and axes from the files' Y up to capd's Z up, at this boundary.
"""

from __future__ import annotations

import os
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from capd.errors import FormatError
from capd.files import read_text
from capd.formats.bvh import (
    MEMORY_FLOOR_BYTES,
    MEMORY_PER_FILE_BYTE,
    TAKE_BYTES_PER_JOINT_FRAME,
    axis_matrix,
    euler_to_internal,
    rotations_to_internal,
)
from capd.formats.numbers import first_bad_number, strict_count, strict_float
from capd.frame import FloatArray
from capd.takes.joints import Skeleton, SkeletonJoint
from capd.takes.model import TakeData
from capd.takes.motion import JointMotion, motion_to_take

INCH_M = 0.0254
DEFAULT_RATE_HZ = 120.0  # AMC files do not state their rate; the CMU database's is 120 Hz
_ROTATION_DOFS = {"rx": "x", "ry": "y", "rz": "z"}
_ROOT_DOFS = {"tx", "ty", "tz", *_ROTATION_DOFS}
_EULER_ORDER_IN_TAKE = "ZXY"  # the BVH default order, so an export takes the stored angles as they are


@dataclass
class AsfBone:
    name: str
    direction: FloatArray
    length: float
    axis_angles: FloatArray
    axis_order: str
    dofs: list[str] = field(default_factory=list)
    parent: str = "root"


@dataclass
class AsfSkeleton:
    """An ASF file: its bones (``root`` first, parents before children) and units."""

    bones: list[AsfBone]
    root_order: list[str]
    root_axis: str
    root_orientation: FloatArray
    metres_per_unit: float
    degrees: bool


def _sections(text: str) -> dict[str, list[list[str]]]:
    sections: dict[str, list[list[str]]] = {}
    current: list[list[str]] | None = None
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith(":"):
            words = line[1:].split()
            if not words:
                continue
            current = sections.setdefault(words[0].lower(), [])
            if len(words) > 1:
                current.append(words[1:])
            continue
        if current is not None:
            current.append(line.split())
    return sections


def _floats(words: list[str], count: int, what: str, path: str) -> FloatArray:
    values = [strict_float(w) for w in words[:count]]
    if len(values) != count or None in values:
        raise FormatError(
            path, f"not a readable ASF file: {what} needs {count} finite numbers, has {' '.join(words)!r}"
        )
    return np.array(values, dtype=np.float64)


def _axis_order(word: str, what: str, path: str) -> str:
    """An ``axis`` order: each of X, Y and Z once (what the rotation about fixed axes needs)."""
    order = word.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise FormatError(path, f"not a readable ASF file: {what} is {word!r}, not an order of X, Y and Z")
    return order


def _dofs(words: list[str], allowed: set[str], what: str, path: str) -> list[str]:
    dofs = [w.lower() for w in words]
    unknown = [d for d in dofs if d not in allowed]
    if unknown:
        raise FormatError(
            path, f"not a readable ASF file: {what} has {' '.join(unknown)} (known: {' '.join(sorted(allowed))})"
        )
    if len(set(dofs)) != len(dofs):
        raise FormatError(path, f"not a readable ASF file: {what} lists a degree of freedom twice: {' '.join(words)}")
    return dofs


def parse_asf(text: str, path: str = "<asf>") -> AsfSkeleton:
    sections = _sections(text)
    for needed in ("root", "bonedata", "hierarchy"):
        if needed not in sections:
            raise FormatError(path, f"not an ASF file (no :{needed} section)")
    units = {words[0].lower(): words[1] for words in sections.get("units", []) if len(words) >= 2}
    length_factor = strict_float(units.get("length", "1"))
    if length_factor is None or length_factor <= 0:
        raise FormatError(path, f"not a readable ASF file: units length is {units['length']!r}, not a positive number")
    angle = units.get("angle", "deg").lower()
    if angle not in ("deg", "degree", "degrees", "rad", "radian", "radians"):
        raise FormatError(path, f"not a readable ASF file: units angle is {units['angle']!r} (deg or rad)")
    degrees = angle.startswith("deg")
    root = {words[0].lower(): words[1:] for words in sections["root"] if words}
    root_order = _dofs(root.get("order", ["TX", "TY", "TZ", "RX", "RY", "RZ"]), _ROOT_DOFS, "root order", path)
    root_axis = _axis_order("".join(root.get("axis", ["XYZ"])), "root axis", path)
    orientation = _floats(root.get("orientation", ["0", "0", "0"]), 3, "root orientation", path)
    bones = [AsfBone("root", np.zeros(3), 0.0, orientation, root_axis, [])]
    block: dict[str, list[str]] | None = None
    limits_open = False
    for words in sections["bonedata"]:
        key = words[0].lower()
        if key == "begin":
            block, limits_open = {}, False
        elif key == "end":
            if block is None:
                raise FormatError(path, "not a readable ASF file: 'end' without 'begin' in :bonedata")
            bones.append(_bone(block, path))
            block = None
        elif block is not None:
            if key == "limits":
                limits_open = True
            elif not limits_open or not words[0].startswith("("):
                limits_open = False
                block[key] = words[1:]
    if block is not None:
        raise FormatError(path, "not a readable ASF file: truncated inside :bonedata")
    names = [b.name for b in bones]
    if len(set(names)) != len(names):
        raise FormatError(path, "not a readable ASF file: two bones have the same name")
    known = set(names)
    children: dict[str, list[str]] = {}
    for words in sections["hierarchy"]:
        if words[0].lower() in ("begin", "end"):
            continue
        for child in words[1:]:
            if child not in known or words[0] not in known:
                raise FormatError(path, f"not a readable ASF file: hierarchy names unknown bone in {' '.join(words)!r}")
            children.setdefault(words[0], []).append(child)
    by_name = {bone.name: bone for bone in bones}
    ordered: list[AsfBone] = []
    pending = deque(["root"])
    placed: set[str] = set()
    while pending:  # breadth first: parents before children, and no recursion however deep
        name = pending.popleft()
        if name in placed:
            raise FormatError(path, f"not a readable ASF file: bone {name} has two parents or is its own ancestor")
        placed.add(name)
        ordered.append(by_name[name])
        for child in children.get(name, []):
            by_name[child].parent = name
            pending.append(child)
    if len(ordered) != len(bones):
        missing = ", ".join(b.name for b in bones if b.name not in placed)
        raise FormatError(path, f"not a readable ASF file: bones outside the hierarchy: {missing}")
    return AsfSkeleton(ordered, root_order, root_axis, orientation, INCH_M / length_factor, degrees)


def _bone(block: dict[str, list[str]], path: str) -> AsfBone:
    if "name" not in block or not block["name"]:
        raise FormatError(path, "not a readable ASF file: a bone without a name")
    name = block["name"][0]
    axis = block.get("axis", ["0", "0", "0", "XYZ"])
    dofs = [d.lower() for d in block.get("dof", [])]
    translation = [d for d in dofs if d not in _ROTATION_DOFS]
    if translation:
        raise FormatError(path, f"bone {name} has dof {' '.join(translation)}; capd reads rotation dofs only")
    dofs = _dofs(dofs, set(_ROTATION_DOFS), f"the dof of {name}", path)
    length = _floats(block.get("length", []), 1, f"the length of {name}", path)[0]
    return AsfBone(
        name=name,
        direction=_floats(block.get("direction", []), 3, f"the direction of {name}", path),
        length=float(length),
        axis_angles=_floats(axis, 3, f"the axis of {name}", path),
        axis_order=_axis_order(axis[3] if len(axis) > 3 else "XYZ", f"the axis order of {name}", path),
        dofs=dofs,
    )


def parse_amc(text: str, skeleton: AsfSkeleton, path: str = "<amc>") -> dict[str, FloatArray]:
    """(T, dofs) values per bone, frame after frame; every frame must list every moving bone."""
    moving = {b.name: len(b.dofs) for b in skeleton.bones[1:] if b.dofs}
    moving["root"] = len(skeleton.root_order)
    frames: list[dict[str, list[float]]] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith(("#", ":")):
            continue
        words = line.split()
        if len(words) == 1 and strict_count(words[0]) is not None:
            frames.append({})
            continue
        if not frames:
            raise FormatError(path, f"not an AMC file: line {number} comes before the first frame number")
        name = words[0]
        if name not in moving:
            raise FormatError(
                path, f"not a readable AMC file: line {number} names {name!r}, not a moving bone of the ASF"
            )
        bad = first_bad_number(words[1:])
        if bad is not None:
            raise FormatError(path, f"not a readable AMC file: line {number} has {bad!r}, not a finite number")
        values = [float(w) for w in words[1:]]
        if len(values) != moving[name]:
            raise FormatError(path, f"not a readable AMC file: line {number}: {name} needs {moving[name]} values")
        frames[-1][name] = values
    if not frames:
        raise FormatError(path, "not an AMC file (no frames)")
    for index, frame in enumerate(frames):
        missing = [name for name in moving if name not in frame]
        if missing:
            where = "the last frame (truncated?)" if index == len(frames) - 1 else f"frame {index + 1}"
            raise FormatError(path, f"not a readable AMC file: {where} lacks {', '.join(missing)}")
    return {name: np.array([frame[name] for frame in frames]) for name in moving}


def _fixed_axes(order: str, angles: FloatArray, degrees: bool) -> Rotation:
    """Rotations about fixed axes applied in ``order`` (Acclaim's convention); angles (T, k)."""
    return Rotation.from_euler(order.lower(), angles, degrees=degrees)


def amc_motion(skeleton: AsfSkeleton, values: dict[str, FloatArray], rate_hz: float) -> JointMotion:
    """The ASF/AMC motion as joints at bone starts, in capd's axes and metres."""
    axes = axis_matrix("y")
    scale = skeleton.metres_per_unit
    root_values = values["root"]
    frame_count = len(root_values)
    joint_index = {bone.name: i for i, bone in enumerate(skeleton.bones)}
    parents = {bone.parent for bone in skeleton.bones[1:]}
    local = np.zeros((frame_count, len(skeleton.bones), 4))
    translations = np.zeros((frame_count, len(skeleton.bones), 3))
    joints: list[SkeletonJoint] = []
    for index, bone in enumerate(skeleton.bones):
        if bone.name == "root":
            order = skeleton.root_order
            position = np.zeros((frame_count, 3))
            angles = np.zeros((frame_count, 0))
            letters = ""
            for column, dof in enumerate(order):
                if dof in ("tx", "ty", "tz"):
                    position[:, "xyz".index(dof[1])] = root_values[:, column]
                elif dof in _ROTATION_DOFS:
                    letters += _ROTATION_DOFS[dof]
                    angles = np.concatenate([angles, root_values[:, column : column + 1]], axis=1)
            axis = _fixed_axes(skeleton.root_axis, skeleton.root_orientation[None, :], skeleton.degrees)
            moved = _fixed_axes(letters or "x", angles if letters else np.zeros((frame_count, 1)), skeleton.degrees)
            rotation = axis * moved * axis.inv()
            translations[:, index] = scale * position @ axes.T
            joints.append(SkeletonJoint("root", -1, (0.0, 0.0, 0.0), translates=True))
        else:
            parent = skeleton.bones[joint_index[bone.parent]]
            axis = _fixed_axes(bone.axis_order, bone.axis_angles[None, :], skeleton.degrees)
            if bone.dofs:
                letters = "".join(_ROTATION_DOFS[d] for d in bone.dofs)
                moved = _fixed_axes(letters, values[bone.name], skeleton.degrees)
            else:
                moved = Rotation.identity(frame_count)
            rotation = axis * moved * axis.inv()
            offset = scale * axes @ (parent.length * parent.direction)
            translations[:, index] = offset
            end_site = None if bone.name in parents else tuple(scale * axes @ (bone.length * bone.direction))
            joints.append(
                SkeletonJoint(
                    bone.name,
                    joint_index[bone.parent],
                    (float(offset[0]), float(offset[1]), float(offset[2])),
                    end_site=None if end_site is None else (float(end_site[0]), float(end_site[1]), float(end_site[2])),
                )
            )
        local[:, index] = rotations_to_internal(rotation, axes)
    internal_order, _ = euler_to_internal(_EULER_ORDER_IN_TAKE, axes)
    rotations: list[Any] = [Rotation.from_quat(local[:, j]) for j in range(len(joints))]  # stubs want a literal
    euler = np.stack([r.as_euler(internal_order, degrees=True, suppress_warnings=True) for r in rotations], axis=1)
    return JointMotion(Skeleton(tuple(joints)), rate_hz, local, translations, euler, [internal_order] * len(joints))


def find_asf(amc: str | os.PathLike[str]) -> Path:
    """The ASF beside an AMC: ``NAME.asf`` for ``NAME_NN.amc`` (CMU naming), else the only one."""
    amc_path = Path(amc)
    stem = amc_path.stem
    while stem:
        candidate = amc_path.with_name(f"{stem}.asf")
        if candidate.exists():
            return candidate
        if "_" not in stem:
            break
        stem = stem.rsplit("_", 1)[0]
    found = sorted(amc_path.parent.glob("*.asf"))
    if len(found) == 1:
        return found[0]
    raise FormatError(str(amc_path), "no ASF skeleton found beside it (name one with --asf)")


def read_asf_amc(
    amc: str | os.PathLike[str], asf: str | os.PathLike[str] | None = None, rate_hz: float = DEFAULT_RATE_HZ
) -> TakeData:
    """A take of an AMC motion on its ASF skeleton (found beside the AMC when not given)."""
    asf_path = Path(asf) if asf is not None else find_asf(amc)
    asf_text = read_text(asf_path, "an ASF")
    skeleton = parse_asf(asf_text, str(asf_path))
    amc_text = read_text(amc, "an AMC")
    values = parse_amc(amc_text, skeleton, str(amc))
    frames = len(values["root"])
    need = frames * len(skeleton.bones) * TAKE_BYTES_PER_JOINT_FRAME
    if need > max(MEMORY_FLOOR_BYTES, MEMORY_PER_FILE_BYTE * (len(asf_text) + len(amc_text))):
        raise FormatError(
            str(amc), f"{frames} frames of {len(skeleton.bones)} bones would take {need / 2**20:.0f} MB in memory"
        )
    if not np.isfinite(rate_hz) or rate_hz <= 0:
        raise FormatError(str(amc), f"a rate of {rate_hz:g} Hz cannot be played (give --rate above 0)")
    motion = amc_motion(skeleton, values, rate_hz)
    source = {
        "format": "asf/amc",
        "file": Path(amc).name,
        "asf": asf_path.name,
        "metres_per_unit": skeleton.metres_per_unit,
        "up": "y",
    }
    return motion_to_take(motion, "amc", source)
