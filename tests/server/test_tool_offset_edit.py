"""The tool-offset edit (issue 13's real demo: an import is retargeted with the wrist on
the TCP, and the real hand's finger pads met the lid 10-19 cm ahead of the wrist).

Reference: the retargeted TCP of a tool offset o is the zero-offset TCP moved by R o
(R: the TCP's rotation), DESIGN.md section 2: "the wrist plus a tool offset along the
tool axes"; checked frame by frame against the zero-offset demo.
"""
from __future__ import annotations

import numpy as np
import pytest

from server.schemas import DemoEditsPatch


def _poses(service, demo_id: str) -> np.ndarray:
    """(T, 4, 4) retargeted TCP poses of the demo as stored (before IK)."""
    return np.asarray(service.demo_data(demo_id).robot_demo.retargeted.tcp_poses)


def test_the_edit_moves_the_tcp_along_the_tool_axis_and_is_undone(service, release_bytes) -> None:
    info = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    assert info.tool_offset == (0.0, 0.0, 0.0) and info.edits.tool_offset is None  # an import: the wrist on the TCP
    pose0 = _poses(service, info.id)
    edited = service.edit_demo(info.id, DemoEditsPatch(tool_offset=(0.0, 0.0, 0.12)))
    assert edited.tool_offset == (0.0, 0.0, 0.12) and edited.edits.tool_offset == (0.0, 0.0, 0.12)
    pose1 = _poses(service, info.id)
    # the approach axis stays (the parallel gripper's 180-degree symmetry may turn x and y about it)
    np.testing.assert_allclose(pose1[:, :3, 2], pose0[:, :3, 2], atol=1e-12)
    np.testing.assert_allclose(pose1[:, :3, 3] - pose0[:, :3, 3], 0.12 * pose0[:, :3, 2], atol=1e-9)
    # another edit keeps it; giving the demo's own offset back restores the path
    assert service.edit_demo(info.id, DemoEditsPatch(trim_end=0)).tool_offset == (0.0, 0.0, 0.12)
    service.edit_demo(info.id, DemoEditsPatch(tool_offset=(0.0, 0.0, 0.0)))
    np.testing.assert_allclose(_poses(service, info.id), pose0, atol=1e-12)


@pytest.mark.parametrize("bad", [[0, 0, 0.5], [0, "nan", 0], [0, 0]])
def test_out_of_range_or_malformed_offsets_are_refused(client, release_bytes, bad) -> None:
    r = client.post("/api/demos", files={"file": ("d.npy", release_bytes)}, data={"task": "close_laptop"})
    assert r.status_code == 201, r.text
    demo_id = r.json()["id"]
    before = client.get(f"/api/demos/{demo_id}").json()
    r = client.patch(f"/api/demos/{demo_id}", json={"tool_offset": bad})
    assert r.status_code == 422 and "tool_offset" in r.text
    assert client.get(f"/api/demos/{demo_id}").json() == before  # nothing stored changed
