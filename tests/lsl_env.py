"""liblsl kept on loopback for the LSL tests: one lsl_api.cfg per test process, named by LSLAPICFG.

Import this before anything touches liblsl (it loads its configuration once per process). Streams
resolve only on this machine (``ResolveScope = machine``: queries go to 127.0.0.1 alone, TTL 0),
over IPv4 on the loopback interface, and in a session of this process's own (``SessionID``), so
other test runs on the same machine neither see these streams nor show theirs.
"""

from __future__ import annotations

import os
import tempfile
import uuid
from pathlib import Path

SESSION_ID = f"capd-test-{os.getpid()}-{uuid.uuid4().hex[:8]}"
CONFIG = f"""\
[ports]
IPv6 = disable

[multicast]
ResolveScope = machine
ListenAddress = 127.0.0.1
Interfaces = {{127.0.0.1}}

[lab]
SessionID = {SESSION_ID}
KnownPeers = {{}}

[log]
level = -3
"""


def _install() -> Path:
    existing = os.environ.get("LSLAPICFG")
    if existing and Path(existing).is_file() and "capd-test-" in Path(existing).read_text(encoding="utf-8"):
        return Path(existing)  # a daemon started by a test: keep its parent's session
    path = Path(tempfile.gettempdir()) / f"capd-lsl-{SESSION_ID}.cfg"
    path.write_text(CONFIG, encoding="utf-8")
    os.environ["LSLAPICFG"] = str(path)
    return path


CONFIG_PATH = _install()


def unique(prefix: str) -> str:
    """A stream name or source_id no other test (or test run) uses."""
    return f"{prefix}-{uuid.uuid4().hex[:10]}"
