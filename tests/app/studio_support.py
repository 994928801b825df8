"""What the studio tests share: a tiny policy, a service on a temp folder holding the
real release demo, and a viewer on a free port."""
from __future__ import annotations

from pathlib import Path

from server.service import ServiceConfig, StudioService
from tests.policy.conftest import train_tiny_policy


def tiny_policy(root: Path):
    """A 20-step tiny policy on the toy dataset (fast; its outputs are arbitrary)."""
    return train_tiny_policy(root)[1]


def studio_service(root: Path, real_demo: Path) -> tuple[StudioService, str]:
    """A started service on `root` with the real closelaptop demo imported; (service, demo id)."""
    service = StudioService(ServiceConfig(data_dir=root / "recordings", seed_examples=False),
                            policy=tiny_policy(root), policy_hash="tiny-test")
    service.start()
    info = service.import_demo(real_demo.read_bytes(), "closelaptop_righthand_3d_keypoints.npy", "close_laptop")
    return service, info.id
