"""What a simulated task is, and the environment that runs one episode of it.

A `Task` describes one of the tabletop tasks: its prompt, how its objects are laid out
(nominally, as in the human demo, and randomized around that for evaluation), the
bodies it adds to the scene, the object state the policy observes, its success check
(computed from simulator state) and a scripted expert that plans keyframes from
privileged state.

A `TaskEnv` compiles the scene for one `Layout` and steps it with DROID actions.

Units: metres, radians, seconds; world = robot base frame, z up; the table top is at
z = 0 (`SceneConfig().table.top_z`).
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar, Sequence

import mujoco
import numpy as np

from demodiffusion_core.checks import as_array, check_positive
from demodiffusion_core.errors import ValidationError
from demodiffusion_core.sim.robot import RobotObservation, SimRobot, SimRobotConfig
from demodiffusion_core.sim.scene import SceneAddition, SceneConfig, build_scene

#: Size of `Task.object_state`: target position (3), target orientation quat_wxyz (4),
#: goal position (3; the target's own position where a task has no goal), one
#: articulation angle in radians (0 where a task has none).
OBJECT_STATE_DIM = 11


@dataclass(frozen=True)
class Placement:
    """Where one object starts: position of its reference point (metres) and yaw (rad)."""

    name: str
    pos: tuple[float, float, float]
    yaw: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "pos", tuple(float(v) for v in as_array(f"{self.name}.pos", self.pos, (3,))))
        object.__setattr__(self, "yaw", float(self.yaw))


@dataclass(frozen=True)
class Layout:
    """One episode's scene: the task objects' placements and any distractors.

    Attributes:
        objects: placements of the task's own objects (names the task defines).
        distractors: placements of distractor objects (see `sim.distractors`).
        params: task-specific extras (for example a door's initial angle).
    """

    objects: tuple[Placement, ...]
    distractors: tuple[Placement, ...] = ()
    params: tuple[tuple[str, float], ...] = ()

    def placement(self, name: str) -> Placement:
        for p in self.objects:
            if p.name == name:
                return p
        raise KeyError(f"layout has no object {name!r}; it has {[p.name for p in self.objects]}")

    def param(self, name: str, default: float | None = None) -> float:
        for key, value in self.params:
            if key == name:
                return value
        if default is None:
            raise KeyError(f"layout has no parameter {name!r}")
        return default


@dataclass(frozen=True, eq=False)
class Keyframe:
    """A waypoint of a scripted plan.

    Attributes:
        tcp_pose: (4, 4) TCP pose to reach, robot base frame.
        gripper: closing to command on the way, in [0, 1] (1 = closed).
        duration: seconds to move there from the previous keyframe (> 0).
    """

    tcp_pose: np.ndarray
    gripper: float
    duration: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "tcp_pose", as_array("tcp_pose", self.tcp_pose, (4, 4)))
        if not 0.0 <= float(self.gripper) <= 1.0:
            raise ValidationError(f"gripper: {self.gripper}, expected a closing in [0, 1]")
        object.__setattr__(self, "gripper", float(self.gripper))
        object.__setattr__(self, "duration", check_positive("duration", self.duration))


@dataclass(frozen=True, eq=False)
class Observation:
    """What a policy sees at one control step (state-only).

    Attributes:
        robot: proprioception (joints, gripper opening, TCP pose).
        object_state: (OBJECT_STATE_DIM,) see `OBJECT_STATE_DIM`.
        prompt: the task's instruction.
    """

    robot: RobotObservation
    object_state: np.ndarray
    prompt: str


class Task(ABC):
    """One tabletop task. Subclasses set the class attributes and implement the methods.

    Attributes:
        name: short identifier, e.g. "close_laptop".
        prompt: the instruction, the paper's exact text.
        success_rule: one sentence describing the success check.
        episode_seconds: how long an expert episode may last.
    """

    name: ClassVar[str]
    prompt: ClassVar[str]
    success_rule: ClassVar[str]
    episode_seconds: ClassVar[float] = 20.0

    @abstractmethod
    def nominal_layout(self) -> Layout:
        """The scene the human demonstration is recorded in."""

    @abstractmethod
    def sample_layout(self, rng: np.random.Generator, *, spread: float = 1.0, distractors: int = 0) -> Layout:
        """A randomized layout around the nominal one.

        Args:
            rng: the only source of randomness.
            spread: scales the placement region (1 = the task's evaluation region,
                like the paper's taped area; larger for pre-training data).
            distractors: number of distractor objects to add.
        """

    @abstractmethod
    def additions(self, layout: Layout) -> Sequence[SceneAddition]:
        """Functions that add this layout's bodies to the scene spec."""

    @abstractmethod
    def object_state(self, env: "TaskEnv") -> np.ndarray:
        """(OBJECT_STATE_DIM,) privileged object state the policy observes."""

    @abstractmethod
    def is_success(self, env: "TaskEnv") -> bool:
        """The paper's success definition, from simulator state."""

    @abstractmethod
    def expert_plan(self, env: "TaskEnv") -> list[Keyframe]:
        """Keyframes that solve the task from the current (privileged) state."""

    def describe(self) -> dict:
        """JSON-ready name, prompt and success rule."""
        return {"name": self.name, "prompt": self.prompt, "success_rule": self.success_rule}


@dataclass
class TaskEnv:
    """One task in one layout, compiled and ready to step.

    Attributes:
        task: the task.
        layout: where its objects are.
        robot_config: limits and control settings of the simulated robot.
        scene_config: table, gains and cameras.
    """

    task: Task
    layout: Layout
    robot_config: SimRobotConfig | None = None
    scene_config: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self) -> None:
        from demodiffusion_core.sim.distractors import distractor_additions

        additions = list(self.task.additions(self.layout)) + distractor_additions(self.layout.distractors)
        self.model: mujoco.MjModel = build_scene(self.scene_config, additions)
        self.robot = SimRobot(self.model, self.robot_config)

    @property
    def data(self) -> mujoco.MjData:
        return self.robot.data

    def reset(self, q: np.ndarray | None = None) -> Observation:
        """Reset the scene; the arm to q (default: the ready posture)."""
        self.robot.reset(q)
        return self.observe()

    def observe(self) -> Observation:
        state = as_array("object_state", self.task.object_state(self), (OBJECT_STATE_DIM,))
        return Observation(self.robot.observe(), state, self.task.prompt)

    def step(self, action: np.ndarray) -> Observation:
        """Apply one DROID action (8,) for one control period."""
        self.robot.step(action)
        return self.observe()

    def success(self) -> bool:
        return bool(self.task.is_success(self))

    # Privileged state helpers for tasks and experts.

    def body_pose(self, name: str) -> np.ndarray:
        """(4, 4) world pose of a body."""
        body = self.model.body(name).id
        pose = np.eye(4)
        pose[:3, :3] = self.data.xmat[body].reshape(3, 3)
        pose[:3, 3] = self.data.xpos[body]
        return pose

    def body_quat_wxyz(self, name: str) -> np.ndarray:
        return np.array(self.data.xquat[self.model.body(name).id])

    def joint_position(self, name: str) -> float:
        """qpos of a hinge or slide joint (radians or metres)."""
        return float(self.data.qpos[self.model.joint(name).qposadr[0]])

    def close(self) -> None:
        self.robot.close()


def layout_to_dict(layout: Layout) -> dict:
    """JSON-ready form of a layout (for demo sidecars and dataset metadata)."""

    def place(p: Placement) -> dict:
        return {"name": p.name, "pos": list(p.pos), "yaw": p.yaw}

    return {
        "objects": [place(p) for p in layout.objects],
        "distractors": [place(p) for p in layout.distractors],
        "params": {k: v for k, v in layout.params},
    }


def layout_from_dict(data: dict) -> Layout:
    """Inverse of `layout_to_dict`; raises ValidationError on malformed input."""
    try:
        return Layout(
            objects=tuple(Placement(p["name"], tuple(p["pos"]), p.get("yaw", 0.0)) for p in data["objects"]),
            distractors=tuple(Placement(p["name"], tuple(p["pos"]), p.get("yaw", 0.0)) for p in data.get("distractors", [])),
            params=tuple((str(k), float(v)) for k, v in data.get("params", {}).items()),
        )
    except (KeyError, TypeError) as exc:
        raise ValidationError(f"layout: malformed ({exc!r}); expected objects/distractors/params as written by layout_to_dict") from exc
