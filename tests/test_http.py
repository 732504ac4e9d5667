"""The HTTP JSON API on a running rig: status with per-device and per-output counters, devices, takes,
a take started and stopped, the token on a non-local binding, malformed bodies counted."""

from __future__ import annotations

import contextlib
import http.client
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from capd.clock import MonotonicClock
from capd.control.http import HttpApi
from capd.control.services import serving
from capd.errors import ConfigError
from capd.pipeline import Pipeline
from tests.osc_receiver import OscReceiver
from tests.test_control import TOKEN, rig_config, service_of


@pytest.fixture
def stream() -> Iterator[OscReceiver]:
    receiver = OscReceiver()
    yield receiver
    receiver.close()


def request(pipeline: Pipeline, method: str, path: str, body: bytes | None = None,
            headers: dict[str, str] | None = None) -> tuple[int, dict[str, Any]]:
    api = service_of(pipeline, HttpApi)
    assert api.address is not None
    connection = http.client.HTTPConnection(*api.address, timeout=5)
    try:
        connection.request(method, path, body=body, headers=headers or {})
        response = connection.getresponse()
        return response.status, json.loads(response.read())
    finally:
        connection.close()


def test_status_devices_and_a_take_over_http(tmp_path: Path, stream: OscReceiver) -> None:
    with serving(rig_config(tmp_path, stream.port), MonotonicClock()) as pipeline:
        stream.wait_for("/capd/default/frame", 3)
        code, status = request(pipeline, "GET", "/api/status")
        assert code == 200 and status["ok"]
        (device,) = status["data"]["devices"]
        assert device["name"] == "fastrak" and device["records"] > 0
        (osc,) = [o for o in status["data"]["outputs"] if o["kind"] == "osc"]
        assert osc["destinations"][f"127.0.0.1:{stream.port}"]["datagrams"] > 0
        assert request(pipeline, "GET", "/api/devices")[1]["data"][0]["state"] == "streaming"

        code, started = request(pipeline, "POST", "/api/record/start", json.dumps({"take": "http-take"}).encode())
        assert code == 200, started
        assert started["data"]["path"] == str(tmp_path / "http-take.take.part")
        assert request(pipeline, "POST", "/api/record/start", b"{}")[0] == 409
        seen = stream.count("/capd/default/frame")
        stream.wait_for("/capd/default/frame", seen + 15)
        code, stopped = request(pipeline, "POST", "/api/record/stop")
        assert code == 200 and stopped["data"]["frames"] >= 10
        takes = request(pipeline, "GET", "/api/takes")[1]["data"]
        assert [t["name"] for t in takes] == ["http-take.take"]

        assert request(pipeline, "POST", "/api/record/start", b"{not json")[0] == 400
        assert request(pipeline, "POST", "/api/record/start", b'{"take": "../escape"}')[0] == 409
        assert request(pipeline, "POST", "/api/record/start", b'{"take": 3}')[0] == 400
        assert request(pipeline, "GET", "/api/nothing")[0] == 404
        counters = service_of(pipeline, HttpApi).status()
    assert counters["malformed"] == 3
    assert counters["failed"] == 2


def test_a_non_local_api_refuses_requests_without_its_token(tmp_path: Path, stream: OscReceiver) -> None:
    config = rig_config(tmp_path, stream.port, http={"listen": "127.0.0.2:0", "allow_remote": True, "token": TOKEN})
    with contextlib.ExitStack() as stack:
        try:
            pipeline = stack.enter_context(serving(config, MonotonicClock()))
        except ConfigError as exc:  # pragma: no cover - depends on the machine's loopback
            pytest.skip(f"cannot bind 127.0.0.2 on this machine: {exc}")
        code, answer = request(pipeline, "GET", "/api/status")
        assert code == 401 and not answer["ok"]
        assert request(pipeline, "POST", "/api/record/start", b"{}", {"Authorization": "Bearer nope"})[0] == 401
        good = {"Authorization": f"Bearer {TOKEN}"}
        assert request(pipeline, "GET", "/api/status", headers=good)[0] == 200
        assert request(pipeline, "POST", "/api/record/start", b'{"take": "ok"}', good)[0] == 200
        assert request(pipeline, "POST", "/api/record/stop", None, good)[0] == 200
        counters = service_of(pipeline, HttpApi).status()
    assert counters["refused"] == 2
    assert counters["last_refused_from"] == "127.0.0.1"
    assert (tmp_path / "ok.take").exists()


def test_a_destination_is_added_and_removed_over_http_while_streaming(tmp_path: Path, stream: OscReceiver) -> None:
    second = OscReceiver()
    try:
        with serving(rig_config(tmp_path, stream.port), MonotonicClock()) as pipeline:
            target = {"output": "osc", "destination": f"127.0.0.1:{second.port}"}
            code, added = request(pipeline, "POST", "/api/destinations/add", json.dumps(target).encode())
            assert code == 200 and f"127.0.0.1:{second.port}" in added["data"]
            second.wait_for("/capd/default/frame", 5)
            code, removed = request(pipeline, "POST", "/api/destinations/remove", json.dumps(target).encode())
            assert code == 200 and list(removed["data"]) == [f"127.0.0.1:{stream.port}"]
            bad = {"output": "nope", "destination": "127.0.0.1:9"}
            assert request(pipeline, "POST", "/api/destinations/add", json.dumps(bad).encode())[0] == 409
            bad = {"output": "osc", "destination": "not a destination"}
            assert request(pipeline, "POST", "/api/destinations/add", json.dumps(bad).encode())[0] == 409
    finally:
        second.close()


def test_a_recorded_take_replays_in_place_of_the_live_devices(tmp_path: Path, stream: OscReceiver) -> None:
    with serving(rig_config(tmp_path, stream.port), MonotonicClock()) as pipeline:
        stream.wait_for("/capd/default/frame", 40)  # live sequence numbers are past the take's length
        assert request(pipeline, "POST", "/api/record/start", b'{"take": "to-replay"}')[0] == 200
        seen = stream.count("/capd/default/frame")
        stream.wait_for("/capd/default/frame", seen + 20)
        code, stopped = request(pipeline, "POST", "/api/record/stop")
        recorded = stopped["data"]["frames"]
        assert stream.wait_for("/capd/default/frame", 1)[-1][0] > recorded

        seen = stream.count("/capd/default/frame")
        code, started = request(pipeline, "POST", "/api/replay/start", b'{"take": "to-replay"}')
        assert code == 200, started
        sequences = [args[0] for args in stream.wait_for("/capd/default/frame", seen + 10)[seen:]]
        first = sequences.index(0)  # a live frame already on its way may come before the take's first
        assert sequences[first:first + 8] == list(range(8))  # the take from its start, live muted
        code, status = request(pipeline, "GET", "/api/status")
        assert status["data"]["replay"]["frames"] >= 1
        assert request(pipeline, "POST", "/api/replay/start", b'{"take": "to-replay"}')[0] == 409
        code, ended = request(pipeline, "POST", "/api/replay/stop")
        assert code == 200 and ended["data"]["frames"] >= 1
        assert request(pipeline, "POST", "/api/replay/start", b'{"take": "missing"}')[0] == 409
        assert request(pipeline, "POST", "/api/replay/start", b'{"take": "../../x"}')[0] == 409
        seen = stream.count("/capd/default/frame")
        after = stream.wait_for("/capd/default/frame", seen + 5)[-1][0]
        assert after > recorded  # live again
