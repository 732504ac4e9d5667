"""Hatch build hook: builds the monitor's page (capd/web/dist) from npm packages before a wheel is made.

A wheel or an editable install of a checkout runs ``npm ci`` (when ``node_modules`` is missing)
and ``node capd/web/build.mjs``, so the built page ships in the wheel (``artifacts`` in
pyproject.toml) and is there in a fresh clone after ``python3 dev.py``. Without npm the
install goes on with a warning and the daemon answers ``/`` with how to build the page.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from hatchling.builders.hooks.plugin.interface import BuildHookInterface


class MonitorPageHook(BuildHookInterface):  # type: ignore[type-arg]
    PLUGIN_NAME = "custom"

    def initialize(self, version: str, build_data: dict[str, Any]) -> None:
        if self.target_name != "wheel":
            return
        root = Path(self.root)
        if not (root / "package.json").is_file():  # a wheel built from an sdist that already holds the page
            return
        npm, node = shutil.which("npm"), shutil.which("node")
        if npm is None or node is None:
            print("capd: npm is not on the PATH: the monitor page (capd/web/dist) is not built", file=sys.stderr)
            return
        if not (root / "node_modules").is_dir():
            subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=root, check=True)
        subprocess.run([node, str(root / "capd" / "web" / "build.mjs")], cwd=root, check=True)
