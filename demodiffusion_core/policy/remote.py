"""A policy that runs in another process: a client of openpi's websocket protocol.

`RemotePolicy(url)` stands in for `DiffusionPolicy` wherever the in-process policy is
used (`refine`, the executor, the preview, the evaluation): it has `config` (horizon,
action_dim, n_obs_steps, obs_dim, from the server's metadata) and

    actions = remote.sample(obs, prompts, init_actions=None, noise_level=1.0, generator=g)

with the same shapes, checks and meaning. The noise is drawn on the server: each call
takes one seed from `generator` (`torch.randint(0, 2^62)`), sent as the request's
"seed", so a seeded caller gets reproducible results, and `remote.sample(..., g)` equals
the in-process `policy.sample(..., torch.Generator().manual_seed(seed_from(g)))`.

Failures are `RemotePolicyError`s that name the server: it cannot be reached, it did not
answer within `timeout` seconds (the connection is then dropped, so a late reply is never
mistaken for the next one), it went away, or it answered with an error. The executor lets
the error propagate, so the robot takes no further step.

`open_policy(source)` picks: a `ws://` / `wss://` URL gives a `RemotePolicy`, a path (or
None: the bundled checkpoint) the in-process policy.
"""
from __future__ import annotations

import os
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from demodiffusion_core.checks import check_unit_interval
from demodiffusion_core.errors import DemoDiffusionError, ValidationError
from demodiffusion_core.interop.openpi_protocol import PolicySpec, infer_request

if TYPE_CHECKING:
    import torch

#: Seeds drawn from a caller's generator lie in [0, SEED_RANGE).
SEED_RANGE = 2**62


class RemotePolicyError(DemoDiffusionError):
    """The policy server could not be reached, timed out, went away or refused a request."""


def is_remote(source: object) -> bool:
    """True for a policy server URL (ws:// or wss://)."""
    return isinstance(source, str) and source.startswith(("ws://", "wss://"))


def seed_from(generator: torch.Generator | None) -> int | None:
    """The seed one remote call draws from `generator` (None: no generator, unseeded)."""
    if generator is None:
        return None
    import torch

    return int(torch.randint(0, SEED_RANGE, (1,), generator=generator).item())


class RemotePolicy:
    """Client of a policy server (ours: `demodiffusion policy serve`, or any server that
    speaks the protocol of `interop.openpi_protocol`).

    Args:
        url: ws://host:port of the server.
        timeout: seconds to wait for each reply.
        connect_timeout: seconds to wait for the connection and its metadata.

    Thread-safe: calls share one connection, one request at a time.
    """

    def __init__(self, url: str, *, timeout: float = 30.0, connect_timeout: float = 10.0) -> None:
        if not is_remote(url):
            raise ValidationError(f"policy url: {url!r}, expected ws://host:port")
        self.url = url
        self.timeout = float(timeout)
        self.connect_timeout = float(connect_timeout)
        self._lock = threading.Lock()
        self._ws = None
        self.metadata = self._connect()
        self.config = PolicySpec.from_metadata(self.metadata)

    @property
    def num_parameters(self) -> int:
        return self.config.num_parameters

    # ------------------------------------------------------------------ connection

    def _connect(self) -> dict:
        from websockets.exceptions import (
            InvalidHandshake,
            InvalidURI,
            WebSocketException,
        )
        from websockets.sync.client import connect

        from demodiffusion_core.interop import msgpack_numpy

        try:
            ws = connect(self.url, compression=None, max_size=None, proxy=None, open_timeout=self.connect_timeout)
        except (OSError, TimeoutError, InvalidHandshake, InvalidURI, WebSocketException) as exc:
            raise RemotePolicyError(f"policy server {self.url}: cannot connect ({type(exc).__name__}: {exc})") from exc
        try:
            frame = ws.recv(timeout=self.connect_timeout)
        except TimeoutError:
            ws.close()
            raise RemotePolicyError(f"policy server {self.url}: sent no metadata within {self.connect_timeout:g} s") from None
        except WebSocketException as exc:
            raise RemotePolicyError(f"policy server {self.url}: closed before sending its metadata ({exc})") from exc
        if isinstance(frame, str):
            ws.close()
            raise RemotePolicyError(f"policy server {self.url}: sent an error instead of metadata: {frame[:500]}")
        try:
            metadata = msgpack_numpy.unpackb(frame)
            PolicySpec.from_metadata(metadata)
        except ValidationError as exc:
            ws.close()
            raise RemotePolicyError(f"policy server {self.url}: unusable metadata ({exc})") from exc
        self._ws = ws
        return metadata

    def _drop(self) -> None:
        if self._ws is not None:
            try:
                self._ws.close()
            except Exception:  # noqa: BLE001 - already broken; nothing to report
                pass
        self._ws = None

    def close(self) -> None:
        with self._lock:
            self._drop()

    def __enter__(self) -> RemotePolicy:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def infer(self, request: dict) -> dict:
        """One round trip: send a request dict, return the reply dict (openpi's `infer`).

        A dropped connection is reopened first (one try): a restarted server is used again.
        """
        from websockets.exceptions import ConnectionClosed

        from demodiffusion_core.interop import msgpack_numpy

        with self._lock:
            if self._ws is None:
                self._connect()
            try:
                self._ws.send(msgpack_numpy.packb(request))
                frame = self._ws.recv(timeout=self.timeout)
            except TimeoutError:
                self._drop()
                raise RemotePolicyError(f"policy server {self.url}: no reply within {self.timeout:g} s "
                                        "(connection dropped, no chunk returned)") from None
            except ConnectionClosed as exc:
                self._drop()
                raise RemotePolicyError(f"policy server {self.url}: connection lost ({exc}), no chunk returned") from exc
            if isinstance(frame, str):  # openpi's convention: a text frame is an error
                raise RemotePolicyError(f"policy server {self.url}: {frame.strip()[-2000:]}")
            reply = msgpack_numpy.unpackb(frame)
        if not isinstance(reply, dict) or "actions" not in reply:
            raise RemotePolicyError(f"policy server {self.url}: reply without 'actions' (keys: {list(reply)[:10]})")
        return reply

    # ------------------------------------------------------------------ DiffusionPolicy's interface

    def sample(
        self,
        obs: np.ndarray,
        prompts: str | Sequence[str],
        init_actions: np.ndarray | None = None,
        noise_level: float = 1.0,
        generator: torch.Generator | None = None,
    ) -> np.ndarray:
        """(B, H, A) float64 actions; arguments as `DiffusionPolicy.sample`."""
        c = self.config
        k = check_unit_interval("noise_level", noise_level)
        obs = np.asarray(obs, dtype=np.float64)
        obs = obs[None] if obs.ndim == 2 else obs
        if obs.ndim != 3 or obs.shape[1:] != (c.n_obs_steps, c.obs_dim):
            raise ValidationError(f"obs: shape {obs.shape}, expected (B, {c.n_obs_steps}, {c.obs_dim})")
        B = len(obs)
        if init_actions is not None:
            init_actions = np.asarray(init_actions, dtype=np.float64)
            init_actions = init_actions[None] if init_actions.ndim == 2 else init_actions
            if init_actions.shape != (B, c.horizon, c.action_dim):
                raise ValidationError(f"init_actions: shape {init_actions.shape}, expected {(B, c.horizon, c.action_dim)}")
        if k < 1 and init_actions is None:
            raise ValidationError(f"init_actions: required when noise_level < 1 (got {k})")
        prompt_list = [prompts] * B if isinstance(prompts, str) else list(prompts)
        if len(prompt_list) != B:
            raise ValidationError(f"prompts: {len(prompt_list)} given, expected 1 or {B} (one per observation)")
        seed = seed_from(generator)
        if c.batched:
            prompt: str | list[str] = prompts if isinstance(prompts, str) else prompt_list
            reply = self.infer(infer_request(obs, prompt, init_actions, k, seed))
            out = self._actions(reply, (B, c.horizon, c.action_dim))
        else:  # an openpi-style server: one observation per request, one seed per row
            rows = []
            for i in range(B):
                row_seed = seed if i == 0 or seed is None else seed_from(generator)
                reply = self.infer(infer_request(obs[i], prompt_list[i], None if init_actions is None else init_actions[i],
                                                 k, row_seed))
                rows.append(self._actions(reply, (c.horizon, c.action_dim)))
            out = np.stack(rows)
        return out

    def _actions(self, reply: dict, shape: tuple[int, ...]) -> np.ndarray:
        actions = np.array(reply["actions"], dtype=np.float64)
        if actions.shape != shape:
            raise RemotePolicyError(f"policy server {self.url}: actions of shape {actions.shape}, expected {shape}")
        if not np.all(np.isfinite(actions)):
            raise RemotePolicyError(f"policy server {self.url}: non-finite actions")
        return actions


def open_policy(source: str | os.PathLike | None, **remote_options: Any) -> Any:
    """The policy named by `source`: a ws:// URL -> `RemotePolicy`; a checkpoint path ->
    the in-process `DiffusionPolicy`; None -> the bundled checkpoint."""
    if is_remote(source):
        return RemotePolicy(str(source), **remote_options)
    from demodiffusion_core.policy.bundled import bundled_checkpoint_path
    from demodiffusion_core.policy.checkpoint import load_policy

    return load_policy(Path(source) if source is not None else bundled_checkpoint_path())[0]


def close_policy(policy: Any) -> None:
    """Close a remote policy's connection (no-op for an in-process one)."""
    if isinstance(policy, RemotePolicy):
        policy.close()
