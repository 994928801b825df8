"""Where the gripper closes on the object, kinematic retargeting against DemoDiffusion.

`python -m bench.grasp_offsets [--task iron_right] [--scenes 16] [--base-seed 900000]
[--noise-level 0.4] [--open-loop 1] [--checkpoint CKPT] [--json]`: a diagnostic of one task's
losses (README "Re-planning every step"). In `--scenes` scenes of the eval stream from
`--base-seed` (900000: the fidelity range, outside every evaluation set; spread 1, 2
distractors) the task's demo runs kinematically and with DemoDiffusion at one k. Per episode
it reports the TCP when the first close command is sent, in the frame of the task's first object
at its start pose (metres), how far that object moved (its end position minus its start, in
the world frame, metres), its end tilt from upright (degrees), the closing step, the outcome,
and for each limit of the safety layer the number of steps at which it changed the command.
A diagnostic, not an evaluation: its scenes are not the protocol's.
"""
from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from dataclasses import asdict, dataclass, field

import numpy as np

from demodiffusion_core.version import code_version


@dataclass(frozen=True)
class GraspRecord:
    """One episode. close_step: the step that sends the first close command; tcp_at_close: (3,)
    m, the TCP then, in the object's start frame (None for both if the gripper never closed); moved: (3,) m, world frame; tilt_deg: the object's z axis from vertical at the end;
    limit_steps: safety limit name (`robot.safety.LIMIT_NAMES`) -> steps at which it changed the command."""

    seed: int
    method: str
    success: bool
    close_step: int | None
    tcp_at_close: tuple[float, float, float] | None
    moved: tuple[float, float, float]
    tilt_deg: float
    limit_steps: dict[str, int] = field(default_factory=dict)


class LimitLog:
    """A task environment that counts, per limit of its robot's safety layer, the steps at which
    that limit changed the command; everything else is the wrapped environment's."""

    def __init__(self, env) -> None:
        self._env = env
        self.counts: Counter[str] = Counter()

    def __getattr__(self, name: str):
        return getattr(self._env, name)

    def step(self, action: np.ndarray):
        obs = self._env.step(action)
        self.counts.update(self._env.robot.safety.last_report.limited)
        return obs


def grasp_record(seed: int, method: str, success: bool, gripper: np.ndarray, tcp_path: np.ndarray,
                 start: np.ndarray, end: np.ndarray, limit_steps: dict[str, int] | None = None) -> GraspRecord:
    """The record of one episode from its executed gripper commands (T,), its TCP path (T + 1, 3)
    (m; row t is the TCP before step t), the object's (4, 4) world poses at the start and the end, and
    the steps each safety limit changed the command."""
    closed = np.flatnonzero(np.asarray(gripper) >= 0.5)
    step = int(closed[0]) if closed.size else None
    at = None
    if step is not None:
        at = tuple(float(v) for v in (np.linalg.inv(start) @ np.r_[tcp_path[step], 1.0])[:3])
    tilt = float(np.degrees(np.arccos(np.clip(end[2, 2], -1.0, 1.0))))
    return GraspRecord(seed, method, bool(success), step, at, tuple(float(v) for v in end[:3, 3] - start[:3, 3]), tilt,
                       dict(sorted((limit_steps or {}).items())))


def run(task_name: str, scenes: int, base_seed: int, k: float, open_loop: int, checkpoint: str | None) -> dict:
    import torch
    from tqdm import tqdm

    from demodiffusion_core.evaluation.harness import task_demo
    from demodiffusion_core.policy.remote import open_policy
    from demodiffusion_core.rollout import ExecutorConfig, execute
    from demodiffusion_core.sim.episodes import episode_layout
    from demodiffusion_core.sim.task import TaskEnv
    from demodiffusion_core.sim.tasks import make_task

    torch.set_num_threads(1)
    start_time = time.perf_counter()
    task, demo, policy = make_task(task_name), task_demo(task_name), open_policy(checkpoint)
    records = []
    for seed in tqdm(range(base_seed, base_seed + scenes), desc=f"grasp offsets {task_name}", unit="scene"):
        layout = episode_layout(task, seed, stream="eval", spread=1.0, distractors=2)
        body = layout.objects[0].name
        for method, level in (("kinematic", 0.0), ("demodiffusion", k)):
            env = TaskEnv(task, layout)
            log = LimitLog(env)
            try:
                start = env.body_pose(body).copy()
                config = ExecutorConfig(method=method, noise_level=level, horizon=policy.config.horizon,
                                        open_loop=open_loop, seed=seed)  # type: ignore[arg-type]
                episode = execute(log, demo, config, policy if method != "kinematic" else None)
                gripper = np.concatenate([r.executed[:, 7] for r in episode.replans])
                records.append(grasp_record(seed, method, episode.success, gripper, episode.tcp_path, start,
                                            env.body_pose(body), dict(log.counts)))
            finally:
                env.close()
    return {"task": task_name, "object": body, "noise_level": k, "open_loop": open_loop, "base_seed": base_seed,
            "scenes": scenes, "checkpoint": checkpoint or "bundled", "episodes": [asdict(r) for r in records],
            "seconds": time.perf_counter() - start_time, "code_version": code_version()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.grasp_offsets", description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", default="iron_right", help="task name (default iron_right)")
    parser.add_argument("--scenes", type=int, default=16, help="eval-stream scenes (default 16)")
    parser.add_argument("--base-seed", type=int, default=900000, help="first scene seed (default 900000)")
    parser.add_argument("--noise-level", type=float, default=0.4, help="k of DemoDiffusion (default 0.4)")
    parser.add_argument("--open-loop", type=int, default=1, help="actions per re-plan (default 1)")
    parser.add_argument("--checkpoint", help="policy checkpoint (default: the bundled prior)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    if args.scenes < 1:
        parser.error(f"--scenes {args.scenes}: expected >= 1")
    from demodiffusion_core.sim.tasks import task_names

    if args.task not in task_names():
        parser.error(f"--task {args.task!r}: expected one of {', '.join(task_names())}")
    result = run(args.task, args.scenes, args.base_seed, args.noise_level, args.open_loop, args.checkpoint)
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{args.task}: TCP at the first close in the {result['object']}'s start frame (cm), object moved (cm), tilt")
    for r in result["episodes"]:
        at = "never closed" if r["tcp_at_close"] is None else " ".join(f"{100 * v:+.1f}" for v in r["tcp_at_close"])
        moved = " ".join(f"{100 * v:+.1f}" for v in r["moved"])
        limits = " ".join(f"{k} {n}" for k, n in r["limit_steps"].items())
        print(f"{r['seed']} {r['method']:<13} {'ok  ' if r['success'] else 'fail'} close@{r['close_step']} "
              f"tcp {at}  moved {moved}  tilt {r['tilt_deg']:.0f}  limited {limits or '-'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
