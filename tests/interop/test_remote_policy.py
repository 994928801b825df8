"""The policy server (server/policy_server.py) and its client (policy/remote.py).

References: the in-process `DiffusionPolicy.sample` of the same checkpoint with the same
seed, and openpi's own client (`openpi_client.websocket_client_policy`, installed with
--no-deps: its numpy<2 pin is the only thing it disagrees with us on)."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
import torch

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.policy.remote import (
    RemotePolicy,
    RemotePolicyError,
    open_policy,
    seed_from,
)
from demodiffusion_core.refine import refine
from server.policy_server import PolicyServer

openpi_client = pytest.importorskip("openpi_client.websocket_client_policy")

PROMPT = "close the laptop"


@pytest.fixture(scope="module")
def policy():
    torch.set_num_threads(1)
    return open_policy(None)  # the bundled checkpoint


@pytest.fixture(scope="module")
def server(policy):
    with PolicyServer(policy, port=0) as srv:
        yield srv


@pytest.fixture(scope="module")
def inputs(policy):
    c = policy.config
    rng = np.random.default_rng(3)
    obs = rng.normal(scale=0.3, size=(c.n_obs_steps, c.obs_dim))
    chunk = rng.normal(scale=0.2, size=(c.horizon, c.action_dim))
    chunk[:, 7] = rng.uniform(0, 1, c.horizon)
    return obs, chunk


def _local(policy, obs, seed, **kw):
    return policy.sample(obs, PROMPT, generator=torch.Generator().manual_seed(seed), **kw)[0]


def test_metadata_on_connect(server, policy) -> None:
    client = openpi_client.WebsocketClientPolicy(host="127.0.0.1", port=server.port)
    meta = client.get_server_metadata()
    c = policy.config
    assert {k: meta[k] for k in ("horizon", "action_dim", "n_obs_steps", "obs_dim")} == {
        "horizon": c.horizon, "action_dim": c.action_dim, "n_obs_steps": c.n_obs_steps, "obs_dim": c.obs_dim}
    assert meta["inference_steps"] == c.inference_steps and meta["num_parameters"] == policy.num_parameters


def test_openpi_client_gets_the_in_process_actions(server, policy, inputs) -> None:
    obs, chunk = inputs
    client = openpi_client.WebsocketClientPolicy(host="127.0.0.1", port=server.port)
    base = client.infer({"observation": obs, "prompt": PROMPT, "seed": 11})
    np.testing.assert_array_equal(base["actions"], _local(policy, obs, 11))
    refined = client.infer({"observation": obs, "prompt": PROMPT, "init_actions": chunk, "noise_level": 0.4, "seed": 5})
    np.testing.assert_array_equal(refined["actions"], _local(policy, obs, 5, init_actions=chunk[None], noise_level=0.4))
    assert refined["denoising_steps"] == round(0.4 * policy.config.inference_steps)
    other = client.infer({"observation": obs, "prompt": PROMPT, "seed": 12})
    assert not np.allclose(other["actions"], base["actions"])  # the seed matters


def test_noise_level_limits_over_the_wire(server, policy, inputs) -> None:
    obs, chunk = inputs
    client = openpi_client.WebsocketClientPolicy(host="127.0.0.1", port=server.port)
    k0 = client.infer({"observation": obs, "prompt": PROMPT, "init_actions": chunk, "noise_level": 0.0, "seed": 1})
    assert k0["actions"].dtype == np.float64 and k0["denoising_steps"] == 0
    np.testing.assert_array_equal(k0["actions"], chunk)  # bit for bit: the kinematic chunk
    k1 = client.infer({"observation": obs, "prompt": PROMPT, "init_actions": chunk, "noise_level": 1.0, "seed": 9})
    np.testing.assert_array_equal(k1["actions"], _local(policy, obs, 9))  # the base policy, chunk ignored
    assert k1["denoising_steps"] == policy.config.inference_steps

    remote = RemotePolicy(server.url)
    try:
        assert refine(remote, obs, PROMPT, chunk, 0.0, torch.Generator().manual_seed(0)) is not chunk
        np.testing.assert_array_equal(refine(remote, obs, PROMPT, chunk, 0.0, torch.Generator().manual_seed(0)), chunk)
        for k in (1.0, 0.2):
            seed = seed_from(torch.Generator().manual_seed(4))
            got = refine(remote, obs, PROMPT, chunk, k, torch.Generator().manual_seed(4))
            want = refine(policy, obs, PROMPT, chunk, k, torch.Generator().manual_seed(seed))
            np.testing.assert_array_equal(got, want)
    finally:
        remote.close()


def test_an_explicit_noise_draw_is_refused_for_a_remote_policy(server, policy, inputs) -> None:
    obs, chunk = inputs
    eps = np.random.default_rng(0).normal(size=chunk.shape)
    local = refine(policy, obs, PROMPT, chunk, 0.2, noise=eps)  # in process: the draw is used
    assert np.all(np.isfinite(local)) and not np.allclose(local, chunk)
    remote = RemotePolicy(server.url)
    try:
        with pytest.raises(ValidationError, match="noise: given to a RemotePolicy, expected an in-process"):
            refine(remote, obs, PROMPT, chunk, 0.2, noise=eps)
    finally:
        remote.close()


def test_batched_request_is_the_in_process_batch(server, policy, inputs) -> None:
    obs, chunk = inputs
    rng = np.random.default_rng(8)
    obs_b = obs[None] + rng.normal(scale=0.05, size=(3, *obs.shape))
    chunk_b = np.repeat(chunk[None], 3, axis=0)
    with RemotePolicy(server.url) as remote:
        got = remote.sample(obs_b, PROMPT, init_actions=chunk_b, noise_level=0.6, generator=torch.Generator().manual_seed(2))
    seed = seed_from(torch.Generator().manual_seed(2))
    want = policy.sample(obs_b, PROMPT, init_actions=chunk_b, noise_level=0.6, generator=torch.Generator().manual_seed(seed))
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("request_, message", [
    ({"prompt": PROMPT}, "missing 'observation'"),
    ({"observation": np.zeros((1, 28)), "prompt": PROMPT}, r"observation: shape \(1, 28\)"),
    ({"observation": np.zeros((2, 28)), "prompt": PROMPT, "noise_level": 2.0}, "noise_level: 2.0"),
    ({"observation": np.zeros((2, 28)), "prompt": PROMPT, "noise_level": 0.5}, "init_actions: required"),
    ({"observation": np.zeros((2, 28)), "prompt": PROMPT, "image": np.zeros(3)}, "unknown field"),
    ({"observation": np.full((2, 28), np.nan), "prompt": PROMPT}, "non-finite"),
    ({"observation": np.zeros((2, 28)), "prompt": 3}, "prompt"),
    ({"observation": np.zeros((2, 28)), "prompt": PROMPT, "seed": -1}, "seed"),
])
def test_bad_request_is_answered_and_the_server_stays_up(server, inputs, request_, message) -> None:
    obs, _ = inputs
    client = openpi_client.WebsocketClientPolicy(host="127.0.0.1", port=server.port)
    with pytest.raises(RuntimeError, match=message):
        client.infer(request_)
    assert client.infer({"observation": obs, "prompt": PROMPT, "seed": 0})["actions"].shape == (10, 8)  # same connection


def test_non_msgpack_frames_are_refused(server, inputs) -> None:
    from websockets.sync.client import connect

    with connect(server.url, proxy=None) as ws:
        ws.recv()  # metadata
        ws.send(b"\xc1 not msgpack")
        assert "not a msgpack message" in ws.recv(timeout=10)
        ws.send("a text frame")
        assert "text frame" in ws.recv(timeout=10)


class _SlowPolicy:
    """The real policy behind a delay (a busy or stuck GPU)."""

    def __init__(self, policy, delay: float) -> None:
        self.policy, self.delay, self.config, self.num_parameters = policy, delay, policy.config, policy.num_parameters

    def sample(self, *args, **kwargs):
        time.sleep(self.delay)
        return self.policy.sample(*args, **kwargs)


def test_timeout_is_a_clear_error_and_the_client_recovers(policy, inputs) -> None:
    obs, _ = inputs
    slow = _SlowPolicy(policy, 1.5)
    with PolicyServer(slow, port=0) as srv:
        remote = RemotePolicy(srv.url, timeout=0.3)
        with pytest.raises(RemotePolicyError, match=r"no reply within 0.3 s"):
            remote.sample(obs, PROMPT, generator=torch.Generator().manual_seed(0))
        slow.delay = 0.0
        remote.timeout = 30.0
        # a fresh connection: the late reply to the timed-out request is never read as this one's
        got = remote.sample(obs, PROMPT, generator=torch.Generator().manual_seed(1))
        np.testing.assert_array_equal(got[0], _local(policy, obs, seed_from(torch.Generator().manual_seed(1))))
        remote.close()


def test_server_going_away_and_unreachable(policy, inputs) -> None:
    obs, _ = inputs
    srv = PolicyServer(policy, port=0).start()
    url = srv.url
    remote = RemotePolicy(url)
    remote.sample(obs, PROMPT)
    srv.close()
    with pytest.raises(RemotePolicyError, match="connection lost|cannot connect"):
        remote.sample(obs, PROMPT)
    with pytest.raises(RemotePolicyError, match="cannot connect"):
        remote.sample(obs, PROMPT)  # reconnecting finds nobody
    with pytest.raises(RemotePolicyError, match="cannot connect"):
        RemotePolicy(url, connect_timeout=2)


def test_executor_stops_when_the_server_goes_away(policy) -> None:
    """A rollout on a remote policy: the server dies after the first re-plan; the episode
    ends with the error at the next re-plan and no step beyond the first chunk is taken."""
    from demodiffusion_core.rollout import ExecutorConfig, execute
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.task import TaskEnv
    from tests.conftest import clean_human_demo

    task, _, demo = clean_human_demo("close_laptop")
    srv = PolicyServer(policy, port=0).start()
    remote = RemotePolicy(srv.url, timeout=10)
    config = ExecutorConfig(method="demodiffusion", noise_level=0.2, seed=0, horizon=policy.config.horizon)
    steps, replans = [], []

    def on_replan(record) -> None:
        replans.append(record)
        if len(replans) == 1:
            threading.Thread(target=srv.close).start()  # goes away while the first chunk runs

    env = TaskEnv(task, episode_layout(task, 0))
    try:
        with pytest.raises(RemotePolicyError, match=srv.url):
            execute(env, demo, config, remote, on_step=lambda obs: steps.append(obs), on_replan=on_replan)
        assert len(replans) == 1
        assert len(steps) == 1 + len(replans[0].executed)  # the reset, then only the first chunk's actions
    finally:
        env.close()
        remote.close()


def test_studio_service_uses_the_remote_policy(server, tmp_path) -> None:
    from server.service import ServiceConfig, StudioService

    service = StudioService(ServiceConfig(data_dir=tmp_path, policy_url=server.url, seed_examples=False,
                                          prefetch_previews=False))
    try:
        (info,) = service.policies()
        meta = server.metadata
        assert (info.path, info.name, info.horizon, info.n_obs_steps, info.steps) == (
            server.url, meta["name"], meta["horizon"], meta["n_obs_steps"], meta["inference_steps"])
        assert info.checkpoint_hash == f"remote:{server.url}"  # this server was started without a checkpoint hash
    finally:
        service.close()


@pytest.mark.slow
def test_eval_and_rollout_commands_with_a_remote_policy(server, capsys) -> None:
    """`eval --policy ws://...` and `rollout --policy ws://...`: every re-plan goes over the wire."""
    import json

    from app.cli import main

    before = server.requests
    assert main(["eval", "--tasks", "close_laptop", "--methods", "demodiffusion", "--noise-levels", "0.2",
                 "--episodes", "1", "--seeds", "1", "--workers", "1", "--policy", server.url, "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["results"]
    assert row["episodes"] == 1 and row["errors"] == 0
    after_eval = server.requests
    assert after_eval > before
    assert main(["rollout", "--task", "close_laptop", "--methods", "kinematic,policy", "--policy", server.url,
                 "--json"]) == 0
    rollouts = json.loads(capsys.readouterr().out)["rollouts"]
    assert [r["method"] for r in rollouts] == ["kinematic", "policy"]
    replans = -(-(rollouts[1]["steps"]) // 8)  # the policy re-plans every 8 steps; kinematic never asks
    assert server.requests - after_eval == replans
