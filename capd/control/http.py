"""The HTTP JSON API of a running daemon: status, devices, takes, record and replay actions; not a web UI.

Routes (default 127.0.0.1:8740; answers are JSON objects):

* ``GET /api/status``: the pipeline's status (per-device and per-output counters, services,
  the recording in progress);
* ``GET /api/devices``, ``GET /api/takes``;
* ``POST /api/record/start`` (body ``{"take": NAME}``, optional), ``POST /api/record/stop``,
  ``POST /api/replay/start`` (body ``{"take": NAME}``), ``POST /api/replay/stop``;
* ``POST /api/destinations/add`` and ``/api/destinations/remove`` (body ``{"output": NAME,
  "destination": "HOST:PORT"}``).

With a token configured, every request must carry ``Authorization: Bearer TOKEN``; one without is
answered 401 and counted as refused. Bodies that are not a JSON object, unknown routes and
requests HTTP cannot parse are answered 4xx and counted as malformed. One request at a time, on
the service's own thread (``loop``); a client that stalls is cut off after ``timeout_s``.
"""

from __future__ import annotations

import hmac
import json
import logging
import socket
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, HTTPServer
from typing import Any

from capd.control import Answer, ControlCounters, Controller
from capd.sections import HttpOptions, parse_listen

log = logging.getLogger("capd.http")

_POLL_S = 0.1
_MAX_BODY = 64 * 1024


class _Server(HTTPServer):
    api: HttpApi

    def handle_error(self, request: Any, client_address: Any) -> None:
        # A request whose handling failed (the client hung up, an action's bug) must not stop the API.
        self.api.counters.failed += 1
        log.warning("HTTP API: request from %s failed", client_address, exc_info=True)


class _IPv6Server(_Server):
    address_family = socket.AF_INET6


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.0"
    server_version = "capd"

    def setup(self) -> None:
        self.request.settimeout(self.server.api.options.timeout_s)
        super().setup()

    def log_message(self, format: str, *args: Any) -> None:
        log.debug("HTTP API %s: " + format, self.address_string(), *args)

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        if code != 401:
            self.server.api.counters.malformed += 1
        self._json(code, {"ok": False, "error": message or self.responses.get(code, ("",))[0]})

    def _json(self, code: int, body: dict[str, Any]) -> None:
        data = json.dumps(body, default=str).encode("utf-8")
        try:
            self.send_response(code)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            self.wfile.write(data)
        except OSError:
            self.close_connection = True

    def _authorised(self) -> bool:
        api = self.server.api
        token = api.options.token
        if not token:
            return True
        given = self.headers.get("Authorization", "")
        if hmac.compare_digest(given.encode("utf-8", "replace"), f"Bearer {token}".encode()):
            return True
        api.counters.refused += 1
        api.counters.last_refused_from = self.client_address[0]
        self._json(401, {"ok": False, "error": "refused: this API needs its token (Authorization: Bearer ...)"})
        return False

    def do_GET(self) -> None:
        if not self._authorised():
            return
        api = self.server.api
        route = api.get_routes.get(self.path.split("?", 1)[0])
        if route is None:
            self.send_error(404, "no such route")
            return
        self._answer(route())

    def do_POST(self) -> None:
        if not self._authorised():
            return
        api = self.server.api
        route = api.post_routes.get(self.path.split("?", 1)[0])
        if route is None:
            self.send_error(404, "no such route")
            return
        body = self._body()
        if body is None:
            return
        answer = route(body)
        if answer is None:
            self.send_error(400, "unexpected keys or values in the body")
            return
        self._answer(answer)

    def _body(self) -> dict[str, Any] | None:
        length_text = self.headers.get("Content-Length", "0")
        if not length_text.isdigit() or int(length_text) > _MAX_BODY:
            self.send_error(400, f"a body needs a Content-Length of at most {_MAX_BODY}")
            return None
        raw = self.rfile.read(int(length_text)) if int(length_text) else b"{}"
        try:
            body = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError):
            self.send_error(400, "the body is not JSON")
            return None
        if not isinstance(body, dict):
            self.send_error(400, "the body must be a JSON object")
            return None
        return body

    def _answer(self, answer: Answer) -> None:
        api = self.server.api
        api.counters.requests += 1
        if not answer.ok:
            api.counters.failed += 1
        self._json(200 if answer.ok else 409, {"ok": answer.ok, "message": answer.text, "data": answer.data})


class HttpApi:
    """The HTTP API service: ``loop`` serves one request at a time until stopped."""

    name = "http"

    def __init__(self, options: HttpOptions, controller: Controller) -> None:
        self.options = options
        self.controller = controller
        self.counters = ControlCounters()
        self.server: _Server | None = None
        self.address: tuple[str, int] | None = None
        self.error: str | None = None
        self.get_routes: dict[str, Callable[[], Answer]] = {
            "/api/status": controller.status,
            "/api/devices": controller.devices,
            "/api/takes": controller.takes,
        }
        self.post_routes: dict[str, Callable[[dict[str, Any]], Answer | None]] = {
            "/api/record/start": self._record_start,
            "/api/record/stop": lambda body: controller.stop_recording() if not body else None,
            "/api/replay/start": self._replay_start,
            "/api/replay/stop": lambda body: controller.stop_replay() if not body else None,
            "/api/destinations/add": lambda body: self._destination(body, "add"),
            "/api/destinations/remove": lambda body: self._destination(body, "remove"),
        }

    def _record_start(self, body: dict[str, Any]) -> Answer | None:
        take = body.get("take")
        if set(body) - {"take"} or not (take is None or isinstance(take, str)):
            return None
        return self.controller.start_recording(take)

    def _destination(self, body: dict[str, Any], change: str) -> Answer | None:
        output, destination = body.get("output"), body.get("destination")
        if set(body) != {"output", "destination"} or not isinstance(output, str) or not isinstance(destination, str):
            return None
        if change == "add":
            return self.controller.change_destination(output, add=destination)
        return self.controller.change_destination(output, remove=destination)

    def _replay_start(self, body: dict[str, Any]) -> Answer | None:
        take = body.get("take")
        if set(body) != {"take"} or not isinstance(take, str):
            return None
        return self.controller.start_replay(take)

    def open(self) -> None:
        host, port = parse_listen(self.options.listen)
        server_class = _IPv6Server if ":" in host else _Server
        try:
            server = server_class((host, port), _Handler)
        except OSError as exc:
            self.error = f"cannot listen on {self.options.listen}: {exc.strerror or exc}"
            log.error("HTTP API: %s", self.error)
            return
        server.api = self
        server.timeout = _POLL_S
        self.server = server
        self.address = server.server_address[:2]  # type: ignore[assignment]

    def worker(self) -> Callable[[threading.Event], None] | None:
        return self.loop if self.server is not None else None

    def loop(self, stop: threading.Event) -> None:
        server = self.server
        assert server is not None
        while not stop.is_set():
            server.handle_request()

    def status(self) -> dict[str, Any]:
        return {"name": self.name, "listen": None if self.address is None else f"{self.address[0]}:{self.address[1]}",
                "error": self.error, **vars(self.counters)}

    def close(self) -> None:
        if self.server is not None:
            self.server.server_close()
            self.server = None
