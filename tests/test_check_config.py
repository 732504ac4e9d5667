"""``capd check`` finds every problem of a file in one pass, one line per key, naming the file."""

from __future__ import annotations

from pathlib import Path

import pytest

from capd.cli import main

# Ten mistakes, each of another kind; the comment names the key that must be reported.
MISTAKES = """
[rig]
name = "studio"
stale_s = 0                                        # rig.stale_s: a range
sdf = "no-such-skeleton"                           # rig.sdf: an SDF by a name that is not shipped

[[device]]
name = "torso"
driver = "fastrak"
link = "serail:///dev/ttyUSB0"                     # device[0].link: a scheme typo
stations = [1, 9]                                  # device[0].stations: a FASTRAK has 4 receivers

[[device]]
name = "hands"
driver = "liberty"
link = "serial:///dev/ttyUSB1?baud=11520O"         # device[1].link.baud: a number with a letter O

[[device]]
name = "feet"
driver = "isotrak"
link = "serial:///dev/ttyUSB2?parityy=N"           # device[2].link.parityy: a query key typo

[[stage]]
kind = "fill"                                      # stage[0].kind: marker filling on a magnetic rig

[[output]]
kind = "osc"
destinations = ["127.0.0.1:70000"]                 # output[0].destinations[0]: a port out of range
payload = 10                                       # output[0].payload: smaller than one message

[status]
interval_s = 0                                     # status.interval_s: would spin a core
"""

FIXES = {
    "stale_s = 0": "stale_s = 0.1",
    "serail://": "serial://",
    "stations = [1, 9]": "stations = [1, 4]",
    "baud=11520O": "baud=115200",
    "parityy=N": "parity=N",
    'kind = "fill"                                      # stage[0].kind': 'kind = "smooth"  # stage[0].kind',
    "no-such-skeleton": "cmu-41",
    "127.0.0.1:70000": "127.0.0.1:9000",
    "payload = 10 ": "payload = 1472 ",
    "interval_s = 0 ": "interval_s = 10.0 ",
}


def _keys(text: str) -> list[str]:
    return [line.split("# ", 1)[1].split(":", 1)[0] for line in text.splitlines() if "# " in line]


def test_ten_different_mistakes_are_all_listed_at_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "studio.toml"
    path.write_text(MISTAKES)
    assert main(["check", str(path)]) == 2
    lines = capsys.readouterr().err.splitlines()
    expected = _keys(MISTAKES)
    assert len(expected) == 10
    assert all(line.startswith(f"capd: {path}: ") for line in lines), lines
    reported = [line.removeprefix(f"capd: {path}: ").split(":", 1)[0] for line in lines]
    assert sorted(reported) == sorted(expected), lines


def test_a_file_fixed_where_check_said_is_then_ok(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    fixed = MISTAKES
    for wrong, right in FIXES.items():
        assert wrong in fixed, wrong
        fixed = fixed.replace(wrong, right)
    path = tmp_path / "studio.toml"
    path.write_text(fixed)
    status = main(["check", str(path)])
    captured = capsys.readouterr()
    assert status == 0, captured.err  # no second round of problems hidden behind the first
    assert f"{path}: ok" in captured.out


@pytest.mark.parametrize(
    ("line", "key"),
    [
        ("[status]\nrefresh_s = -1", "status.refresh_s"),
        ("[status]\ninterval_s = inf", "status.interval_s"),
        ("[status]\ninterval_s = nan", "status.interval_s"),
        ('[http]\nlisten = "127.0.0.1:99999"', "http.listen"),
        ('[[device]]\nname = "a"\ndriver = "fastrak"\nlink = "sim://fastrakk"', "device[0].link"),
        ('[[device]]\nname = "a"\ndriver = "fastrak"\nlink = "serial://"', "device[0].link"),
        ('[[device]]\nname = "a"\ndriver = "fastrak"\nlink = "usb://zz:1"', "device[0].link"),
    ],
)
def test_each_range_and_link_is_checked(
    line: str, key: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "one.toml"
    path.write_text(line + "\n")
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"capd: {path}: {key}" in err, err
