"""Teleoperation sessions behind `/api/teleop` and the studio's teleop panel.

`TeleopManager.start(request)` takes the robot's lease (`server.robots`: a second
session on a held robot is a 409 naming the holder), builds the robot's environment
through `session_environment` (for the simulator: the task's nominal scene, its arm
behind the safety layer, attached to the lease so the e-stop reaches it), resets it
to the ready posture, and runs a `TeleopLoop` at 15 Hz in a thread:

- mode "gizmo": targets come from `target(...)` (the studio gizmo, or REST clients:
  a stream of targets is the held clutch; when they stop for 0.5 s the dead-man stop
  brings zero velocity);
- mode "hand": the live hand drives the targets, pipelined beside the loop
  (`HandTeleop(budget_s=...)`: slow estimation lowers how often the hand is sampled,
  not the control rate). With a rig (`rig_id`) its cameras are opened
  (`camera_sources`) and MediaPipe runs per view in video mode (`LIVE_MEDIAPIPE`:
  one hand, the lite landmark model; views in parallel threads); on the
  simulator without a rig, the simulated capture rig watches a synthetic operator
  performing the task (synthetic estimator). The clutch is the operator's
  (`clutch(...)`, the panel's button); a lost hand lets the dead-man stop act. The
  synthetic operator rests at the robot's ready pose until the clutch is first
  pressed, then performs the task.

Every session records an episode (`server.episodes`): MCAP with the rollout schemas
and the robot dataset arrays. `stop` ends the session, writes the result (the
simulator's task check) and releases the robot. The e-stop (`RobotRegistry.estop`)
makes the safety layer refuse the next step: the session ends "estopped" and its
episode is kept. A session with no operator input for `idle_stop_s` is stopped (a
closed browser tab does not hold the robot forever; nothing recorded is lost).
Sessions that ended stay readable (`get`) until `MAX_ENDED` newer ones have ended.
"""
from __future__ import annotations

import json
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.robot.model import HOME_Q
from demodiffusion_core.teleop.controller import OperatorInput, TeleopConfig, TeleopController
from demodiffusion_core.teleop.hand import HandTeleop
from demodiffusion_core.teleop.loop import TeleopLoop, TeleopStep
from demodiffusion_core.teleop.recorder import EpisodeInfo as RecordedEpisode
from demodiffusion_core.teleop.recorder import EpisodeRecorder
from server.episodes import EpisodeStore
from server.errors import ConflictError, NotFoundError
from server.robots import RobotRegistry, session_environment
from server.schemas import ID_PATTERN
from server.storage import now_iso

TeleopMode = Literal["gizmo", "hand"]
#: Ended sessions kept for GET /api/teleop/{id}.
MAX_ENDED = 32
#: `stop()` waits at most this long for a session another thread is ending (seconds).
FINISH_TIMEOUT_S = 30.0
ID_PREFIX = "tele"


class TeleopRequest(BaseModel):
    """POST /api/teleop."""

    model_config = ConfigDict(extra="forbid")
    mode: TeleopMode = Field(description="gizmo: TCP targets from the studio gizmo or REST; hand: a live tracked hand")
    robot: str = Field("sim", max_length=40, description="the robot to drive (GET /api/robots)")
    task: str = Field(max_length=100, description="the task (scene, prompt, episode label)")
    prompt: str | None = Field(None, max_length=500, description="instruction; default the task's")
    rig_id: str | None = Field(None, pattern=ID_PATTERN, description="hand mode: the rig whose cameras track the hand "
                               "(none on the simulator: the simulated rig watches a synthetic operator)")
    noise_level: float = Field(0.0, ge=0.0, le=1.0, description="DemoDiffusion assist k: the live retargeted chunk is "
                               "refined at this noise level before it is sent (0: off)")
    seed: int = Field(0, ge=0, le=2**31 - 1, description="seed of the synthetic operator and of the assist's noise")


class TeleopTarget(BaseModel):
    """POST /api/teleop/{id}/target: one operator target (a stream of them holds the clutch)."""

    model_config = ConfigDict(extra="forbid")
    tcp_pose: list[list[float]] = Field(description="4x4 TCP pose in the robot base frame (rows), metres; "
                                        "the rotation must be orthonormal")
    gripper: float = Field(0.0, ge=0.0, le=1.0, description="gripper closing: 0 open, 1 closed")


class TeleopClutch(BaseModel):
    model_config = ConfigDict(extra="forbid")
    held: bool


class TeleopCreated(BaseModel):
    session_id: str
    episode_id: str


class TeleopInfo(BaseModel):
    session_id: str
    episode_id: str
    mode: TeleopMode
    robot: str
    task: str
    prompt: str
    noise_level: float
    state: str = Field(description="idle, refused, ramping, engaged, deadman, estopped, stopped")
    message: str
    active: bool = Field(description="the session is running (false once it has stopped or been e-stopped and its "
                                     "episode is stored)")
    clutch: bool = Field(description="hand mode: the operator holds the clutch; gizmo: targets are arriving")
    tcp_pose: list[list[float]] = Field(description="the robot's TCP pose (4x4), robot base frame")
    q: list[float] = Field(description="arm joints, rad")
    gripper_opening: float = Field(description="in [0, 1], 1 = open")
    target: list[list[float]] | None = Field(None, description="the last operator target (4x4)")
    steps: int
    started_at: str
    latency_ms_p50: float | None = Field(None, description="input (capture) to command sent, median of the last 100")
    plan_ms_mean: float | None = Field(None, description="IK + chunk + refinement per tick, mean of the last 100")
    hand_frames: int | None = None
    hand_tracked: int | None = None
    hand_keypoints: list[list[float] | None] | None = Field(
        None, description="hand mode: the live triangulated, filtered hand (21 keypoints [x, y, z], metres, robot "
        "base frame; null where not valid) of the newest capture; null with no hand yet")
    hand_time: float | None = Field(None, description="capture time of hand_keypoints, seconds on the loop's clock")
    error: str | None = None


@dataclass(eq=False)
class _Session:
    id: str
    episode_id: str
    request: TeleopRequest
    prompt: str
    lease: Any
    env: Any
    close_env: bool
    controller: TeleopController
    loop: TeleopLoop | None = None
    recorder: EpisodeRecorder | None = None
    hand: HandTeleop | None = None
    closers: list[Callable[[], None]] = field(default_factory=list)
    on_clutch: Callable[[], None] | None = None
    started_at: str = field(default_factory=now_iso)
    last_input: float = 0.0
    target: np.ndarray | None = None
    latencies: list[float] = field(default_factory=list)
    plan_ms: list[float] = field(default_factory=list)
    #: Set when the session starts ending (refuses operator input; one `_finish` runs).
    ending: bool = False
    #: Set once it has ended: its episode stored and its robot released.
    ended: threading.Event = field(default_factory=threading.Event)
    error: str | None = None
    final: TeleopInfo | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    @property
    def active(self) -> bool:
        """Running, or still ending: false only once `ended` is set."""
        return not self.ended.is_set()


class TeleopManager:
    """See the module docstring.

    Args:
        robots: the robot registry (leases, e-stop).
        episodes: where sessions are recorded.
        get_policy: returns (policy, checkpoint hash) for assist.
        load_rig: rig id -> CameraRig.
        camera_sources: rig -> opened cameras (`capture.live.open_sources`).
        idle_stop_s: a session without operator input this long is stopped.
        clock: the loop's clock.
    """

    def __init__(self, robots: RobotRegistry, episodes: EpisodeStore, *, get_policy: Callable[[], tuple[Any, str]],
                 load_rig: Callable[[str], Any], camera_sources: Callable[[Any], list] | None = None,
                 idle_stop_s: float = 300.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.robots = robots
        self.episodes = episodes
        self._get_policy = get_policy
        self._load_rig = load_rig
        self._camera_sources = camera_sources
        self.idle_stop_s = idle_stop_s
        self.clock = clock
        self._sessions: OrderedDict[str, _Session] = OrderedDict()
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ lifecycle

    def start(self, request: TeleopRequest) -> TeleopCreated:
        from demodiffusion_core.sim.task import layout_to_dict
        from demodiffusion_core.sim.tasks import make_task

        request = TeleopRequest.model_validate(request)
        task = make_task(request.task)  # 422 naming the known tasks
        spec = self.robots.spec(request.robot)  # 404 for an unknown robot
        if spec.real:
            raise ValidationError(f"robot {request.robot!r}: teleoperation drives the simulator only for now "
                                  "(robot: 'sim'); a real arm's session setup is not built yet")
        if request.mode == "hand" and request.rig_id is None and request.robot != "sim":
            raise ValidationError("hand mode on a real robot needs rig_id: the rig whose cameras track the hand")
        policy, policy_hash = (None, "")
        if request.noise_level > 0:
            policy, policy_hash = self._get_policy()
        rig = self._load_rig(request.rig_id) if request.rig_id else None
        session_id = f"{ID_PREFIX}-{uuid.uuid4().hex[:12]}"
        prompt = request.prompt or task.prompt
        layout = layout_to_dict(task.nominal_layout())
        lease = self.robots.lease(request.robot, f"teleop {session_id} ({request.mode})")  # 409 when held
        env = None
        close_env = False
        session: _Session | None = None
        try:
            env, close_env = session_environment(lease, request.task, layout)
            obs = env.reset(HOME_Q)
            config = TeleopConfig(noise_level=request.noise_level, seed=request.seed,
                                  horizon=policy.config.horizon if policy is not None else 10)
            controller = TeleopController(config, IKSolver(), policy, prompt)
            episode_id, folder = self.episodes.create(session_id=session_id, mode=request.mode, robot=request.robot,
                                                      task=request.task, prompt=prompt, noise_level=request.noise_level)
            session = _Session(session_id, episode_id, request, prompt, lease, env, close_env, controller,
                               last_input=self.clock())
            session.recorder = EpisodeRecorder(folder, RecordedEpisode(
                episode_id, request.task, prompt, json.dumps(layout), request.mode, request.robot, request.noise_level,
                policy_hash, config.rate_hz), obs)
            before_tick = None
            if request.mode == "hand":
                session.hand = self._hand(request, rig, controller, session)
                before_tick = session.hand.tick
            session.loop = TeleopLoop(env, controller, obs, before_tick=before_tick,
                                      on_step=lambda step, s=session: self._on_step(s, step),
                                      on_error=lambda exc, s=session: self._on_error(s, exc), clock=self.clock)
            controller.warm_up(obs)  # the policy's first call is slow: before the loop, not in it
            with self._lock:
                self._sessions[session_id] = session
            session.loop.start()
        except BaseException:
            if session is not None:
                self._finish(session, "failed", "the session failed to start")
            else:
                if env is not None and close_env:
                    env.close()
                lease.release()
            raise
        return TeleopCreated(session_id=session_id, episode_id=session.episode_id)

    def _hand(self, request: TeleopRequest, rig: Any, controller: TeleopController, session: _Session) -> HandTeleop:
        from demodiffusion_core.teleop.hand import CameraHandSource, ImageViews, LiveHandTracker

        from demodiffusion_core.teleop.hand import LIVE_MEDIAPIPE, PIPELINE_BUDGET_FRACTION

        budget = PIPELINE_BUDGET_FRACTION / controller.config.rate_hz
        if rig is None:  # the simulator: its capture rig watches a synthetic operator
            from demodiffusion_core.sim.operator import SimulatedHandCameras, SyntheticOperator

            operator = SyntheticOperator.for_task(request.task, request.seed)
            cams = SimulatedHandCameras(operator, rng=np.random.default_rng(request.seed), start_on_first_read=False)
            session.on_clutch = lambda: cams.begin(self.clock())  # it performs once the clutch is pressed
            hand = HandTeleop(cams, LiveHandTracker(cams.rig, operator.retarget_params()), controller,
                              budget_s=budget, clock=self.clock)
            session.closers.append(hand.close)
            return hand
        from demodiffusion_core.capture.live import open_sources
        from demodiffusion_core.hand.estimators.mediapipe import MediaPipeEstimator

        sources = (self._camera_sources or open_sources)(rig)
        views = ImageViews(MediaPipeEstimator(LIVE_MEDIAPIPE), [s.name for s in sources]).__enter__()
        source = CameraHandSource(sources, views, self.clock)
        hand = HandTeleop(source, LiveHandTracker(rig), controller, budget_s=budget, clock=self.clock)
        # the pipeline's worker ends before the cameras and graphs it reads from close
        session.closers += [hand.close, source.close, lambda: views.__exit__(None, None, None)]
        return hand

    def stop(self, session_id: str) -> TeleopInfo:
        """End the session: zero velocity, the episode written, the robot released."""
        session = self._session(session_id)
        self._finish(session, "finished", None)
        session.ended.wait(FINISH_TIMEOUT_S)  # another thread may be ending it (e-stop, idle stop)
        return self.get(session_id)

    def close(self) -> None:
        """Stop every running session (service shutdown)."""
        with self._lock:
            running = [s for s in self._sessions.values() if s.active]
        for s in running:
            self._finish(s, "finished", None)
            s.ended.wait(FINISH_TIMEOUT_S)

    # ------------------------------------------------------------------ operator input

    def target(self, session_id: str, target: TeleopTarget) -> TeleopInfo:
        """One gizmo target: the clutch is held while targets keep arriving."""
        target = TeleopTarget.model_validate(target)
        session = self._running(session_id)
        if session.request.mode != "gizmo":
            raise ConflictError(f"session {session_id} is in hand mode: the tracked hand sets its targets; "
                                "start a gizmo session to send targets")
        now = self.clock()
        inp = OperatorInput(np.asarray(target.tcp_pose, dtype=np.float64), target.gripper, now)  # 422 for bad poses
        session.controller.push(inp)
        with session.lock:
            session.last_input, session.target = now, inp.tcp_pose
        return self.get(session_id)

    def release(self, session_id: str) -> TeleopInfo:
        """Gizmo: the operator let go of the clutch (the robot holds still at once)."""
        session = self._running(session_id)
        session.controller.release()
        if session.hand is not None:
            session.hand.set_clutch(False)
        return self.get(session_id)

    def clutch(self, session_id: str, held: bool) -> TeleopInfo:
        """Hold or release the clutch (hand mode; in gizmo mode releasing is `release`)."""
        session = self._running(session_id)
        if session.hand is not None:
            session.hand.set_clutch(held)
            if held and session.on_clutch is not None:
                session.on_clutch()
            with session.lock:
                session.last_input = self.clock()
        elif not held:
            session.controller.release()
        return self.get(session_id)

    # ------------------------------------------------------------------ state

    def get(self, session_id: str) -> TeleopInfo:
        session = self._session(session_id)
        if session.final is not None:
            return session.final
        return self._info(session)

    def list(self) -> list[TeleopInfo]:
        with self._lock:
            sessions = list(self._sessions.values())
        return [self.get(s.id) for s in sessions]

    def active_session(self) -> TeleopInfo | None:
        """The running session, if any (the studio shows it)."""
        with self._lock:
            running = [s for s in self._sessions.values() if s.active]
        return self._info(running[-1]) if running else None

    def _info(self, s: _Session) -> TeleopInfo:
        loop = s.loop
        obs = loop.obs if loop is not None else None
        with s.lock:
            lat = sorted(s.latencies[-100:])
            plan = s.plan_ms[-100:]
            target = None if s.target is None else s.target.tolist()
            error = s.error
            active = s.active
        hand = s.hand
        tracked = hand.last if hand is not None else None
        keypoints = None
        if tracked is not None and active:
            keypoints = [p.tolist() if np.isfinite(p).all() else None for p in np.asarray(tracked.keypoints)]
        clutch = hand.clutch if hand is not None else (s.controller.state in ("ramping", "engaged"))
        return TeleopInfo(
            session_id=s.id, episode_id=s.episode_id, mode=s.request.mode, robot=s.request.robot, task=s.request.task,
            prompt=s.prompt, noise_level=s.request.noise_level, state=s.controller.state,
            message=error or s.controller.message, active=active, clutch=clutch,
            tcp_pose=np.asarray(obs.robot.tcp_pose).tolist() if obs is not None else np.eye(4).tolist(),
            q=np.asarray(obs.robot.q).tolist() if obs is not None else [0.0] * 7,
            gripper_opening=float(obs.robot.gripper_opening) if obs is not None else 1.0,
            target=target, steps=loop.steps if loop is not None else 0, started_at=s.started_at,
            latency_ms_p50=1e3 * lat[len(lat) // 2] if lat else None,
            plan_ms_mean=float(np.mean(plan)) if plan else None,
            hand_frames=hand.frames if hand is not None else None, hand_tracked=hand.tracked if hand is not None else None,
            hand_keypoints=keypoints, hand_time=tracked.time if keypoints is not None else None, error=error)

    # ------------------------------------------------------------------ internals

    def _session(self, session_id: str) -> _Session:
        if not isinstance(session_id, str) or not session_id.startswith(f"{ID_PREFIX}-"):
            raise NotFoundError(f"teleop session {str(session_id)[:60]!r} does not exist (ids look like 'tele-0123456789ab')")
        with self._lock:
            session = self._sessions.get(session_id)
        if session is None:
            raise NotFoundError(f"teleop session {session_id} does not exist (or ended long ago)")
        return session

    def _running(self, session_id: str) -> _Session:
        session = self._session(session_id)
        if session.ending:
            raise ConflictError(f"teleop session {session_id} has ended ({session.controller.state}); start a new one")
        return session

    def _on_step(self, s: _Session, step: TeleopStep) -> None:
        s.recorder.on_step(step)
        with s.lock:
            if step.latency_s is not None:
                s.latencies.append(step.latency_s)
                del s.latencies[:-200]
            s.plan_ms.append(1e3 * step.command.plan_seconds)
            del s.plan_ms[:-200]
            if s.hand is not None and s.hand.last is not None and s.hand.last.tcp_pose is not None:
                s.target = s.hand.last.tcp_pose
                if s.hand.clutch:
                    s.last_input = step.sent_time
            idle = step.sent_time - s.last_input
        if idle > self.idle_stop_s and not s.ending:
            s.error = f"stopped after {idle:.0f} s without operator input (the episode is kept)"
            threading.Thread(target=self._finish, args=(s, "finished", s.error), daemon=True).start()

    def _on_error(self, s: _Session, exc: BaseException) -> None:
        from demodiffusion_core.robot.safety import EmergencyStopError

        estop = isinstance(exc, EmergencyStopError)
        with s.lock:
            s.error = f"e-stop: {exc}" if estop else f"{type(exc).__name__}: {exc}"
        threading.Thread(target=self._finish, args=(s, "finished" if estop else "failed", s.error), daemon=True).start()

    def _finish(self, s: _Session, state: str, error: str | None) -> None:
        with s.lock:
            if s.ending:
                return
            s.ending = True
        try:
            if s.loop is not None:
                s.loop.stop()
            s.controller.close()
            for close in s.closers:
                close()
            success = None
            try:
                success = bool(s.env.success()) if s.env is not None and not self.robots.spec(s.request.robot).real else None
            except Exception:  # noqa: BLE001 - a broken scene has no verdict
                success = None
            summary = {"steps": 0, "seconds": 0.0}
            if s.recorder is not None:
                summary = (s.recorder.finish(bool(success)) if state == "finished"
                           else (s.recorder.close(RuntimeError(error or state)) or {"steps": s.recorder.steps,
                                                                                     "seconds": 0.0}))
            self.episodes.finished(s.episode_id, state=state, steps=summary["steps"], seconds=summary["seconds"],
                                   sim_success=success, error=error)
        finally:
            try:
                if s.env is not None and s.close_env:
                    s.env.close()
                s.lease.release()
            finally:
                # inactive only now: whoever sees active=False finds the episode stored
                # and the robot free for the next session
                s.ended.set()
                s.final = self._info(s)
                with self._lock:
                    ended = [k for k, v in self._sessions.items() if not v.active]
                    for k in ended[:-MAX_ENDED]:
                        del self._sessions[k]
