"""Recording a teleop session as an episode: an MCAP log and the robot dataset arrays.

`EpisodeRecorder.on_step` (the teleop loop's `on_step`) records every control period:
- the MCAP log, with the rollout schemas (`logs.rollout_log`): /joint_states, /tf,
  /action, /plan (one re-plan per step: the chunk toward the target and, with
  assist, its refinement, from this step on), /scene/paths, /result at the end; the "rollout" metadata
  record names the method (kinematic, or demodiffusion with assist), k, the task and
  the episode id, and its extras say `source=teleop`, the mode and the robot. It is
  streamed (small chunks flushed every second): a crash leaves a file readable up to
  its last chunk;
- the dataset arrays (`teleop.episode`), rewritten atomically every `save_every_s`
  seconds and at the end, so a session cut short keeps what it recorded.
Units: seconds, radians, metres; the episode clock is the robot's (sim time).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demodiffusion_core.logs.mcap_io import scene_entity
from demodiffusion_core.logs.rollout_log import (
    BASE_FRAME,
    PATH_EXECUTED,
    RolloutLogger,
    RolloutMetadata,
    _line,
)
from demodiffusion_core.robot.interface import EnvObservation
from demodiffusion_core.robot.model import PandaModel
from demodiffusion_core.rollout import ReplanRecord
from demodiffusion_core.teleop.episode import episode_arrays, save_arrays
from demodiffusion_core.teleop.loop import TeleopStep

MCAP_NAME = "episode.mcap"
ARRAYS_NAME = "episode.npz"
#: While recording, /scene/paths carries the last this many executed TCP points.
PATH_WINDOW = 300


@dataclass(frozen=True)
class EpisodeInfo:
    """What the episode is.

    Attributes:
        episode_id: its id in the store (also the MCAP's demo_id field).
        task, prompt: the task and instruction.
        layout_json: the scene layout (`sim.task.layout_to_dict`) as JSON ("{}" if none).
        mode: "gizmo" or "hand".
        robot: the robot's name.
        noise_level: assist k (0: none).
        policy_hash: the assist policy's checkpoint hash ("" without assist).
        rate_hz: control rate.
    """

    episode_id: str
    task: str
    prompt: str
    layout_json: str
    mode: str
    robot: str
    noise_level: float = 0.0
    policy_hash: str = ""
    rate_hz: float = 15.0


class _TeleopLogger(RolloutLogger):
    """The rollout logger with one re-plan per step: the executed path it redraws at
    each re-plan is bounded (`PATH_WINDOW`) while recording, complete at the end."""

    _complete_path = False

    def _executed_entity(self, ns: int) -> dict:
        points = np.asarray(self._executed_path) if self._executed_path else np.zeros((0, 3))
        if not self._complete_path:
            points = points[-PATH_WINDOW:]
        return scene_entity(PATH_EXECUTED, ns, BASE_FRAME, lines=[_line(points, (1.0, 0.1, 0.1, 1.0))],
                            metadata={"what": "the TCP path executed" + ("" if self._complete_path else " (recent)")})

    def finish_session(self, success: bool, steps: int, seconds: float) -> None:
        """The /result of the session and the "result" record; closes the file."""
        self._complete_path = True
        self.finish(_Outcome(success, steps, steps, seconds))


@dataclass(frozen=True)
class _Outcome:
    """What `RolloutLogger.finish` reads of an episode (success, steps, replans, seconds)."""

    success: bool
    steps: int
    replan_count: int
    seconds: float

    @property
    def replans(self) -> range:
        return range(self.replan_count)


class EpisodeRecorder:
    """See the module docstring.

    Args:
        folder: the episode's folder (created); holds episode.mcap and episode.npz.
        info: what the episode is.
        first_obs: the robot's observation when the session starts.
        save_every_s: how often the dataset arrays are rewritten (wall clock).
    """

    def __init__(self, folder: Path, info: EpisodeInfo, first_obs: EnvObservation, *, save_every_s: float = 2.0) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.info = info
        self.save_every_s = save_every_s
        method = "demodiffusion" if 0 < info.noise_level < 1 else ("policy" if info.noise_level == 1 else "kinematic")
        metadata = RolloutMetadata(method, info.noise_level, 0, info.task, info.episode_id, info.policy_hash,
                                   horizon=10, open_loop=1,
                                   extra=(("source", "teleop"), ("mode", info.mode), ("robot", info.robot)))
        self._logger = _TeleopLogger(self.folder / MCAP_NAME, metadata=metadata, model=PandaModel())
        self._logger.on_step(first_obs)
        self._steps: dict[str, list] = {k: [] for k in ("q", "dq", "gripper_opening", "tcp_pose", "object_state",
                                                        "actions", "timestamps")}
        self._t0 = getattr(first_obs.robot, "time", None)
        self._wall0 = time.perf_counter()
        self._saved_at = time.perf_counter()
        self.steps = 0
        self.closed = False

    def on_step(self, step: TeleopStep) -> None:
        cmd = step.command
        record = ReplanRecord(step.index, step.before, cmd.retargeted, cmd.refined, cmd.action[None], cmd.plan_seconds)
        self._logger.on_replan(record)
        self._logger.on_step(step.after)
        r = step.before.robot
        for key, value in (("q", r.q), ("dq", r.dq), ("gripper_opening", r.gripper_opening), ("tcp_pose", r.tcp_pose),
                           ("object_state", step.before.object_state), ("actions", cmd.action),
                           ("timestamps", self._time(step.before, step.index))):
            self._steps[key].append(np.array(value, dtype=np.float64))
        self.steps += 1
        if time.perf_counter() - self._saved_at >= self.save_every_s:
            self.save()

    def _time(self, obs: EnvObservation, index: int) -> float:
        t = getattr(obs.robot, "time", None)
        if t is None or self._t0 is None:
            return index / self.info.rate_hz
        return float(t) - float(self._t0)

    def arrays(self, label: str = "") -> dict[str, np.ndarray]:
        i = self.info
        return episode_arrays(self._steps, rate_hz=i.rate_hz, task=i.task, prompt=i.prompt, layout_json=i.layout_json,
                              mode=i.mode, label=label)

    def save(self) -> Path:
        """Rewrite episode.npz with every step so far (atomic)."""
        self._saved_at = time.perf_counter()
        return save_arrays(self.folder / ARRAYS_NAME, self.arrays())

    def finish(self, success: bool) -> dict:
        """Close the log with its result, write the arrays; returns {steps, seconds, success}."""
        seconds = time.perf_counter() - self._wall0
        if not self.closed:
            self.closed = True
            self.save()
            self._logger.finish_session(bool(success), self.steps, seconds)
        return {"steps": self.steps, "seconds": seconds, "success": bool(success)}

    def close(self, error: BaseException | None = None) -> None:
        """Close without a result (the session failed): arrays saved, the error recorded."""
        if not self.closed:
            self.closed = True
            self.save()
            self._logger.close(error)
