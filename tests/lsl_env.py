"""liblsl kept on loopback for the LSL tests: one lsl_api.cfg per test process, named by LSLAPICFG.

Import this before anything uses liblsl (it reads its configuration once per process, at its
first call). The file is ``capd.drivers.lsl.link.loopback_api_config``: streams resolve only on
this machine, over loopback, and in a session of this process's own, so other test runs on the
same machine neither see these streams nor show theirs. Daemons a test starts inherit it.
"""

from __future__ import annotations

import atexit
import os
import tempfile
import uuid
from pathlib import Path

from capd.drivers.lsl.link import loopback_api_config

SESSION_PREFIX = "capd-test-"


def _install() -> Path:
    session = f"{SESSION_PREFIX}{os.getpid()}-{uuid.uuid4().hex[:8]}"
    path = Path(tempfile.gettempdir()) / f"capd-lsl-{session}.cfg"
    path.write_text(loopback_api_config(session), encoding="utf-8")
    atexit.register(path.unlink, missing_ok=True)
    os.environ["LSLAPICFG"] = str(path)
    return path


CONFIG_PATH = _install()


def unique(prefix: str) -> str:
    """A stream name or source_id no other test (or test run) uses."""
    return f"{prefix}-{uuid.uuid4().hex[:10]}"
