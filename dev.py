"""Set-up and entry point for a checkout: creates .venv when missing, then runs capd or the tests.

    python3 dev.py run [capd run options]   the main job (embedded default: a simulated FASTRAK to OSC)
    python3 dev.py test [pytest options]    lint, format check, type-check and the whole test suite
    python3 dev.py capd ARGS...             any capd command inside the checkout's environment
    python3 dev.py lock                     pin requirements/run.txt and dev.txt to what resolves now

``run`` and ``capd`` install only what capd needs to run; ``test`` adds the dev tools (the
``dev`` dependency group). Both install under the constraints in ``requirements/``, the versions
CI tested, so a fresh machine gets what CI had.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
PYTHON = VENV / "bin" / "python"
REQUIREMENTS = ROOT / "requirements"
CONSTRAINTS = {"run": REQUIREMENTS / "run.txt", "test": REQUIREMENTS / "dev.txt"}
PIP = [str(PYTHON), "-m", "pip"]


def _fingerprint(kind: str) -> str:
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes())
    digest.update(CONSTRAINTS[kind].read_bytes() if CONSTRAINTS[kind].exists() else b"")
    return digest.hexdigest()


def _install_arguments(kind: str) -> list[str]:
    """What pip installs for ``kind``: capd (editable), and for ``test`` the dev group."""
    arguments = ["-e", str(ROOT)]
    if kind == "test":
        arguments += ["--group", f"{ROOT / 'pyproject.toml'}:dev"]
    return arguments


def ensure_environment(kind: str) -> None:
    """Create the virtual environment and install what ``kind`` (run or test) needs, once per
    pyproject and constraints file."""
    if sys.version_info < (3, 11):  # noqa: UP036 - dev.py itself may be run by an older python3
        sys.exit("capd needs Python 3.11 or newer")
    if not PYTHON.exists():
        print("creating .venv ...", file=sys.stderr)
        venv.EnvBuilder(with_pip=True).create(VENV)
    kinds = ("run", "test") if kind == "test" else ("run",)
    stamps = {k: VENV / f".capd-installed-{k}" for k in kinds}
    if all(stamps[k].exists() and stamps[k].read_text() == _fingerprint(k) for k in kinds):
        return
    what = "capd and its dev tools" if kind == "test" else "capd (what running needs)"
    print(f"installing {what} into .venv ...", file=sys.stderr)
    subprocess.run([*PIP, "install", "-q", "--upgrade", "pip"], check=True)  # --group needs pip 25.1
    constraints = ["-c", str(CONSTRAINTS[kind])] if CONSTRAINTS[kind].exists() else []
    subprocess.run([*PIP, "install", "-q", *constraints, *_install_arguments(kind)], check=True)
    for k in kinds:
        stamps[k].write_text(_fingerprint(k))


def lock() -> int:
    """Resolve each kind's install afresh and write its pins as a pip constraints file."""
    REQUIREMENTS.mkdir(exist_ok=True)
    for kind, path in CONSTRAINTS.items():
        with tempfile.TemporaryDirectory() as folder:
            report = Path(folder) / "report.json"
            subprocess.run([*PIP, "install", "-q", "--dry-run", "--ignore-installed", "--report", str(report),
                            *_install_arguments(kind)], check=True)  # fmt: skip
            resolved = json.loads(report.read_text())["install"]
        pins = sorted(
            f"{item['metadata']['name'].lower()}=={item['metadata']['version']}"
            for item in resolved
            if item["metadata"]["name"].lower() != "capd"
        )
        header = f"# {kind}: pins for `python3 dev.py {kind}`, written by `python3 dev.py lock`; pip constraints.\n"
        path.write_text(header + "\n".join(pins) + "\n")
        print(f"{path.relative_to(ROOT)}: {len(pins)} pins")
    return 0


def run_tests(extra: list[str]) -> int:
    steps = [
        [str(PYTHON), "-m", "ruff", "check"],  # the whole checkout: drivers/ and simulators/ too
        [str(PYTHON), "-m", "ruff", "format", "--check"],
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
    if len(sys.argv) < 2 or sys.argv[1] not in {"run", "test", "capd", "lock"}:
        print(__doc__, file=sys.stderr)
        return 2
    command, extra = sys.argv[1], sys.argv[2:]
    ensure_environment("test" if command in ("test", "lock") else "run")
    if command == "lock":
        return lock()
    if command == "test":
        return run_tests(extra)
    capd_args = ["run", *extra] if command == "run" else extra
    os.execv(str(PYTHON), [str(PYTHON), "-m", "capd", *capd_args])


if __name__ == "__main__":
    sys.exit(main())
