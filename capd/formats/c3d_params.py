"""The parameter section of a C3D file: groups and parameters, parsed tolerantly, kept as bytes.

A parameter's value is kept as the bytes it had in the file, converted to Intel byte order
(little-endian integers, IEEE floats), so a group capd does not understand is written back with
the same values it was read with. Parsing accepts what the field's readers accept (BTK, ezc3d):
a wrong block count in the section's header, a parameter pointing past the section, parameters of
a group that is never declared (dropped, with a warning), a parameter of a type C3D does not
define or with more than 7 dimensions (dropped, with a warning: no reader could read it back;
the entries after it are walked to by its offset) and duplicated names (the first is kept); it
refuses, with one line, only what cannot be walked at all. No point or analog data here.

Type codes are C3D's: -1 characters, 1 bytes, 2 16-bit integers, 4 32-bit floats.
"""

from __future__ import annotations

import base64
import math
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

INTEL, DEC, MIPS = 84, 85, 86
PROCESSOR_NAMES = {INTEL: "Intel", DEC: "DEC", MIPS: "MIPS"}
CHAR, BYTE, INT16, FLOAT = -1, 1, 2, 4
_MAX_DIMENSIONS = 7


def dec_to_ieee(raw: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """DEC (VAX F) floats, 4 bytes each as stored, as IEEE floats.

    A VAX F float stores its two 16-bit halves in the other order from an Intel float and its
    exponent is biased by 2 more, so swapping the halves and dividing by 4 gives the value."""
    swapped = np.ascontiguousarray(raw.reshape(-1, 4)[:, [2, 3, 0, 1]])
    values: npt.NDArray[np.float32] = (swapped.view("<f4").reshape(-1) / np.float32(4.0)).astype(np.float32)
    return values


def floats_to_ieee(raw: bytes | npt.NDArray[np.uint8], processor: int) -> npt.NDArray[np.float32]:
    """Floats of a file of ``processor`` type as IEEE floats in native order."""
    array = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, bytes) else raw
    if processor == DEC:
        return dec_to_ieee(array)
    return array.view(">f4" if processor == MIPS else "<f4").astype(np.float32)


def ieee_to_processor(values: npt.ArrayLike, processor: int) -> bytes:
    """IEEE floats as a file of ``processor`` type stores them (the inverse of ``floats_to_ieee``)."""
    array = np.asarray(values, dtype=np.float32).reshape(-1)
    if processor == MIPS:
        return array.astype(">f4").tobytes()
    if processor == DEC:
        raw = (array * np.float32(4.0)).astype("<f4").view(np.uint8).reshape(-1, 4)
        return np.ascontiguousarray(raw[:, [2, 3, 0, 1]]).tobytes()
    return array.astype("<f4").tobytes()


def _from_intel(type_code: int, data: bytes, processor: int) -> bytes:
    if processor == INTEL or type_code in (CHAR, BYTE):
        return data
    if type_code == INT16:
        return data if processor == DEC else np.frombuffer(data, dtype="<i2").astype(">i2").tobytes()
    return ieee_to_processor(np.frombuffer(data, dtype="<f4"), processor)


def _to_intel(type_code: int, data: bytes, processor: int) -> bytes:
    if processor == INTEL or type_code in (CHAR, BYTE):
        return data
    if type_code == INT16:
        if processor == DEC:
            return data
        return np.frombuffer(data, dtype=">i2").astype("<i2").tobytes()
    return floats_to_ieee(data, processor).astype("<f4").tobytes()


@dataclass
class Parameter:
    """One parameter: its type, dimensions and value bytes (Intel order)."""

    name: str
    type_code: int
    dimensions: tuple[int, ...]
    data: bytes
    description: str = ""
    locked: bool = False

    @property
    def count(self) -> int:
        return math.prod(self.dimensions)

    def numbers(self) -> npt.NDArray[np.float64]:
        """The values as numbers, flat (column-major as C3D stores them)."""
        dtype = {BYTE: "<u1", INT16: "<i2", FLOAT: "<f4"}.get(self.type_code)
        if dtype is None:
            raise ValueError(f"parameter {shown(self.name)} holds characters, not numbers")
        return np.frombuffer(self.data, dtype=dtype).astype(np.float64)

    def number(self, default: float | None = None) -> float:
        values = self.numbers()
        if len(values) == 0:
            if default is None:
                raise ValueError(f"parameter {shown(self.name)} is empty")
            return default
        return float(values[0])

    def unsigned(self) -> list[int]:
        """16-bit values read as unsigned (frame numbers, counts beyond 32,767)."""
        if self.type_code != INT16:
            return [int(v) for v in self.numbers()]
        return [int(v) for v in np.frombuffer(self.data, dtype="<u2")]

    def strings(self) -> list[str]:
        """A character parameter as its strings, NUL and space padding removed."""
        if self.type_code != CHAR:
            raise ValueError(f"parameter {shown(self.name)} holds numbers, not characters")
        text = self.data.decode("latin-1")
        if len(self.dimensions) <= 1:
            return [_clean(text)]
        width = self.dimensions[0]
        return [_clean(text[i : i + width]) for i in range(0, len(text), width)] if width else []

    def string(self) -> str:
        found = self.strings()
        return " ".join(found) if len(self.dimensions) > 1 else (found[0] if found else "")

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "type": self.type_code,
            "dimensions": list(self.dimensions),
            "data": base64.b64encode(self.data).decode("ascii"),
            "description": self.description,
            "locked": self.locked,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Parameter:
        return cls(
            str(data["name"]),
            int(data["type"]),
            tuple(int(d) for d in data["dimensions"]),
            base64.b64decode(str(data["data"])),
            str(data.get("description", "")),
            bool(data.get("locked", False)),
        )

    @classmethod
    def of_numbers(cls, name: str, type_code: int, values: Sequence[float], description: str = "") -> Parameter:
        dtype = {BYTE: "<u1", INT16: "<i2", FLOAT: "<f4"}[type_code]
        data = np.asarray(values).astype(dtype).tobytes()
        return cls(name, type_code, (len(values),), data, description)

    @classmethod
    def of_number(cls, name: str, type_code: int, value: float, description: str = "") -> Parameter:
        parameter = cls.of_numbers(name, type_code, [value], description)
        parameter.dimensions = ()
        return parameter

    @classmethod
    def of_strings(cls, name: str, values: Sequence[str], description: str = "", width: int = 0) -> Parameter:
        width = max([width, 1, *(len(v) for v in values)])
        data = b"".join(v.encode("latin-1", "replace").ljust(width, b" ")[:width] for v in values)
        return cls(name, CHAR, (width, len(values)), data, description)

    @classmethod
    def of_string(cls, name: str, value: str, description: str = "") -> Parameter:
        data = value.encode("latin-1", "replace")[:255]
        return cls(name, CHAR, (len(data),), data, description)


def _clean(text: str) -> str:
    return text.replace("\x00", " ").strip()


_SHOWN_LIMIT = 40


def shown(name: str) -> str:
    """A name read from a file, fit for a one-line message: printable ASCII as it is, any other
    character as ``\\xNN`` (a file's names are bytes, read as Latin-1), cut after 40 characters."""
    text = "".join(c if " " <= c <= "~" else f"\\x{ord(c):02x}" for c in name)
    return text if len(text) <= _SHOWN_LIMIT else text[:_SHOWN_LIMIT] + "..."


@dataclass
class Group:
    """One group: its number in the file, name, description and parameters in file order."""

    number: int
    name: str
    description: str = ""
    locked: bool = False
    parameters: dict[str, Parameter] = field(default_factory=dict)

    def get(self, name: str) -> Parameter | None:
        return self.parameters.get(name.upper())

    def set(self, parameter: Parameter) -> None:
        self.parameters[parameter.name.upper()] = parameter

    def to_json(self) -> dict[str, Any]:
        return {
            "number": self.number,
            "name": self.name,
            "description": self.description,
            "locked": self.locked,
            "parameters": [p.to_json() for p in self.parameters.values()],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Group:
        group = cls(int(data["number"]), str(data["name"]), str(data.get("description", "")), bool(data.get("locked")))
        for item in data.get("parameters") or []:
            group.set(Parameter.from_json(item))
        return group


@dataclass
class Parameters:
    """Every group of a file, in file order, by upper-case name."""

    groups: dict[str, Group] = field(default_factory=dict)

    def __iter__(self) -> Iterator[Group]:
        return iter(self.groups.values())

    def group(self, name: str) -> Group | None:
        return self.groups.get(name.upper())

    def get(self, key: str) -> Parameter | None:
        """``GROUP:NAME``, or None."""
        group_name, _, name = key.partition(":")
        group = self.group(group_name)
        return None if group is None else group.get(name)

    def ensure(self, name: str, description: str = "") -> Group:
        """The group ``name``, added with a fresh number when absent."""
        found = self.group(name)
        if found is not None:
            return found
        number = max((g.number for g in self.groups.values()), default=0) + 1
        group = Group(number, name.upper(), description)
        self.groups[group.name] = group
        return group

    def copy(self) -> Parameters:
        return Parameters.from_json(self.to_json())

    def to_json(self) -> list[dict[str, Any]]:
        return [g.to_json() for g in self.groups.values()]

    @classmethod
    def from_json(cls, data: list[dict[str, Any]]) -> Parameters:
        parameters = cls()
        for item in data:
            group = Group.from_json(item)
            parameters.groups[group.name.upper()] = group
        return parameters

    def encode(self, processor: int = INTEL) -> bytes:
        """The section as a file of ``processor`` type holds it (capd writes Intel), its 4-byte
        header first, padded to whole 512-byte blocks."""
        order = ">" if processor == MIPS else "<"
        body = bytearray()
        entries: list[bytes] = []
        for group in self.groups.values():
            entries.append(_entry(group.name, -group.number, group.locked, _desc(group.description), order))
            for parameter in group.parameters.values():
                dims = parameter.dimensions
                data = _from_intel(parameter.type_code, parameter.data, processor)
                value = struct.pack("<bB", parameter.type_code, len(dims)) + bytes(dims) + data
                entries.append(
                    _entry(parameter.name, group.number, parameter.locked, value + _desc(parameter.description), order)
                )
        for k, entry in enumerate(entries):
            body += entry
            if k == len(entries) - 1:
                # the last entry's offset is 0: the end of the section
                name_length = abs(struct.unpack_from("<b", entry)[0])
                offset_at = len(body) - len(entry) + 2 + name_length
                body[offset_at : offset_at + 2] = b"\x00\x00"
        blocks = max(1, -(-(4 + len(body)) // 512))
        section = struct.pack("<BBBB", 1, 0x50, blocks, processor) + bytes(body)
        return section.ljust(blocks * 512, b"\x00")


def _desc(text: str) -> bytes:
    data = text.encode("latin-1", "replace")[:255]
    return bytes([len(data)]) + data


def _entry(name: str, group_id: int, locked: bool, rest: bytes, order: str) -> bytes:
    encoded = name.encode("latin-1", "replace")[:127]
    length = -len(encoded) if locked else len(encoded)
    return struct.pack("<bb", length, group_id) + encoded + struct.pack(f"{order}h", 2 + len(rest)) + rest


def processor_of(section: bytes) -> int:
    """The processor type byte of a parameter section; ValueError when it is none of the three."""
    processor = section[3]
    if processor not in PROCESSOR_NAMES:
        raise ValueError(f"unknown processor type {processor} (expected 84 Intel, 85 DEC or 86 MIPS)")
    return processor


def parse(section: bytes, warnings: list[str]) -> tuple[Parameters, int]:
    """The groups of a parameter section (its bytes up to the data) and its processor type.

    Problems a reader can walk past are appended to ``warnings``; ValueError for the rest."""
    if len(section) < 4:
        raise ValueError("the parameter section is cut short")
    processor = processor_of(section)
    int16 = ">h" if processor == MIPS else "<h"
    groups: dict[int, Group] = {}
    pending: list[tuple[int, Parameter]] = []
    position = 4
    end = len(section)
    while position + 2 <= end:
        name_length, group_id = struct.unpack_from("<bb", section, position)
        if name_length == 0 or group_id == 0:
            break
        locked = name_length < 0
        name_length = abs(name_length)
        name_at = position + 2
        if name_at + name_length + 2 > end:
            warnings.append("the parameter section ends inside an entry; the entries before it were kept")
            break
        name = _clean(section[name_at : name_at + name_length].decode("latin-1"))
        offset_at = name_at + name_length
        (offset,) = struct.unpack_from(int16, section, offset_at)
        body = offset_at + 2
        next_entry = offset_at + offset if offset > 0 else end
        if group_id < 0:
            description = _read_description(section, body, end)
            if -group_id not in groups:
                groups[-group_id] = Group(-group_id, name, description, locked)
            else:
                warnings.append(
                    f"group number {-group_id} is declared twice: the first ({shown(groups[-group_id].name)}) was kept"
                )
        elif (problem := _unreadable_value(section, body, end)) is not None:
            warnings.append(f"parameter {shown(name)} {problem}: it was dropped, the entries after it kept")
        else:
            parameter = _read_parameter(section, body, end, name, locked=locked, processor=processor)
            if parameter is None:
                warnings.append(
                    f"parameter {shown(name)} runs past the parameter section; it and the rest were dropped"
                )
                break
            pending.append((group_id, parameter))
        if offset <= 0:
            break
        if next_entry > end:
            break  # the last entry's offset often points at the data rather than saying 0
        position = next_entry
    parameters = Parameters()
    for group in groups.values():
        parameters.groups.setdefault(group.name.upper(), group)
    orphans = 0
    for group_id, parameter in pending:
        owner = groups.get(group_id)
        if owner is None:
            orphans += 1
        elif owner.get(parameter.name) is None:
            owner.set(parameter)
    if orphans:
        warnings.append(f"{orphans} parameters belong to no declared group and were dropped")
    return parameters, processor


def _unreadable_value(section: bytes, at: int, end: int) -> str | None:
    """What makes the value of the parameter starting at ``at`` unreadable (a type C3D does not
    define, more dimensions than it allows), or None; the entry's offset still leads past it."""
    if at + 2 > end:
        return None
    type_code, dimension_count = struct.unpack_from("<bB", section, at)
    if type_code not in (CHAR, BYTE, INT16, FLOAT):
        return f"has the type {type_code}, which C3D does not define"
    if dimension_count > _MAX_DIMENSIONS:
        return f"has {dimension_count} dimensions (C3D allows {_MAX_DIMENSIONS})"
    return None


def _read_description(section: bytes, at: int, end: int) -> str:
    if at >= end:
        return ""
    length = section[at]
    return section[at + 1 : min(end, at + 1 + length)].decode("latin-1").strip()


def _read_parameter(section: bytes, at: int, end: int, name: str, *, locked: bool, processor: int) -> Parameter | None:
    if at + 2 > end:
        return None
    type_code, dimension_count = struct.unpack_from("<bB", section, at)
    dims_at = at + 2
    if dims_at + dimension_count > end:
        return None
    dimensions = tuple(section[dims_at : dims_at + dimension_count])
    size = abs(type_code) * math.prod(dimensions)
    data_at = dims_at + dimension_count
    if data_at + size > end:
        return None
    data = _to_intel(type_code, bytes(section[data_at : data_at + size]), processor)
    description = _read_description(section, data_at + size, end)
    return Parameter(name, type_code, dimensions, data, description, locked)
