"""DemoDiffusion assist run beside the control loop: one refinement per chunk, not per tick.

Refining a chunk costs round(S k) denoising steps of the policy (k = 0.2, S = 20: four
UNet passes, about 45 ms on one torch thread here), most of a 66.7 ms control period.
Run inside every tick, it stretches the ticks and the loop falls below 15 Hz. Instead
the controller hands each retargeted chunk (H actions toward the operator's target,
from the robot's joints at that tick) to `AssistPlanner.submit`, which refines it in a
worker thread while the loop keeps ticking; a chunk submitted while one is in work is
skipped. Tick n sends action n - n0 of the newest refined chunk, refined from tick
n0's observation: the policy's plan for that tick, as a rollout executes a chunk open
loop. A chunk serves at most H ticks; an engagement never uses a chunk refined before
it began (`reset`).

Units: actions as DROID (rad/s, gripper closing in [0, 1]); times in seconds.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import torch

from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.refine import refine
from demodiffusion_core.teleop.worker import BackgroundJob


@dataclass(frozen=True, eq=False)
class RefinedChunk:
    """One refined chunk.

    Attributes:
        tick: the controller tick whose observation and target it was refined from.
        input_time: capture time of the operator input it follows (s).
        retargeted: (H, 8) the chunk toward the target.
        refined: (H, 8) after refinement.
        seconds: wall time of the refinement.
        engagement: which engagement it belongs to (`AssistPlanner.reset` counts them).
    """

    tick: int
    input_time: float
    retargeted: np.ndarray
    refined: np.ndarray
    seconds: float
    engagement: int


class AssistPlanner:
    """See the module docstring.

    Args:
        policy: the pre-trained policy.
        prompt: the instruction it is conditioned on.
        noise_level: k = s*/S in (0, 1].
        generator: the noise's torch generator (used by the worker only).
    """

    def __init__(self, policy: DiffusionPolicy, prompt: str, noise_level: float, generator: torch.Generator) -> None:
        self.policy = policy
        self.prompt = prompt
        self.noise_level = noise_level
        self.generator = generator
        self.horizon = policy.config.horizon
        self._job = BackgroundJob("teleop-assist")
        self._lock = threading.Lock()
        self._latest: RefinedChunk | None = None
        self._engagement = 0

    def reset(self) -> None:
        """A new engagement: chunks refined before it (or in work now) are not used."""
        with self._lock:
            self._engagement += 1
            self._latest = None

    def submit(self, tick: int, history: np.ndarray, retargeted: np.ndarray, input_time: float) -> bool:
        """Refine `retargeted` (H, 8), planned at `tick` from the observation features
        `history` (n_obs_steps, obs_dim), in the worker; False while one is in work."""
        with self._lock:
            engagement = self._engagement
        history, retargeted = np.array(history), np.array(retargeted)

        def job() -> None:
            start = time.perf_counter()
            refined = refine(self.policy, history, self.prompt, retargeted, self.noise_level, self.generator)
            chunk = RefinedChunk(tick, input_time, retargeted, refined, time.perf_counter() - start, engagement)
            with self._lock:
                if chunk.engagement == self._engagement:
                    self._latest = chunk

        return self._job.submit(job)

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the chunk in work at most `timeout` s (None: until done); True when idle."""
        return self._job.wait(timeout)

    def usable(self, tick: int) -> RefinedChunk | None:
        """The newest chunk of this engagement that still covers `tick`, or None."""
        with self._lock:
            chunk = self._latest
        if chunk is None or not 0 <= tick - chunk.tick < self.horizon:
            return None
        return chunk

    def close(self) -> None:
        self._job.close()
