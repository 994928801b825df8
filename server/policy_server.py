"""Serve a policy over openpi's websocket protocol, with DemoDiffusion's refinement fields.

The wire is openpi's (see `demodiffusion_core.interop.openpi_protocol`): metadata on
connect, one msgpack-numpy frame per `infer`, a text frame for an error. Where openpi's
server closes the connection after any error, this one answers a bad request with the
error text and keeps the connection (and itself) up: a client that sent a wrong shape
can correct it and go on. An internal failure (the policy raised something other than a
validation error) is answered with its traceback and that connection is closed with
code 1011, as openpi does; the server keeps serving others.

`GET /healthz` answers 200 (openpi's health check). One thread per connection; the
policy runs one request at a time (a lock), so results do not depend on load.
"""
from __future__ import annotations

import http
import logging
import threading
import time
import traceback
from typing import Any

import torch

from demodiffusion_core.errors import DemoDiffusionError
from demodiffusion_core.interop import msgpack_numpy
from demodiffusion_core.interop.openpi_protocol import (
    PolicySpec,
    parse_infer_request,
    server_metadata,
)

log = logging.getLogger(__name__)


class PolicyServer:
    """A websocket policy server around one in-process policy.

    Args:
        policy: a `DiffusionPolicy` (anything with `config`, `sample` and `num_parameters`).
        host, port: where to listen (port 0: a free port, see `port` after `start`).
        checkpoint_sha256: identifies the weights in the metadata (logged by clients).
    """

    def __init__(self, policy: Any, host: str = "127.0.0.1", port: int = 8001, *, checkpoint_sha256: str = "") -> None:
        self.policy = policy
        self.host = host
        self.metadata = server_metadata(policy.config, num_parameters=int(policy.num_parameters),
                                        checkpoint_sha256=checkpoint_sha256, batched=True)
        self.spec = PolicySpec.from_metadata(self.metadata)
        self._requested_port = port
        self._lock = threading.Lock()
        self._server = None
        self._thread: threading.Thread | None = None
        self._connections: set = set()
        self.requests = 0

    # ------------------------------------------------------------------ lifecycle

    def _bind(self):
        from websockets.sync.server import serve

        if self._server is None:
            self._server = serve(self._handle, self.host, self._requested_port, compression=None, max_size=None,
                                 process_request=_health_check)
        return self._server

    @property
    def port(self) -> int:
        """The port listened on (after `start` or `serve_forever` bound it)."""
        return int(self._bind().socket.getsockname()[1])

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def serve_forever(self) -> None:
        """Serve until `close` (or Ctrl-C)."""
        self._bind().serve_forever()

    def start(self) -> PolicyServer:
        """Serve in a background thread (tests, benchmarks); returns self."""
        self._bind()
        self._thread = threading.Thread(target=self.serve_forever, name="policy-server", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop listening and close every open connection (clients see the server go away)."""
        if self._server is not None:
            self._server.shutdown()
        for ws in list(self._connections):
            ws.close(code=1001, reason="policy server shutting down")
        if self._thread is not None:
            self._thread.join(timeout=10)

    def __enter__(self) -> PolicyServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ protocol

    def infer(self, message: Any) -> dict:
        """Answer one decoded request (see the protocol module); raises on a bad one."""
        req = parse_infer_request(message, self.spec)
        generator = None if req.seed is None else torch.Generator().manual_seed(req.seed)
        start = time.perf_counter()
        with self._lock:
            actions = self.policy.sample(req.observation, list(req.prompts), init_actions=req.init_actions,
                                         noise_level=req.noise_level, generator=generator)
            self.requests += 1
        infer_ms = 1e3 * (time.perf_counter() - start)
        steps = int(round(req.noise_level * self.policy.config.inference_steps))
        return {"actions": actions if req.batched else actions[0], "noise_level": req.noise_level,
                "denoising_steps": steps, "server_timing": {"infer_ms": infer_ms}}

    def _handle(self, ws) -> None:
        self._connections.add(ws)
        try:
            self._serve_connection(ws)
        finally:
            self._connections.discard(ws)

    def _serve_connection(self, ws) -> None:
        from websockets.exceptions import ConnectionClosed

        if not _send(ws, msgpack_numpy.packb(self.metadata)):
            return
        while True:
            try:
                frame = ws.recv()
            except ConnectionClosed:
                return
            try:
                if isinstance(frame, str):
                    raise DemoDiffusionError("request: a text frame, expected a binary msgpack-numpy frame")
                reply = msgpack_numpy.packb(self.infer(msgpack_numpy.unpackb(frame)))
            except DemoDiffusionError as exc:  # a bad request: say why, keep serving this client
                if not _send(ws, f"bad request: {exc}"):
                    return
                continue
            except Exception:  # the policy itself failed: report it, drop this connection
                log.exception("policy server: inference failed")
                _send(ws, traceback.format_exc())
                ws.close(code=1011, reason="Internal server error. Traceback included in previous frame.")
                return
            if not _send(ws, reply):
                return


def _send(ws, data) -> bool:
    from websockets.exceptions import ConnectionClosed

    try:
        ws.send(data)
        return True
    except ConnectionClosed:
        return False


def _health_check(connection, request):  # websockets' process_request hook
    if request.path == "/healthz":
        return connection.respond(http.HTTPStatus.OK, "OK\n")
    return None
