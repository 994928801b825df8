"""Stored rollouts as episodes for `export lerobot` (the studio's rollouts folder).

A rollout is a folder with `rollout.mcap` (docs/mcap.md) and, once finished,
`result.json` (server/storage.py); its demo, `demos/<demo_id>/demo.json`, holds the task
and the scene layout it ran in. `--data` may name the studio's data folder
(DATA/rollouts/<id>/), its rollouts folder, or one rollout folder.

Per rollout, N = the actions in the log (a rollout cut short keeps what it logged):
frame t is /joint_states[t] (q, dq, gripper opening, TCP position + quat_wxyz: the
observation before action t) and /action[t] (the action sent; label and executed are the
same action, there is no injected noise). The object state and, with --videos, the
policy cameras come from replaying the rollout in its scene (`lerobot_replay`), checked
step by step against the logged joints and object poses; the prompt is the task's.

What cannot map is refused by name: a rollout on a real robot (no simulated scene: no
object state, no camera frames), one whose demo (its scene) is gone from the store, one
whose log has no object poses to check a replay against, one that logged no step, one
whose replay leaves its log (another code version, an edited scene).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from demodiffusion_core.errors import DemoDiffusionError

LOG_NAME = "rollout.mcap"


class Unmappable(DemoDiffusionError):
    """A rollout that cannot be written as LeRobot features (the message says why)."""


def find_rollouts(folder: Path) -> tuple[list[Path], Path] | None:
    """(rollout folders sorted by name, the store's demos folder), or None when `folder`
    holds no rollouts (the studio's data folder, its rollouts folder, or one rollout)."""
    for rollouts, demos in ((folder / "rollouts", folder / "demos"), (folder, folder.parent / "demos")):
        found = sorted(p.parent for p in rollouts.glob(f"*/{LOG_NAME}"))
        if found:
            return found, demos
    if (folder / LOG_NAME).is_file():
        return [folder], folder.parent.parent / "demos"
    return None


def _scene(meta, demos: Path, name: str) -> tuple[dict, str]:
    """(layout, prompt) of the scene a rollout ran in: `extra.layout` when its log records
    one, else its demo's recorded layout."""
    extra = dict(meta.extra)
    if "layout" in extra:
        return json.loads(extra["layout"]), ""
    sidecar = demos / meta.demo_id / "demo.json"
    if not sidecar.is_file():
        raise Unmappable(f"{name}: its demo {meta.demo_id} is not in {demos} (deleted?), so the scene it ran in (the "
                         "object state, the camera frames) cannot be rebuilt")
    demo = json.loads(sidecar.read_text())
    if not demo.get("layout"):
        raise Unmappable(f"{name}: its demo {meta.demo_id} records no scene layout")
    return demo["layout"], str(demo.get("prompt", ""))


def rollout_episode(folder: Path, demos: Path, *, videos: bool):
    """One stored rollout as a `RobotEpisode`.

    Raises:
        Unmappable: what cannot map, and why.
    """
    from app.commands.lerobot_replay import replay
    from demodiffusion_core.interop.lerobot import RobotEpisode, matrix_from_ee_pose
    from demodiffusion_core.logs.mcap_io import read_mcap
    from demodiffusion_core.logs.rollout_log import (
        TOPIC_JOINTS,
        McapLogError,
        read_rollout_log,
    )
    from demodiffusion_core.sim.tasks import TASK_CLASSES, make_task
    from server.robots import SIM

    name = f"rollout {folder.name}"
    path = folder / LOG_NAME
    try:
        log = read_rollout_log(path)
        joints = [m.data for m in read_mcap(path).on(TOPIC_JOINTS)]
    except McapLogError as exc:
        raise Unmappable(f"{name}: {exc}") from exc
    meta = log.rollout
    if meta is None:
        raise Unmappable(f"{name}: {path} has no 'rollout' metadata record (not written by RolloutLogger)")
    extra = dict(meta.extra)
    robot = extra.get("robot", SIM)
    if robot != SIM:
        raise Unmappable(f"{name}: ran on robot {robot!r}, not the simulator: there is no simulated scene to take the "
                         "object state (observation.environment_state) and camera frames from")
    if meta.task not in TASK_CLASSES:
        raise Unmappable(f"{name}: task {meta.task!r} is not a task of this version")
    n = min(log.steps, len(log.q))
    if n == 0:
        raise Unmappable(f"{name}: logged no control step")
    if not log.object_poses:
        raise Unmappable(f"{name}: its log has no object poses (/tf object/<body>) to check a replay against")
    layout, demo_prompt = _scene(meta, demos, name)
    try:
        seen = replay(make_task(meta.task), layout, log.q, log.actions[:n], name, render=videos,
                      object_poses=log.object_poses)
    except DemoDiffusionError as exc:
        raise Unmappable(str(exc)) from exc
    ee = np.array([j["tcp_position"] + j["tcp_quat_wxyz"] for j in joints[:n]], dtype=np.float64)
    result = json.loads((folder / "result.json").read_text()) if (folder / "result.json").is_file() else {}
    provenance = {"source": "rollout", "rollout_id": extra.get("rollout_id", folder.name), "method": meta.method,
                  "noise_level": repr(meta.noise_level), "seed": str(meta.seed), "demo_id": meta.demo_id,
                  "policy_hash": meta.policy_hash, "code_version": meta.code_version,
                  "success": "" if log.result is None else str(log.result.success).lower(),
                  "complete": str(log.complete and log.result is not None).lower(), "file": f"{folder.name}/{LOG_NAME}"}
    if "success" in result:
        provenance["success"] = str(bool(result["success"])).lower()
    actions = log.actions[:n]
    return RobotEpisode(q=log.q[:n], dq=log.dq[:n], gripper_opening=log.gripper_opening[:n],
                        tcp_pose=matrix_from_ee_pose(ee), object_state=seen.object_state, actions=actions,
                        executed_actions=actions.copy(), timestamps=log.times[:n], prompt=seen.prompt or demo_prompt,
                        task=meta.task, images=seen.images, extra=provenance)
