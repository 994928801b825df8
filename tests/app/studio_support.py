"""What the studio tests share: a tiny policy, a service on a temp folder holding the
real release demo, and a viewer on a free port."""
from __future__ import annotations

from pathlib import Path

from demodiffusion_core.policy.checkpoint import load_policy
from demodiffusion_core.policy.config import get_config
from demodiffusion_core.policy.train import train
from server.service import ServiceConfig, StudioService
from tests.policy.conftest import HashingEncoder, write_dataset


def tiny_policy(root: Path):
    """A 20-step tiny policy on the toy dataset (fast; its outputs are arbitrary)."""
    import torch

    torch.set_num_threads(1)
    train(get_config("tiny").with_(train_steps=20), write_dataset(root / "dataset"), root / "tiny.ckpt",
          encoder=HashingEncoder())
    policy, _ = load_policy(root / "tiny.ckpt")
    policy._encoder = HashingEncoder()  # the task prompts are not in this toy policy's cache
    return policy


def studio_service(root: Path, real_demo: Path) -> tuple[StudioService, str]:
    """A started service on `root` with the real closelaptop demo imported; (service, demo id)."""
    service = StudioService(ServiceConfig(data_dir=root / "recordings", seed_examples=False),
                            policy=tiny_policy(root), policy_hash="tiny-test")
    service.start()
    info = service.import_demo(real_demo.read_bytes(), "closelaptop_righthand_3d_keypoints.npy", "close_laptop")
    return service, info.id
