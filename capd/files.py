"""Reading and writing a user's files safely; no formats.

Reading: only regular files are read (a device node such as ``/dev/zero``, a FIFO or a folder
named as input is refused before a byte is read), so a reader's size is the file's size.

Writing: a temporary file beside the target, synced, then renamed. A reader of the target sees the
old file or the whole new one, never half of one; a failed write leaves the target as it was and
no temporary file behind; an existing file is replaced only when the caller was told to
(``--force``); and a new file gets the permissions the user's umask gives, as any program's would.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from capd.errors import FormatError


def _umask() -> int:
    """The process's umask, read without changing it where Linux shows it (``/proc/self/status``)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    current = os.umask(0o022)
    os.umask(current)
    return current


def new_file_mode() -> int:
    """The mode ``open(path, "w")`` would give a new file: 0666 less the umask."""
    return 0o666 & ~_umask()


def temporary_beside(target: Path) -> tuple[int, str]:
    """A new, empty temporary file in ``target``'s folder, with the mode the umask gives."""
    descriptor, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.fchmod(descriptor, new_file_mode())
    return descriptor, temporary


def open_regular(path: str | os.PathLike[str]) -> BinaryIO:
    """A regular file opened for reading; ``FormatError`` naming it when it is not one or cannot be opened."""
    name = str(path)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer before it is refused.
        descriptor = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as error:
        raise FormatError(name, f"cannot read: {error.strerror or error}") from None
    mode = os.fstat(descriptor).st_mode
    if not stat.S_ISREG(mode):
        os.close(descriptor)
        what = "a folder" if stat.S_ISDIR(mode) else "a device, pipe or socket"
        raise FormatError(name, f"is {what}, not a regular file")
    return os.fdopen(descriptor, "rb")


def read_regular(path: str | os.PathLike[str]) -> bytes:
    """The bytes of a regular file; ``FormatError`` naming it when it is not one or cannot be read."""
    with open_regular(path) as handle:
        try:
            return handle.read()
        except OSError as error:
            raise FormatError(str(path), f"cannot read: {error.strerror or error}") from None


def read_text(path: str | os.PathLike[str], kind: str) -> str:
    """A regular file's UTF-8 text; ``FormatError`` saying it is not a ``kind`` file when not text."""
    try:
        return read_regular(path).decode("utf-8")
    except UnicodeDecodeError:
        raise FormatError(str(path), f"not {kind} file (not UTF-8 text)") from None


def write_atomically(path: str | os.PathLike[str], write: Callable[[BinaryIO], object], force: bool) -> None:
    """Have ``write`` fill a temporary file beside ``path``, then put it in place of ``path``.

    ``FormatError`` when ``path`` exists and not ``force``, or when its folder does not exist."""
    target = Path(path)
    if target.exists() and not force:
        raise FormatError(str(target), "exists already (use --force to overwrite)")
    if not target.parent.is_dir():
        raise FormatError(str(target), f"cannot write: no folder {target.parent}")
    descriptor, temporary = temporary_beside(target)
    try:
        with os.fdopen(descriptor, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temporary, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


def write_text_atomically(path: str | os.PathLike[str], text: str, force: bool) -> None:
    """``write_atomically`` for UTF-8 text."""
    write_atomically(path, lambda handle: handle.write(text.encode("utf-8")), force)
