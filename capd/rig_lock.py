"""One running daemon per rig name on a host: a lock file per name; no daemon logic.

Two daemons streaming under one rig name would interleave their frames into one OSC stream
under the same addresses (sequence numbers alternating), which no receiver can untangle. So
``capd run`` takes ``capd-rig-NAME.lock`` in ``$XDG_RUNTIME_DIR`` (or a private folder under
the temporary directory) with ``flock`` for as long as it runs; the kernel drops the lock when
the process ends, however it ends, so a crash leaves nothing stale behind.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import IO

from capd.errors import ConfigError, Problem


def lock_folder() -> Path:
    """``$XDG_RUNTIME_DIR`` (per user, cleared at logout), or ``capd-UID`` in the temporary folder."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    folder = Path(runtime) if runtime else Path(tempfile.gettempdir()) / f"capd-{os.getuid()}"
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    return folder


class RigLock:
    """Held while one daemon runs rig ``name``; ``ConfigError`` (exit 2) when another holds it."""

    def __init__(self, name: str, source: str) -> None:
        self.path = lock_folder() / f"capd-rig-{name}.lock"
        self._file: IO[str] | None = open(self.path, "a+", encoding="utf-8")  # noqa: SIM115 - held open while running
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._file.seek(0)
            holder = self._file.read().strip() or "another process"
            self._file.close()
            self._file = None
            what = f"rig {name!r} is already running on this host (pid {holder}): stop it, or name this rig otherwise"
            raise ConfigError(source, [Problem("rig.name", what)]) from None
        self._file.seek(0)
        self._file.truncate()
        self._file.write(str(os.getpid()))
        self._file.flush()

    def release(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
