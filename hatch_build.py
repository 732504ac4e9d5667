"""Hatch build hook: builds the monitor's page (capd/web/dist) from npm packages before a wheel or an sdist is made.

In a checkout, a wheel, an editable install or an sdist runs ``npm ci`` (when ``node_modules`` is
missing) and ``node capd/web/build.mjs`` whenever the page is missing or older than its sources,
so the built page ships in the wheel and the sdist (``artifacts`` in pyproject.toml) and is there
in a fresh clone after ``python3 dev.py``. An sdist holds the built page, so a wheel built from it
needs no Node.js. Without npm the build goes on with a warning and the daemon answers ``/`` with
how to build the page.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

from hatchling.builders.hooks.plugin.interface import BuildHookInterface


def _newest(paths: list[Path]) -> float:
    return max((p.stat().st_mtime for p in paths if p.is_file()), default=0.0)


class MonitorPageHook(BuildHookInterface):  # type: ignore[type-arg]
    PLUGIN_NAME = "custom"

    def initialize(self, version: str, build_data: dict[str, Any]) -> None:
        root = Path(self.root)
        web = root / "capd" / "web"
        built = sorted((web / "dist").glob("*"))
        sources = [*(web / "src").glob("*"), web / "build.mjs", root / "package-lock.json"]
        if (
            built
            and (web / "dist" / "index.html").is_file()
            and min(p.stat().st_mtime for p in built) >= _newest(sources)
        ):
            return
        if not (root / "package.json").is_file():
            return
        npm, node = shutil.which("npm"), shutil.which("node")
        if npm is None or node is None:
            print("capd: npm is not on the PATH: the monitor page (capd/web/dist) is not built", file=sys.stderr)
            return
        if not (root / "node_modules").is_dir():
            subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=root, check=True)
        subprocess.run([node, str(web / "build.mjs")], cwd=root, check=True)
