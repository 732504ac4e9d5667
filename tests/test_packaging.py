"""The wheel and the sdist: capd is the only top-level package, with drivers, simulators and skeleton
files inside; the sdist has the checkout's layout and builds the same wheel, which works installed
outside the checkout; the folders are importable by no other name."""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import tarfile
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # every test here builds (or installs) a wheel


def build_wheel(source: Path, out: Path) -> Path:
    command = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out)]
    subprocess.run([*command, str(source)], check=True, timeout=300)
    (built,) = out.glob("capd-*.whl")
    return built


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> zipfile.ZipFile:
    return zipfile.ZipFile(build_wheel(ROOT, tmp_path_factory.mktemp("wheel")))


@pytest.fixture(scope="module")
def sdist(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The sdist, unpacked."""
    out = tmp_path_factory.mktemp("sdist")
    subprocess.run(
        [sys.executable, "-m", "hatchling", "build", "-t", "sdist", "-d", str(out)],
        cwd=ROOT,
        check=True,
        timeout=300,
        capture_output=True,
    )
    (archive,) = out.glob("capd-*.tar.gz")
    with tarfile.open(archive) as tar:
        tar.extractall(out, filter="data")
    return out / archive.name.removesuffix(".tar.gz")


def wheel_files(wheel: zipfile.ZipFile) -> set[str]:
    return {n for n in wheel.namelist() if ".dist-info/" not in n}


def test_capd_is_the_only_top_level_name(wheel: zipfile.ZipFile) -> None:
    top_level = {name.split("/")[0] for name in wheel.namelist() if not name.split("/")[0].endswith(".dist-info")}
    assert top_level == {"capd"}


def test_drivers_simulators_and_skeletons_install_under_capd(wheel: zipfile.ZipFile) -> None:
    names = set(wheel.namelist())
    assert "capd/drivers/fastrak/protocol.py" in names
    assert "capd/simulators/fastrak.py" in names
    assert "capd/default.toml" in names
    shipped_sdf = {p.name for p in (ROOT / "sdf").glob("*.toml")}
    assert {
        n.removeprefix("capd/sdf/") for n in names if n.startswith("capd/sdf/") and n.endswith(".toml")
    } == shipped_sdf


def test_the_console_script_is_capd(wheel: zipfile.ZipFile) -> None:
    entry_points = next(n for n in wheel.namelist() if n.endswith("entry_points.txt"))
    assert "capd = capd.cli:main" in wheel.read(entry_points).decode()


def test_the_sdist_has_the_checkouts_layout_without_the_symlinks(sdist: Path) -> None:
    for folder in ("drivers", "simulators", "sdf"):
        assert (sdist / folder).is_dir() and not (sdist / folder).is_symlink()
        assert not (sdist / "capd" / folder).exists()
    assert (sdist / "drivers" / "fastrak" / "protocol.py").is_file()
    assert not list(sdist.rglob("__pycache__"))


def test_the_sdist_builds_the_same_wheel(sdist: Path, wheel: zipfile.ZipFile, tmp_path: Path) -> None:
    from_sdist = zipfile.ZipFile(build_wheel(sdist, tmp_path))
    assert wheel_files(from_sdist) == wheel_files(wheel)
    assert from_sdist.read("capd/drivers/wire.py") == (ROOT / "drivers" / "wire.py").read_bytes()


def test_an_installed_wheel_calibrates_a_simulated_studio_outside_the_checkout(
    wheel: zipfile.ZipFile, tmp_path: Path
) -> None:
    """Installed alone (the dependencies from this environment, but not its editable capd), run
    from a folder that is not the checkout, so nothing can reach the checkout or ../shared."""
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), wheel.filename or ""],
        check=True,
        timeout=300,
    )
    dependencies = sysconfig.get_paths()["purelib"]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), dependencies])}
    # -S: no site processing, so the checkout's editable install (a .pth file) is not on the path
    command = [sys.executable, "-S", "-m", "capd"]
    where = subprocess.run([*command, "--version"], cwd=tmp_path, env=env, capture_output=True, text=True, check=True)
    assert where.stdout.startswith("capd ")
    located = subprocess.run(
        [sys.executable, "-S", "-c", "import capd.simulators.trackir as t; print(t.__file__)"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    assert Path(located.stdout.strip()).is_relative_to(target)
    result = subprocess.run(
        [*command, "calibrate", "--simulate", "trackir", "-o", "x.toml", "--frames", "120"],
        check=False,
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    assert "6 cameras" in result.stdout
    assert (tmp_path / "x.toml").read_text().count("[[camera]]") == 6


@pytest.mark.parametrize("name", ["drivers", "drivers.fastrak.protocol", "simulators", "simulators.fastrak"])
def test_the_folders_cannot_be_imported_by_their_own_name(name: str) -> None:
    """From the checkout's root ``drivers`` is importable as a folder; it must not become a second
    copy of capd.drivers (with registries of its own)."""
    command = [sys.executable, "-c", f"import {name}"]
    result = subprocess.run(command, check=False, cwd=ROOT, capture_output=True, text=True)
    folder = name.partition(".")[0]
    assert result.returncode != 0
    assert f"import capd.{folder}, not {folder}" in result.stderr


def checkout_path(wheel_name: str) -> Path:
    """Where a wheel's file lives in the checkout (capd/drivers/x is drivers/x)."""
    parts = Path(wheel_name).parts
    if parts[1] in ("drivers", "simulators", "sdf"):
        return ROOT.joinpath(*parts[1:])
    return ROOT.joinpath(*parts)


def test_ruff_lints_and_formats_every_shipped_module(wheel: zipfile.ZipFile) -> None:
    shipped = {checkout_path(n) for n in wheel_files(wheel) if n.endswith(".py")}
    listed = subprocess.run(
        [sys.executable, "-m", "ruff", "check", "--show-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    assert shipped - {Path(p) for p in listed} == set()


def test_mypy_checks_every_shipped_module(wheel: zipfile.ZipFile, monkeypatch: pytest.MonkeyPatch) -> None:
    from mypy.config_parser import parse_config_file  # noqa: PLC0415 - a dev tool, only here
    from mypy.find_sources import create_source_list  # noqa: PLC0415
    from mypy.options import Options  # noqa: PLC0415

    options = Options()
    monkeypatch.chdir(ROOT)  # the config's paths are the checkout's
    parse_config_file(options, lambda: None, str(ROOT / "pyproject.toml"), None, None)
    assert options.files is not None
    checked = {s.module for s in create_source_list(options.files, options)}
    shipped = {
        n.removesuffix(".py").removesuffix("/__init__").replace("/", ".")
        for n in wheel_files(wheel)
        if n.endswith(".py")
    }
    assert shipped - checked == set()
