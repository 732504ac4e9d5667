"""The OSC control port on a running rig: takes started and stopped, status answered to the sender,
a token on a non-local binding, malformed packets counted, a bounded fuzz while the rig streams."""

from __future__ import annotations

import contextlib
import http.client
import random
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any, TypeVar

import pytest
from pythonosc.osc_packet import OscPacket

from capd import osc
from capd.clock import MonotonicClock
from capd.config import Config, build_config, default_config_text, parse_toml
from capd.control.http import HttpApi
from capd.control.osc import OscControl
from capd.control.services import serving
from capd.errors import ConfigError
from capd.pipeline import Pipeline
from capd.takes.reader import TakeReader
from tests.osc_receiver import OscReceiver

TOKEN = "studio-token-1234"
T = TypeVar("T")


def rig_config(
    tmp_path: Path, stream_port: int, control: dict[str, Any] | None = None, http: dict[str, Any] | None = None
) -> Config:
    """The default simulated rig, streaming to ``stream_port``, with control ports on free ports."""
    data = parse_toml(default_config_text(), "(embedded default)")
    data["output"] = [{"kind": "osc", "destinations": [f"127.0.0.1:{stream_port}"]}]
    data["control"] = {"listen": "127.0.0.1:0", "takes_folder": str(tmp_path), **(control or {})}
    data["http"] = {"listen": "127.0.0.1:0", **(http or {})}
    data["discovery"] = {"enabled": False}
    return build_config(data, "(test rig)")


def service_of(pipeline: Pipeline, kind: type[T]) -> T:
    return next(s for s in pipeline.services if isinstance(s, kind))


@pytest.fixture
def stream() -> Iterator[OscReceiver]:
    receiver = OscReceiver()
    yield receiver
    receiver.close()


class Client:
    """A control client: a UDP socket that sends OSC and reads the answers (python-osc decodes them)."""

    def __init__(self, pipeline: Pipeline, source: str = "127.0.0.1") -> None:
        control = service_of(pipeline, OscControl)
        assert control.address is not None
        self.target = control.address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((source, 0))
        self.sock.settimeout(5.0)

    def send(self, address: str, *args: int | float | str | bool) -> None:
        self.sock.sendto(osc.message(address, list(args)), self.target)

    def answer(self) -> tuple[str, list[Any]]:
        data = self.sock.recv(65535)
        message = OscPacket(data).messages[0].message
        return message.address, list(message.params)

    def ask(self, address: str, *args: int | float | str | bool) -> list[Any]:
        self.send(address, *args)
        reply, params = self.answer()
        assert reply == "/capd/reply"
        return params

    def close(self) -> None:
        self.sock.close()


def test_a_take_starts_and_stops_over_osc_and_status_answers_the_sender(tmp_path: Path, stream: OscReceiver) -> None:
    with serving(rig_config(tmp_path, stream.port), MonotonicClock()) as pipeline:
        client = Client(pipeline)
        try:
            stream.wait_for("/capd/default/frame", 3)
            assert client.ask("/capd/record/start", "scene-1") == [
                "/capd/record/start",
                1,
                f"recording into {tmp_path / 'scene-1.take.part'}",
            ]
            assert client.ask("/capd/record/start", "scene-2")[1] == 0  # one take at a time
            seen = stream.count("/capd/default/frame")
            stream.wait_for("/capd/default/frame", seen + 20)
            client.send("/capd/status")
            address, (text,) = client.answer()
            assert address == "/capd/status"
            assert '"recording": {' in text and '"frames_out"' in text
            assert client.answer()[1][:2] == ["/capd/status", 1]
            stopped = client.ask("/capd/record/stop")
            assert stopped[:2] == ["/capd/record/stop", 1]
            assert client.ask("/capd/record/stop")[1] == 0
            assert client.ask("/capd/replay/start", "scene-1")[:2] == ["/capd/replay/start", 1]
            assert client.ask("/capd/replay/stop")[:2] == ["/capd/replay/stop", 1]
            assert client.ask("/capd/replay/stop")[1] == 0
        finally:
            client.close()
    with TakeReader(tmp_path / "scene-1.take") as take:
        assert take.frame_count >= 15


def test_a_non_local_binding_needs_an_explicit_setting_and_a_token(tmp_path: Path) -> None:
    with pytest.raises(ConfigError) as refused:
        rig_config(tmp_path, 9, control={"listen": "127.0.0.2:0"}, http={"listen": "0.0.0.0:0"})
    text = " ".join(refused.value.lines())
    assert "control.listen" in text and "allow_remote" in text and "http.token" in text


def test_without_the_token_a_request_is_refused_and_counted(tmp_path: Path, stream: OscReceiver) -> None:
    control = {"listen": "127.0.0.2:0", "allow_remote": True, "token": TOKEN}
    config = rig_config(tmp_path, stream.port, control=control)
    with contextlib.ExitStack() as stack:
        try:
            pipeline = stack.enter_context(serving(config, MonotonicClock()))
        except ConfigError as exc:  # pragma: no cover - depends on the machine's loopback
            pytest.skip(f"cannot bind 127.0.0.2 on this machine: {exc}")
        client = Client(pipeline)
        try:
            assert client.ask("/capd/record/start", "sneaky") == [
                "/capd/record/start",
                0,
                "refused: this control port needs its token",
            ]
            assert client.ask("/capd/record/start", "wrong-token", "sneaky")[1] == 0
            assert client.ask("/capd/record/start", TOKEN, "allowed")[1] == 1
            assert client.ask("/capd/record/stop", TOKEN)[1] == 1
            counters = service_of(pipeline, OscControl).status()
        finally:
            client.close()
    assert counters["refused"] == 2
    assert counters["requests"] == 2
    assert not (tmp_path / "sneaky.take").exists()
    assert (tmp_path / "allowed.take").exists()


def test_malformed_packets_are_counted_and_the_port_keeps_answering(tmp_path: Path, stream: OscReceiver) -> None:
    with serving(rig_config(tmp_path, stream.port), MonotonicClock()) as pipeline:
        client = Client(pipeline)
        try:
            client.sock.sendto(b"not osc at all", client.target)
            client.sock.sendto(b"/capd/status\x00\x00\x00\x00,i\x00\x00", client.target)  # int missing
            client.send("/capd/record/start", 42)  # wrong type
            client.send("/capd/unknown")
            assert client.ask("/capd/record/stop")[1] == 0
            counters = service_of(pipeline, OscControl).status()
        finally:
            client.close()
    assert counters["malformed"] == 4
    assert counters["requests"] == 1


def fuzz_datagrams(rng: random.Random, count: int) -> Iterator[bytes]:
    valid = [
        osc.message("/capd/status", []),
        osc.message("/capd/record/start", ["fuzz"]),
        osc.message("/capd/record/stop", []),
        osc.bundle(osc.IMMEDIATELY, [osc.message("/capd/status", [])]),
    ]
    for _ in range(count):
        choice = rng.random()
        if choice < 0.3:
            yield rng.randbytes(rng.randrange(0, 300))
        elif choice < 0.7:
            base = bytearray(rng.choice(valid))
            for _ in range(rng.randrange(1, 4)):
                base[rng.randrange(len(base))] = rng.randrange(256)
            yield bytes(base[: rng.randrange(1, len(base) + 1)])
        else:
            yield b"#bundle\x00" + rng.randbytes(8) + rng.randbytes(rng.randrange(0, 64))


def test_fuzzing_both_control_interfaces_never_stops_the_stream(tmp_path: Path, stream: OscReceiver) -> None:
    rng = random.Random(6)
    with serving(rig_config(tmp_path, stream.port), MonotonicClock()) as pipeline:
        client = Client(pipeline)
        api = service_of(pipeline, HttpApi)
        assert api.address is not None
        try:
            for datagram in fuzz_datagrams(rng, 400):
                client.sock.sendto(datagram, client.target)
            for _ in range(60):
                connection = http.client.HTTPConnection(*api.address, timeout=5)
                method = rng.choice(["GET", "POST", "PUT", "DELETE"])
                path = rng.choice(
                    [
                        "/api/status",
                        "/api/record/start",
                        "/api/record/stop",
                        "/api/takes",
                        "/%%",
                        "/api/replay/start",
                        "/" + rng.randbytes(8).hex(),
                    ]
                )
                body = rng.choice([b"", b"{", b"[]", b'{"take": 5}', b'{"take": "../../etc"}', rng.randbytes(40)])
                connection.request(method, path, body=body)
                assert connection.getresponse().status in (200, 400, 401, 403, 404, 405, 409, 415)
                connection.close()
            with socket.create_connection(api.address, timeout=5) as raw:
                raw.sendall(b"\x16\x03\x01 garbage that is not HTTP\r\n\r\n")
                raw.recv(1024)
            seen = stream.count("/capd/default/frame")
            stream.wait_for("/capd/default/frame", seen + 10)
            fresh = Client(pipeline)  # the fuzzing client's socket holds the answers to its lucky guesses
            try:
                assert fresh.ask("/capd/replay/stop")[:2] == ["/capd/replay/stop", 0]  # still answering
            finally:
                fresh.close()
            osc_counters = service_of(pipeline, OscControl).status()
            http_counters = api.status()
        finally:
            client.close()
        assert pipeline.output_errors == 0
    assert osc_counters["malformed"] > 100
    assert http_counters["malformed"] > 10


def test_a_destination_is_added_over_osc_while_streaming(tmp_path: Path, stream: OscReceiver) -> None:
    second = OscReceiver()
    try:
        with serving(rig_config(tmp_path, stream.port), MonotonicClock()) as pipeline:
            client = Client(pipeline)
            try:
                destination = f"127.0.0.1:{second.port}"
                assert client.ask("/capd/destination/add", "osc", destination)[1] == 1
                second.wait_for("/capd/default/frame", 5)
                assert client.ask("/capd/destination/remove", "osc", destination)[1] == 1
                assert client.ask("/capd/destination/remove", "osc", destination)[1] == 0
            finally:
                client.close()
    finally:
        second.close()


def test_a_take_that_cannot_be_created_is_a_refused_answer(tmp_path: Path, stream: OscReceiver) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    config = rig_config(tmp_path, stream.port, control={"takes_folder": str(blocker / "takes")})
    with serving(config, MonotonicClock()) as pipeline:
        client = Client(pipeline)
        try:
            command, done, text = client.ask("/capd/record/start", "nowhere")
            assert (command, done) == ("/capd/record/start", 0) and "cannot" in text
            assert client.ask("/capd/record/stop")[1] == 0
        finally:
            client.close()
