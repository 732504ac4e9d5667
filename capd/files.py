"""Writing a user's file safely: a temporary file beside the target, synced, then renamed; no formats.

A reader of the target sees the old file or the whole new one, never half of one; a failed write
leaves the target as it was and no temporary file behind; and an existing file is replaced only
when the caller was told to (``--force``).
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO

from capd.errors import FormatError


def write_atomically(path: str | os.PathLike[str], write: Callable[[BinaryIO], object], force: bool) -> None:
    """Have ``write`` fill a temporary file beside ``path``, then put it in place of ``path``.

    ``FormatError`` when ``path`` exists and not ``force``."""
    target = Path(path)
    if target.exists() and not force:
        raise FormatError(str(target), "exists already (use --force to overwrite)")
    descriptor, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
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
