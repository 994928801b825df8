"""The teleoperation loop: one controller tick and one robot step per control period.

`TeleopLoop` owns the pacing (15 Hz on its clock), calls an optional `before_tick`
(the live hand pipeline: grab the newest frames, track, push a target), asks the
controller for the action, sends it with `env.step`, and reports each period as a
`TeleopStep` (to the episode recorder, the UI). `step_once` runs one period
synchronously (tests, benchmarks); `start` runs periods in a thread until `stop`,
giving each period's tick a deadline (`DEADLINE_FRACTION` of the period after it was
due) until which the controller may wait for the assist's refinement,
which sends one last zero-velocity action. An exception in a period stops the loop,
is kept in `error`, ends the session (no further command is sent) and is passed to
`on_error`; the safety layer's `EmergencyStopError` (the e-stop was pressed: it has
already sent zero velocity) puts the controller in its "estopped" state.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

from demodiffusion_core.robot.interface import EnvObservation, RobotEnvironment
from demodiffusion_core.robot.safety import EmergencyStopError
from demodiffusion_core.teleop.controller import TeleopCommand, TeleopController

#: In a running loop the controller's waits end this far into the period (the rest is
#: for sending the action: `env.step` takes 1-2 ms here). An assist refinement of about
#: 45 ms started after the hand's 10-15 ms then still makes the period it was started in.
DEADLINE_FRACTION = 0.95


@dataclass(frozen=True, eq=False)
class TeleopStep:
    """One control period.

    Attributes:
        index: 0, 1, ... in the session.
        before: the observation the action was computed from.
        command: the controller's decision (action, state, message).
        after: the observation after the step.
        sent_time: clock time when the action was sent, seconds.
        latency_s: sent_time minus the capture time of the input the action follows,
            on the first action that follows that input (None otherwise).
        before_tick_seconds: wall time of `before_tick` (the hand pipeline).
        step_seconds: wall time of `env.step` (the action through the safety layer).
    """

    index: int
    before: EnvObservation
    command: TeleopCommand
    after: EnvObservation
    sent_time: float
    latency_s: float | None
    before_tick_seconds: float = 0.0
    step_seconds: float = 0.0


class TeleopLoop:
    """See the module docstring.

    Args:
        env: the robot (behind its safety layer).
        controller: turns operator inputs into actions.
        first_obs: the robot's observation before the first period.
        before_tick: called with the clock time at the start of each period.
        on_step: called after each period (in the loop's thread).
        on_error: called (in the loop's thread) when a period raised and the loop ended.
        clock: seconds, monotonic; the controller's inputs use the same clock.
        deadline_fraction: how far into a running period the controller may wait
            (None: as long as it needs, each tick then lasts as long as its work).
    """

    def __init__(self, env: RobotEnvironment, controller: TeleopController, first_obs: EnvObservation, *,
                 before_tick: Callable[[float], None] | None = None,
                 on_step: Callable[[TeleopStep], None] | None = None,
                 on_error: Callable[[BaseException], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 deadline_fraction: float | None = DEADLINE_FRACTION) -> None:
        self.env = env
        self.deadline_fraction = deadline_fraction
        self.controller = controller
        self.obs = first_obs
        self.before_tick = before_tick
        self.on_step = on_step
        self.on_error = on_error
        self.clock = clock
        self.steps = 0
        self.error: BaseException | None = None
        self._last_input_time: float | None = None
        self._step_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    @property
    def period(self) -> float:
        return 1.0 / self.controller.config.rate_hz

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def step_once(self, deadline: float | None = None) -> TeleopStep:
        """One period now: before_tick, tick (which may wait until `deadline`, clock
        time; None: as long as it needs), send, report."""
        with self._step_lock:
            t0 = time.perf_counter()
            if self.before_tick is not None:
                self.before_tick(self.clock())
            t1 = time.perf_counter()
            before = self.obs
            command = self.controller.tick(before, self.clock(), deadline)
            sent = self.clock()
            t2 = time.perf_counter()
            after = self.env.step(command.action)
            step_s = time.perf_counter() - t2
            latency = None
            if command.input_time is not None and command.input_time != self._last_input_time:
                latency = sent - command.input_time
                self._last_input_time = command.input_time
            step = TeleopStep(self.steps, before, command, after, sent, latency, t1 - t0, step_s)
            self.obs = after
            self.steps += 1
        if self.on_step is not None:
            self.on_step(step)
        return step

    def start(self) -> None:
        """Run periods in a background thread at the controller's rate."""
        if self._thread is not None:
            raise RuntimeError("the teleop loop was already started")
        self._thread = threading.Thread(target=self._run, name="teleop-loop", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        due = self.clock()
        try:
            while not self._stop.is_set():
                wait = due - self.clock()
                if wait > 0 and self._stop.wait(wait):
                    break
                self.step_once(None if self.deadline_fraction is None else due + self.deadline_fraction * self.period)
                due += self.period
                if self.clock() > due + self.period:  # fell behind: no burst of catch-up steps
                    due = self.clock()
        except BaseException as exc:  # noqa: BLE001 - kept and shown; the loop ends
            self.error = exc
            if isinstance(exc, EmergencyStopError):
                self.controller.estop()
            self.controller.stop()
            if self.on_error is not None:
                self.on_error(exc)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread, then send one zero-velocity action (unless a step failed)."""
        self.controller.stop()
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self.error is None:
            try:
                self.step_once()
            except BaseException as exc:  # noqa: BLE001
                self.error = exc
