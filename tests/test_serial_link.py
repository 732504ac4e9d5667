"""The serial link on real pseudo-terminals: opened exclusively, and a vanished port not followed
onto another program's terminal."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from capd.drivers.links.serial import SerialLink
from capd.drivers.wire import SerialSettings
from capd.errors import LinkClosed, LinkError

pytestmark = pytest.mark.pty


@pytest.fixture
def pty() -> Iterator[tuple[int, str]]:
    """A pseudo-terminal: its master's descriptor and its slave's path (the test's slave closed)."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    os.close(slave)
    yield master, path
    with contextlib.suppress(OSError):  # the test may have closed it (the port vanished)
        os.close(master)


def sees_the_hang_up(link: SerialLink) -> bool:
    """Read until the link reports its other end gone (a bounded number of short reads)."""
    for _ in range(20):
        try:
            link.read(0.05)
        except LinkClosed:
            return True
    return False


def test_a_port_is_opened_exclusively_and_a_second_open_is_refused_by_name(pty: tuple[int, str]) -> None:
    _, path = pty
    first = SerialLink(path, SerialSettings())
    second = SerialLink(path, SerialSettings())
    first.open()
    try:
        with pytest.raises(LinkError, match=f"{path} is in use by another program"):
            second.open()
    finally:
        first.close()
    second.open()  # free again once the first let go
    second.close()


def test_a_vanished_pty_is_not_followed_onto_another_programs_pty(pty: tuple[int, str]) -> None:
    master, path = pty
    link = SerialLink(path, SerialSettings())
    link.open()
    os.write(master, b"hello")
    assert link.read(1.0) == b"hello"
    os.close(master)  # the unit's end goes away: the node vanishes
    assert sees_the_hang_up(link)
    link.close()
    others: list[tuple[int, int]] = []
    try:
        for _ in range(50):  # the kernel hands the freed number to the next program that asks
            others.append(os.openpty())
            if os.ttyname(others[-1][1]) == path:
                break
        else:
            pytest.skip(f"{path} was not handed out again (another program took it)")
        with pytest.raises(LinkError, match=f"{path} vanished and is not reopened"):
            link.open()
        os.set_blocking(others[-1][0], False)
        with pytest.raises(BlockingIOError):
            os.read(others[-1][0], 100)  # nothing was written to the other program's terminal
    finally:
        for other_master, other_slave in others:
            os.close(other_master)
            os.close(other_slave)


def test_a_stable_name_is_followed_to_the_device_it_names_now(tmp_path: Path) -> None:
    first_master, first_slave = os.openpty()
    stable = tmp_path / "unit0"
    stable.symlink_to(os.ttyname(first_slave))
    link = SerialLink(str(stable), SerialSettings())
    link.open()
    os.close(first_master)
    os.close(first_slave)
    assert sees_the_hang_up(link)
    link.close()
    master, slave = os.openpty()
    try:
        stable.unlink()
        stable.symlink_to(os.ttyname(slave))
        link.open()
        os.write(master, b"back")
        assert link.read(1.0) == b"back"
        link.close()
    finally:
        os.close(master)
        os.close(slave)
