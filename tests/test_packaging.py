"""The wheel: capd is its only top-level package, with drivers, simulators and skeleton files inside."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(out), str(ROOT)], check=True, timeout=300)
    (built,) = out.glob("capd-*.whl")
    return zipfile.ZipFile(built)


def test_capd_is_the_only_top_level_name(wheel: zipfile.ZipFile) -> None:
    top_level = {name.split("/")[0] for name in wheel.namelist() if not name.split("/")[0].endswith(".dist-info")}
    assert top_level == {"capd"}


def test_drivers_simulators_and_skeletons_install_under_capd(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    assert "capd/drivers/fastrak/protocol.py" in names
    assert "capd/simulators/fastrak.py" in names
    assert "capd/default.toml" in names
    shipped_sdf = {p.name for p in (ROOT / "sdf").glob("*.toml")}
    assert {n.removeprefix("capd/sdf/") for n in names if n.startswith("capd/sdf/") and n.endswith(".toml")} \
        == shipped_sdf


def test_the_console_script_is_capd(wheel: zipfile.ZipFile) -> None:
    entry_points = next(n for n in wheel.namelist() if n.endswith("entry_points.txt"))
    assert "capd = capd.cli:main" in wheel.read(entry_points).decode()
