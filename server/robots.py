"""The robots the service can move, who holds each one, and the e-stop.

One `RobotRegistry` per service (`StudioService.robots`). Every session that moves a
robot (a rollout, a replay on the robot, teleoperation) takes the robot's lease
first and drives it only through its safety layer
(`demodiffusion_core.robot.safety.SafetyLayer`):

    with service.robots.lease("sim", holder="teleop: browser tab 3") as lease:
        env = TaskEnv(...)                 # the simulator: the session builds its scene
        lease.attach(env.robot.safety)     # the e-stop now reaches it
        ...  env.step(action)  ...         # EmergencyStopError once the e-stop is hit

    with service.robots.lease("franka", holder="rollout rollout-...") as lease:
        robot = lease.robot()              # the connected arm (connects on first use),
        ...  robot.step(action)  ...       # already attached: every command passes its layer

- `lease(name, holder)`: `ConflictError` (HTTP 409) naming the current holder when
  another session holds the robot, or when the robot is e-stopped; `NotFoundError`
  (404) for a robot that does not exist. The lease is released when the `with`
  block ends (or by `lease.release()`); attached layers are detached then.
- `estop(reason)`: engages the e-stop of every attached safety layer at once (any
  thread; their next step sends zero velocity and raises `EmergencyStopError`, and a
  real arm's motion is stopped immediately) and latches every robot: new leases are
  refused until `release_estop(name)`. Returns what was stopped.
- `names()`, `status()`: which robots exist ("sim" always, "franka" when the service
  was given a Franka connection) and their state (free / held by whom / e-stopped).
- `recover(name)`: explicit error recovery of a connected real robot (nothing
  recovers by itself).
- `close()`: stops every attached robot and disconnects the real ones (service
  shutdown, Ctrl-C).

The REST routes: `GET /api/robots`, `POST /api/robot/stop`, `POST /api/robot/release`,
`POST /api/robot/recover`.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any, Callable

from demodiffusion_core.robot.franka import NO_OBJECT_STATE, REAL_ROBOT_METHODS
from demodiffusion_core.robot.safety import SafetyLayer, find_safety_layer
from server.errors import ConflictError, NotFoundError
from server.storage import now_iso

SIM = "sim"
FRANKA = "franka"


@dataclass(frozen=True)
class RobotSpec:
    """A robot the service can move.

    Attributes:
        name: its name in the API ("sim", "franka").
        real: True for hardware (a rollout asks for confirmation first; no object state).
        description: one line for the UI, e.g. "Franka FR3 at 172.16.0.2".
        connect: for a real robot, makes the connected environment (its `safety`
            layer attached); None for the simulator, whose scene each session builds.
    """

    name: str
    real: bool
    description: str
    connect: Callable[[], Any] | None = None


@dataclass
class _Entry:
    spec: RobotSpec
    holder: str | None = None
    since: str | None = None
    estop_reason: str | None = None
    estopped_at: str | None = None
    layers: list[SafetyLayer] = field(default_factory=list)
    connected: Any = None


class Lease:
    """One session's hold on one robot (see the module docstring)."""

    def __init__(self, registry: "RobotRegistry", name: str, holder: str) -> None:
        self._registry, self.name, self.holder = registry, name, holder
        self._released = False

    def attach(self, layer_or_env: Any) -> SafetyLayer:
        """Put a safety layer (or an environment that has one) under this lease, so
        that the e-stop reaches it; returns the layer."""
        return self._registry._attach(self, find_safety_layer(layer_or_env))

    def robot(self) -> Any:
        """The connected real robot (connecting on first use), attached to this lease."""
        return self._registry._robot(self)

    def release(self) -> None:
        if not self._released:
            self._released = True
            self._registry._release(self)

    def __enter__(self) -> "Lease":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.release()


class RobotRegistry:
    """Which robots exist, who holds each, and the e-stop. Thread-safe."""

    def __init__(self, specs: tuple[RobotSpec, ...] = ()) -> None:
        all_specs = (RobotSpec(SIM, real=False, description="simulated Panda (MuJoCo)"),) + tuple(specs)
        self._entries = {s.name: _Entry(s) for s in all_specs}
        if len(self._entries) != len(all_specs):
            raise ValueError(f"robot names must be unique, got {[s.name for s in all_specs]}")
        self._lock = threading.Lock()

    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def spec(self, name: str) -> RobotSpec:
        return self._entry(name).spec

    def status(self) -> list[dict]:
        """JSON-ready state of every robot: name, real, description, holder, since,
        estopped, estop_reason, estopped_at."""
        with self._lock:
            return [{"name": e.spec.name, "real": e.spec.real, "description": e.spec.description,
                     "holder": e.holder, "since": e.since, "estopped": e.estop_reason is not None,
                     "estop_reason": e.estop_reason, "estopped_at": e.estopped_at} for e in self._entries.values()]

    def check_available(self, name: str) -> None:
        """Raise ConflictError now if `name` is held or e-stopped (a fast check before queueing)."""
        entry = self._entry(name)
        with self._lock:
            self._refuse_if_busy(entry)

    def lease(self, name: str, holder: str) -> Lease:
        entry = self._entry(name)
        with self._lock:
            self._refuse_if_busy(entry)
            entry.holder, entry.since = holder, now_iso()
        return Lease(self, name, holder)

    def estop(self, reason: str = "e-stop") -> dict:
        """Stop every attached robot now and latch every robot (see the module docstring).

        Returns:
            {"stopped": names of robots whose sessions were moving them, "latched": all names}.
        """
        with self._lock:
            at = now_iso()
            layers: list[SafetyLayer] = []
            for entry in self._entries.values():
                entry.estop_reason, entry.estopped_at = reason, at
                layers.extend(self._layers(entry))
            stopped = [e.spec.name for e in self._entries.values() if e.holder is not None]
        for layer in layers:  # outside the lock: a halt may take a few ms on hardware
            layer.estop(reason)
        return {"stopped": stopped, "latched": list(self._entries)}

    def release_estop(self, name: str) -> None:
        """Release the e-stop latch of one robot (and of its attached layers)."""
        entry = self._entry(name)
        with self._lock:
            entry.estop_reason = entry.estopped_at = None
            layers = self._layers(entry)
        for layer in layers:
            layer.release_estop()

    def recover(self, name: str) -> None:
        """Explicit error recovery of a connected real robot (after a reflex or a fault)."""
        entry = self._entry(name)
        with self._lock:
            robot = entry.connected
        if robot is None:
            raise ConflictError(f"robot {name!r} is not connected (the simulator has nothing to recover)")
        try:
            robot.recover()
        except RuntimeError as exc:  # RobotFaultError: the robot refused
            raise ConflictError(str(exc)) from exc

    def close(self) -> None:
        """Stop every attached robot and disconnect the real ones."""
        self.estop("service shut down")
        with self._lock:
            connected = [(e, e.connected) for e in self._entries.values() if e.connected is not None]
            for entry, _ in connected:
                entry.connected = None
        for _, robot in connected:
            robot.close()

    # ------------------------------------------------------------------ internals

    def _entry(self, name: str) -> _Entry:
        try:
            return self._entries[name]
        except KeyError:
            raise NotFoundError(f"robot {name!r} does not exist here; robots: {', '.join(self._entries)}"
                                + ("" if FRANKA in self._entries else
                                   " (start the studio with --robot franka --robot-ip IP for a real Franka)")) from None

    @staticmethod
    def _layers(entry: _Entry) -> list[SafetyLayer]:
        """The attached layers, and a connected real robot's even when no one holds it."""
        layers = list(entry.layers)
        if entry.connected is not None and find_safety_layer(entry.connected) not in layers:
            layers.append(find_safety_layer(entry.connected))
        return layers

    @staticmethod
    def _refuse_if_busy(entry: _Entry) -> None:
        if entry.estop_reason is not None:
            raise ConflictError(f"robot {entry.spec.name!r} is e-stopped ({entry.estop_reason}, at {entry.estopped_at}); "
                                "release it first (POST /api/robot/release)")
        if entry.holder is not None:
            raise ConflictError(f"robot {entry.spec.name!r} is held by {entry.holder} since {entry.since}; "
                                "wait for it to finish or stop it (POST /api/robot/stop)")

    def _attach(self, lease: Lease, layer: SafetyLayer) -> SafetyLayer:
        entry = self._entry(lease.name)
        with self._lock:
            if entry.holder != lease.holder:
                raise ConflictError(f"robot {lease.name!r}: the lease of {lease.holder} was released")
            if layer not in entry.layers:
                entry.layers.append(layer)
            reason = entry.estop_reason
        if reason is not None:  # stopped while the session was starting
            layer.estop(reason)
        return layer

    def _robot(self, lease: Lease) -> Any:
        entry = self._entry(lease.name)
        if entry.spec.connect is None:
            raise ConflictError(f"robot {lease.name!r} has no connection of its own: the session builds its environment "
                                "and attaches its safety layer (lease.attach)")
        with self._lock:
            robot = entry.connected
        if robot is None:
            robot = entry.spec.connect()
            with self._lock:
                entry.connected = robot
        self._attach(lease, robot)
        return robot

    def _release(self, lease: Lease) -> None:
        entry = self._entry(lease.name)
        with self._lock:
            if entry.holder == lease.holder:
                entry.holder = entry.since = None
                entry.layers.clear()


def check_rollout(registry: RobotRegistry, robot: str, method: str, confirmed: bool) -> None:
    """Refuse at once a rollout that cannot run on `robot`: an unknown robot (404), a
    held or e-stopped one (409), a policy method on a real robot (422: no object state),
    a real-robot rollout not confirmed by the operator (409)."""
    from demodiffusion_core.errors import ValidationError

    spec = registry.spec(robot)
    if spec.real and method not in REAL_ROBOT_METHODS:
        raise ValidationError(f"method {method!r} on the real robot {robot!r}: {NO_OBJECT_STATE}")
    if spec.real and not confirmed:
        raise ConflictError(f"a rollout on the real robot {robot!r} ({spec.description}) moves it to the demo's start "
                            "and along the demo: confirm that the workspace is clear (confirmed: true)")
    registry.check_available(robot)


def session_environment(lease: Lease, task: str, layout: dict, start_q: Any = None) -> tuple[Any, bool]:
    """The environment a session on the leased robot runs the executor on, attached to
    the lease, and whether the session must close it (the simulator's scene: yes; a
    real robot stays connected in the registry).

    For a real robot, `start_q` (7,) is the confirmed start configuration: its reset
    moves there slowly (the operator confirmed the rollout)."""
    if lease.name == SIM:
        from demodiffusion_core.sim.task import TaskEnv, layout_from_dict
        from demodiffusion_core.sim.tasks import make_task

        env = TaskEnv(make_task(task), layout_from_dict(layout))
        lease.attach(env)
        return env, True
    from demodiffusion_core.sim.tasks import make_task

    robot = lease.robot()
    robot.begin_session(prompt=make_task(task).prompt, confirmed_start=start_q)
    return robot, False


def franka_spec(ip: str, **settings: Any) -> RobotSpec:
    """The registry entry of a Franka at `ip` (connects on first use; `settings` are
    `FrankaConfig` fields, e.g. table_z)."""
    from demodiffusion_core.robot.franka import FrankaConfig, FrankaRobot

    config = FrankaConfig(ip, **settings)
    return RobotSpec(FRANKA, real=True, description=f"Franka at {ip}", connect=lambda: FrankaRobot(config))
