"""A loopback OSC receiver for tests: collects datagrams decoded by python-osc, with waits."""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pythonosc.osc_message import OscMessage
from pythonosc.osc_packet import OscPacket


@dataclass
class Received:
    """What a receiver got: decoded messages with the bundle timetag they came in."""

    messages: list[tuple[str, list[Any]]] = field(default_factory=list)
    datagrams: int = 0
    largest: int = 0


# A loaded host holds a test's process up for a second or more: with this buffer the kernel keeps
# a rig's datagrams meanwhile (some 3-6 a frame at 240 Hz) instead of dropping the newest.
HELD_UP_BUFFER_BYTES = 8 << 20


class OscReceiver:
    """A UDP socket on 127.0.0.1 (an ephemeral port unless given; a receive buffer of
    ``buffer_bytes`` when given, capped by the kernel's ``net.core.rmem_max``); ``wait_for``
    blocks on data."""

    def __init__(self, port: int = 0, buffer_bytes: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if buffer_bytes is not None:  # datagrams the kernel keeps while this process is held up
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, buffer_bytes)
        self.sock.bind(("127.0.0.1", port))
        self.port = self.sock.getsockname()[1]
        self.received = Received()
        self._changed = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-osc-receiver")
        self._thread.start()

    def _run(self) -> None:
        self.sock.settimeout(0.05)
        while not self._stop.is_set():
            try:
                data = self.sock.recv(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            packet = OscPacket(data)
            with self._changed:
                self.received.datagrams += 1
                self.received.largest = max(self.received.largest, len(data))
                for timed in packet.messages:
                    message: OscMessage = timed.message
                    self.received.messages.append((message.address, list(message.params)))
                self._changed.notify_all()

    def count(self, address: str) -> int:
        with self._changed:
            return sum(1 for a, _ in self.received.messages if a == address)

    def wait_for(
        self,
        address: str,
        count: int,
        timeout_s: float = 15.0,
        accept: Callable[[list[Any]], bool] = lambda args: True,
    ) -> list[list[Any]]:
        """Block until ``count`` messages at ``address`` (that ``accept`` takes) arrived; return their arguments."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while True:
                found = [args for a, args in self.received.messages if a == address and accept(args)]
                if len(found) >= count:
                    return found
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    seen = sorted({a for a, _ in self.received.messages})
                    raise AssertionError(f"{len(found)}/{count} messages at {address} in {timeout_s} s; saw {seen}")
                self._changed.wait(remaining)

    def wait_until(self, condition: Callable[[list[tuple[str, list[Any]]]], bool], timeout_s: float) -> None:
        """Block until ``condition`` holds on the messages received so far (called with the lock
        held, on each arrival: keep it incremental); AssertionError after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while not condition(self.received.messages):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise AssertionError(f"not met in {timeout_s} s ({len(self.received.messages)} messages)")
                self._changed.wait(remaining)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.sock.close()
