"""Set-up and entry point for a checkout: creates .venv when missing, then runs capd or the tests.

    python3 dev.py run [capd run options]   the main job (embedded default: a simulated FASTRAK to OSC)
    python3 dev.py test [pytest options]    lint, type-check and the whole test suite
    python3 dev.py capd ARGS...             any capd command inside the checkout's environment
"""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
PYTHON = VENV / "bin" / "python"
STAMP = VENV / ".capd-installed"


def ensure_environment() -> None:
    """Create the virtual environment and install capd with its dev tools, once per pyproject."""
    if sys.version_info < (3, 11):  # noqa: UP036 - dev.py itself may be run by an older python3
        sys.exit("capd needs Python 3.11 or newer")
    if not PYTHON.exists():
        print("creating .venv ...", file=sys.stderr)
        venv.EnvBuilder(with_pip=True).create(VENV)
    pyproject = (ROOT / "pyproject.toml").read_bytes()
    if STAMP.exists() and STAMP.read_bytes() == pyproject:
        return
    print("installing capd and its tools into .venv ...", file=sys.stderr)
    subprocess.run([str(PYTHON), "-m", "pip", "install", "-q", "--upgrade", "pip"], check=True)
    subprocess.run([str(PYTHON), "-m", "pip", "install", "-q", "-e", f"{ROOT}[dev]"], check=True)
    STAMP.write_bytes(pyproject)


def run_tests(extra: list[str]) -> int:
    steps = [
        [str(PYTHON), "-m", "ruff", "check"],  # the whole checkout: drivers/ and simulators/ too
        [str(PYTHON), "-m", "mypy"],
        [str(PYTHON), "-m", "pytest", *extra],
    ]
    for step in steps:
        print("$", " ".join(Path(step[0]).name if i == 0 else a for i, a in enumerate(step)), flush=True)
        status = subprocess.run(step, cwd=ROOT, check=False).returncode
        if status != 0:
            return status
    return 0


def main() -> int:
    if len(sys.argv) < 2 or sys.argv[1] not in {"run", "test", "capd"}:
        print(__doc__, file=sys.stderr)
        return 2
    ensure_environment()
    command, extra = sys.argv[1], sys.argv[2:]
    if command == "test":
        return run_tests(extra)
    capd_args = ["run", *extra] if command == "run" else extra
    os.execv(str(PYTHON), [str(PYTHON), "-m", "capd", *capd_args])


if __name__ == "__main__":
    sys.exit(main())
