"""The preview core (demodiffusion_core/preview.py): k = 0 is the retargeted path
exactly, k = 1 is the base policy exactly, all chunks go through one batched policy
call, and the paths are the open-loop integration of the chunks (checked against an
independent re-computation with chunk_from_state and a separate PandaModel)."""
from __future__ import annotations

import numpy as np
import pytest

from server.schemas import DemoEdits
import torch

from demodiffusion_core.demo import retarget_to_robot
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.hand.io import load_release_npy
from demodiffusion_core.preview import plan_preview, preview
from demodiffusion_core.robot.actions import chunk_from_state
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import PandaModel

PROMPT = "close the laptop"


@pytest.fixture(scope="module")
def demo(real_demo_path):
    hand, _ = load_release_npy(real_demo_path)
    return retarget_to_robot(hand)


@pytest.fixture(scope="module")
def plan(demo):
    object_state = np.linspace(-0.1, 0.1, 11)
    return plan_preview(demo, object_state, PROMPT, horizon=10, n_obs_steps=2, open_loop=8)


def test_plan_chunks_are_the_executors_chunks(demo, plan) -> None:
    T = demo.retargeted.num_frames
    assert plan.num_chunks == int(np.ceil((T - 1) / 8)) and plan.chunks.shape == (plan.num_chunks, 10, 8)
    assert plan.executed.sum() == T - 1
    solver = IKSolver()
    for r in (0, 7, plan.num_chunks - 1):
        t = int(plan.frames[r])
        idx = np.minimum(np.arange(t + 1, t + 11), T - 1)
        expected = chunk_from_state(solver, demo.ik.joints.q[t], demo.retargeted.tcp_poses[idx],
                                    demo.retargeted.gripper_closing[idx]).actions
        np.testing.assert_array_equal(plan.chunks[r], expected)
    # observations: q, opening (1 - closing), TCP from FK, the object state; two steps (t-1, t)
    t = int(plan.frames[3])
    tcp = PandaModel().fk(demo.ik.joints.q[t])
    np.testing.assert_allclose(plan.obs[3, 1, :7], demo.ik.joints.q[t])
    assert plan.obs[3, 1, 7] == 1.0 - demo.retargeted.gripper_closing[t]
    np.testing.assert_allclose(plan.obs[3, 1, 8:11], tcp[:3, 3], atol=1e-12)
    np.testing.assert_allclose(plan.obs[3, 0, :7], demo.ik.joints.q[t - 1])
    np.testing.assert_allclose(plan.obs[:, :, 17:], np.broadcast_to(np.linspace(-0.1, 0.1, 11), (plan.num_chunks, 2, 11)))


def test_k0_is_the_retargeted_path_exactly(plan, tiny_policy, demo) -> None:
    result = preview(plan, tiny_policy, 0.0, seed=3)
    np.testing.assert_array_equal(result.refined_tcp, result.retargeted_tcp)
    np.testing.assert_array_equal(result.refined_gripper, result.retargeted_gripper)
    assert preview(plan, None, 0.0).retargeted_tcp.tolist() == result.retargeted_tcp.tolist()  # no policy needed
    # integration check, independently: chunk 5 executed from q_t reaches these TCP positions
    r, model = 5, PandaModel()
    t = int(plan.frames[r])
    q = demo.ik.joints.q[t] + np.cumsum(plan.chunks[r, :8, :7] / 15.0, axis=0)
    np.testing.assert_allclose(result.retargeted_tcp[t + 1:t + 9], model.fk(q)[:, :3, 3], atol=1e-12)
    np.testing.assert_allclose(result.retargeted_gripper[t + 1:t + 9], plan.chunks[r, :8, 7])


def test_k1_is_the_base_policy_in_one_batched_call(plan, tiny_policy, monkeypatch) -> None:
    base = tiny_policy.sample(plan.obs, PROMPT, noise_level=1.0, generator=torch.Generator().manual_seed(9))
    calls = []
    original = type(tiny_policy).sample

    def counting(self, obs, *args, **kwargs):
        calls.append(np.asarray(obs).shape)
        return original(self, obs, *args, **kwargs)

    monkeypatch.setattr(type(tiny_policy), "sample", counting)
    result = preview(plan, tiny_policy, 1.0, seed=9)
    assert calls == [plan.obs.shape], "every chunk must be refined in one batched call"
    np.testing.assert_allclose(result.refined_chunks, base, rtol=0, atol=1e-12)
    # and the retargeted chunks do not matter at k = 1
    other = type(plan)(**{**plan.__dict__, "chunks": np.zeros_like(plan.chunks)})
    np.testing.assert_allclose(preview(other, tiny_policy, 1.0, seed=9).refined_chunks, base, atol=1e-12)


def test_intermediate_k_is_seeded_and_between(plan, tiny_policy) -> None:
    a = preview(plan, tiny_policy, 0.3, seed=1)
    b = preview(plan, tiny_policy, 0.3, seed=1)
    c = preview(plan, tiny_policy, 0.3, seed=2)
    np.testing.assert_array_equal(a.refined_tcp, b.refined_tcp)
    assert not np.array_equal(a.refined_tcp, c.refined_tcp)
    assert a.refined_tcp.shape == a.retargeted_tcp.shape == (len(plan.timestamps), 3)
    assert not np.array_equal(a.refined_tcp, a.retargeted_tcp)
    assert np.all((a.refined_gripper >= 0) & (a.refined_gripper <= 1))


def test_bad_inputs(plan, demo, tiny_policy) -> None:
    with pytest.raises(ValidationError, match="noise_level"):
        preview(plan, tiny_policy, 1.5)
    with pytest.raises(ValidationError, match="needs a policy"):
        preview(plan, None, 0.5)
    with pytest.raises(ValidationError, match="object_state"):
        plan_preview(demo, np.full(11, np.nan), PROMPT)
    with pytest.raises(ValidationError, match="open_loop"):
        plan_preview(demo, np.zeros(11), PROMPT, open_loop=11)


def test_service_preview_method_limits(service, release_bytes) -> None:
    info = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    kin = service.preview(info.id, method="kinematic", noise_level=0.9)
    assert kin.noise_level == 0.0 and kin.refined_tcp == kin.retargeted_tcp
    pol = service.preview(info.id, method="policy", noise_level=0.1, seed=5)
    assert pol.noise_level == 1.0
    assert service.preview(info.id, noise_level=1.0, seed=5).refined_tcp == pol.refined_tcp
    with pytest.raises(ValidationError, match="method"):
        service.preview(info.id, method="teleop")


def test_a_repeated_preview_is_reused_and_identical(service, release_bytes) -> None:
    demo_id = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop").id
    first = service.preview(demo_id, "demodiffusion", 0.4, seed=3)
    again = service.preview(demo_id, "demodiffusion", 0.4, seed=3)
    other_seed = service.preview(demo_id, "demodiffusion", 0.4, seed=4)
    assert not first.cached and again.cached and not other_seed.cached
    assert again.refined_tcp == first.refined_tcp
    assert other_seed.refined_tcp != first.refined_tcp
    again.refined_tcp[0][0] += 1.0  # a caller's change does not leak into the cache
    assert service.preview(demo_id, "demodiffusion", 0.4, seed=3).refined_tcp == first.refined_tcp
    service.edit_demo(demo_id, DemoEdits(trim_end=20))  # a new demo version is computed afresh
    edited = service.preview(demo_id, "demodiffusion", 0.4, seed=3)
    assert not edited.cached and len(edited.refined_tcp) == len(first.refined_tcp) - 20


def test_levels_are_shared_by_k_and_prefetched_in_idle_time(make_service, release_bytes, tiny_policy) -> None:
    service = make_service()
    demo_id = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop").id
    S = tiny_policy.config.inference_steps
    a = service.preview(demo_id, "demodiffusion", 0.41, seed=2)
    b = service.preview(demo_id, "demodiffusion", 0.39, seed=2)  # round(S k) is the same level
    assert a.denoising_steps == b.denoising_steps == round(0.4 * S) and b.cached
    assert a.refined_tcp == b.refined_tcp and (a.noise_level, b.noise_level) == (0.41, 0.39)
    assert not a.policy_samples  # the prior cloud comes with prefetching
    # every other level 0..S, then the base policy (k = 1) for the prior cloud's next 4 seeds
    assert service.prefetch_previews(demo_id, seed=2, noise_level=0.4) == S + 4
    assert service.wait_prefetched(120)
    levels = [service.preview(demo_id, "demodiffusion", n / S, seed=2) for n in range(S + 1)]
    assert all(p.cached for p in levels) and [p.denoising_steps for p in levels] == list(range(S + 1))
    assert levels[0].refined_tcp == levels[0].retargeted_tcp  # s* = 0 is the retargeted path
    # a prefetched level is what a direct computation gives
    fresh = make_service(data_dir=service.storage.data_dir.parent / "fresh")
    fresh_id = fresh.import_demo(release_bytes, "closelaptop.npy", "close_laptop").id
    direct = fresh.preview(fresh_id, "demodiffusion", 7 / S, seed=2)
    assert not direct.cached and direct.refined_tcp == levels[7].refined_tcp
    assert service.prefetch_previews(demo_id, seed=2) == 0  # nothing left to do
    cloud = service.preview(demo_id, "demodiffusion", 0.3, seed=2).policy_samples
    assert len(cloud) == 5 and cloud[0] == levels[S].refined_tcp
    assert cloud[1] == service.preview(demo_id, "policy", seed=3).refined_tcp  # seed 3's base-policy path


def test_prefetch_can_be_switched_off(make_service, release_bytes) -> None:
    service = make_service(prefetch_previews=False)
    demo_id = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop").id
    assert service.prefetch_previews(demo_id) == 0
    assert not service.preview(demo_id, "demodiffusion", 0.6).cached
