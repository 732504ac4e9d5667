"""The README's takes sequence runs as written: a take is found by name or path in every command.

The commands are read from README.md itself (its "Takes, replay and conversion" block), with the
takes folder in a temporary ``XDG_DATA_HOME``, a config whose control ports are ephemeral and
whose OSC goes to a local receiver, a one-second recording instead of thirty, and ``--loop``
dropped so the replay ends by itself.
"""

from __future__ import annotations

import shlex
import signal
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd.cli import main
from capd.config import default_config_text
from tests.conftest import ROOT
from tests.osc_receiver import OscReceiver


def _readme_commands() -> dict[str, list[str]]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    block = text.split("Takes, replay and conversion:", 1)[1].split("```sh", 1)[1].split("```", 1)[0]
    commands: dict[str, list[str]] = {}
    for line in block.splitlines():
        words = shlex.split(line.split("#", 1)[0])
        if words and words[0] == "capd":
            commands.setdefault(words[1], words[1:])
    return commands


@pytest.fixture
def restore_signals() -> Iterator[None]:
    handlers = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    yield
    for number, handler in handlers.items():
        signal.signal(number, handler)


def test_record_then_replay_convert_and_look_after_a_take_by_its_name(
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    restore_signals: None,
) -> None:
    commands = _readme_commands()
    assert commands["record"] == ["record", "--name", "scene12", "--duration", "30"]
    assert commands["replay"][:2] == ["replay", "scene12.take"]
    assert commands["convert"] == ["convert", "scene12.take", "scene12.c3d"]
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "data"))
    monkeypatch.chdir(tmp_path)
    receiver = OscReceiver()
    try:
        config = tmp_path / "rig.toml"
        config.write_text(
            default_config_text().split("[[output]]", 1)[0]
            + f'[[output]]\nkind = "osc"\ndestinations = ["127.0.0.1:{receiver.port}"]\n'
            '[control]\nlisten = "127.0.0.1:0"\n[http]\nlisten = "127.0.0.1:0"\n[discovery]\nenabled = false\n'
        )
        record = [*commands["record"][:-1], "1", "-c", str(config)]
        assert main(record) == 0
        assert "scene12.take" in capsys.readouterr().out
        replay = [word for word in commands["replay"] if word != "--loop"] + ["-c", str(config)]
        assert main(replay) == 0, capsys.readouterr().err
        assert "replayed" in capsys.readouterr().out
        receiver.wait_for("/capd/default/frame", 10, 10)
    finally:
        receiver.close()
    assert main(commands["convert"]) == 0, capsys.readouterr().err
    assert (tmp_path / "scene12.c3d").stat().st_size > 0
    takes = tmp_path / "data" / "capd" / "takes"
    for action in ("info", "verify"):
        for name in ("scene12", "scene12.take", str(takes / "scene12.take")):
            assert main(["takes", action, name]) == 0, capsys.readouterr().err
    assert main(["takes", "list"]) == 0
    assert "scene12.take" in capsys.readouterr().out
    part = takes / "scene13.take.part"
    part.write_bytes((takes / "scene12.take").read_bytes()[:-200])  # a take whose recorder died
    assert main(["takes", "recover", "scene13.take.part"]) == 0, capsys.readouterr().err
    assert (takes / "scene13.take").exists() and not part.exists()


def test_a_missing_take_name_is_one_clear_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    for argv in (["takes", "info", "nope"], ["convert", "nope.take", "x.c3d"], ["convert", "nope", "x.c3d"]):
        assert main(argv) == 2
        assert capsys.readouterr().err.strip().startswith("capd: nope")
    assert not (tmp_path / "x.c3d").exists()
