"""Typed models of the studio service (pydantic v2): what the REST API returns and
what the viser UI reads in-process. Field names follow /tmp SERVICE_API (the contract
between the server and the UI).

Units: metres, seconds, Hz; noise levels k = s*/S in [0, 1]; times are ISO 8601 UTC
strings.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.demo import RobotDemo
from demodiffusion_core.types import HandTrajectory

#: Stored ids: a lowercase prefix, a dash and 12 hex digits (e.g. "demo-0123456789ab").
ID_PATTERN = r"^[a-z]{2,8}-[0-9a-f]{12}$"

JobKind = Literal["process-demo", "record-demo", "simulate-demo", "calibrate", "rollout", "eval", "seed-examples"]
JobState = Literal["queued", "running", "succeeded", "failed", "cancelled"]
MethodName = Literal["kinematic", "policy", "demodiffusion"]
#: The noise level k a preview and a rollout use when none is given (one default for both).
DEFAULT_NOISE_LEVEL = 0.4
DemoSource = Literal["release-npy", "npz", "simulated", "videos", "cameras"]


#: Largest accepted component of a tool offset edit, metres (a gripper's TCP sits 0-25 cm from the wrist).
MAX_TOOL_OFFSET_M = 0.3


def _check_metres(name: str, v: tuple[float, float, float] | None, bound: float,
                  meaning: str = "") -> tuple[float, float, float] | None:
    """v unchanged when None or every component is within [-bound, bound] metres (NaN fails)."""
    if v is not None and any(not (-bound <= x <= bound) for x in v):
        raise ValueError(f"{name}: {v}, expected each component within [-{bound:g}, {bound:g}] metres{meaning}")
    return v


def _check_nudge(v: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
    return _check_metres("nudge", v, 1.0)


def _check_tool_offset(v: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
    return _check_metres("tool_offset", v, MAX_TOOL_OFFSET_M, " (the TCP's offset from the wrist along the tool axes)")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorBody(_Model):
    """Every REST error: the error type and what was wrong / what was expected."""

    error: str
    detail: str


class Health(_Model):
    status: str
    version: str
    policy: str = Field(description="'loaded: <name>' once the policy is in memory, else 'not loaded yet' (it loads lazily)")
    demos: int
    rollouts: int
    jobs_running: int
    viser_port: int | None = Field(default=None, description="port of the viser studio UI, when it runs")


class TaskInfo(_Model):
    name: str
    prompt: str
    description: str = Field(description="the task's success rule")


class PolicyInfo(_Model):
    name: str
    path: str
    checkpoint_hash: str = Field(description="sha256 of the checkpoint file")
    objective: str
    steps: int = Field(description="inference steps S of a full sample")
    params: int = Field(description="number of network parameters")
    horizon: int
    n_obs_steps: int


class JobInfo(_Model):
    id: str
    kind: JobKind
    state: JobState
    progress: float = Field(ge=0.0, le=1.0)
    message: str = ""
    error: str | None = None
    result: dict[str, Any] | None = None
    created_at: str
    updated_at: str


class ObjectPlacement(_Model):
    """Where one of the task's objects stands in a demo's scene (`DemoEdits.scene`).

    xyz: (3,) metres, robot base frame: the object's reference point (the task's
        `Placement.pos`, e.g. the laptop's base footprint centre on the table, z = 0).
    yaw_deg: its turn about z, degrees (0: the task's nominal orientation).
    """

    xyz: tuple[float, float, float] = Field(description="(3,) metres, robot base frame: the object's reference point")
    yaw_deg: float = Field(0.0, ge=-360.0, le=360.0, allow_inf_nan=False, description="turn about z, degrees")

    @field_validator("xyz")
    @classmethod
    def _finite(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError(f"xyz: {v}, expected 3 finite numbers (metres)")
        return v


class DemoEdits(_Model):
    """Non-destructive edits, applied to the stored input every time the demo is used.

    trim_start / trim_end: frames dropped at the start / end.
    time_offset_s: seconds the demo holds its first frame before it moves (a pause
        that lets the scene settle or aligns the demo to a slower start).
    nudge: (3,) metres added to every keypoint (moves the demo onto the scene).
    smoothing, close_threshold, variant: the retargeting parameters of the same names.
    tool_offset: (3,) metres from the wrist to the gripper's TCP along the tool axes,
        replacing the demo's own (`DemoInfo.tool_offset`: zero for an import, the paper's
        wrist-on-TCP alignment; `PANDA_TOOL_OFFSET` for a simulated demo); None keeps it.
    scene: object name -> its placement in the demo's scene (`server.scenes`): the
        preview, the rollouts and the studio's scene build the task's scene with these
        objects placed so instead of the demo's own layout (the task's nominal one for
        an imported demo). Empty: the demo's own layout. Names must be the task's
        objects, positions within the robot's workspace (checked when edited).
    """

    trim_start: int = Field(0, ge=0, le=100_000)
    trim_end: int = Field(0, ge=0, le=100_000)
    time_offset_s: float = Field(0.0, ge=0.0, le=30.0)
    nudge: tuple[float, float, float] = Field((0.0, 0.0, 0.0))
    smoothing: Literal["none", "ema", "zero-phase"] = "zero-phase"
    close_threshold: float = Field(0.8, ge=0.0, le=1.0)
    variant: Literal["all-fingers", "thumb-index"] = "all-fingers"
    tool_offset: tuple[float, float, float] | None = None
    scene: dict[str, ObjectPlacement] = Field(default_factory=dict, max_length=32)

    @field_validator("nudge")
    @classmethod
    def _nudge_in_range(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return _check_nudge(v)

    @field_validator("tool_offset")
    @classmethod
    def _tool_offset_in_range(cls, v: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        return _check_tool_offset(v)


class DemoEditsPatch(_Model):
    """PATCH body: only the fields given are changed."""

    trim_start: int | None = Field(None, ge=0, le=100_000)
    trim_end: int | None = Field(None, ge=0, le=100_000)
    time_offset_s: float | None = Field(None, ge=0.0, le=30.0)
    nudge: tuple[float, float, float] | None = None
    smoothing: Literal["none", "ema", "zero-phase"] | None = None
    close_threshold: float | None = Field(None, ge=0.0, le=1.0)
    variant: Literal["all-fingers", "thumb-index"] | None = None
    tool_offset: tuple[float, float, float] | None = None
    scene: dict[str, ObjectPlacement] | None = Field(None, max_length=32, description=(
        "replaces the whole scene placement; {} goes back to the demo's own layout"))

    @field_validator("nudge")
    @classmethod
    def _nudge_in_range(cls, v: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        return _check_nudge(v)

    @field_validator("tool_offset")
    @classmethod
    def _tool_offset_in_range(cls, v: tuple[float, float, float] | None) -> tuple[float, float, float] | None:
        return _check_tool_offset(v)

    def apply(self, edits: DemoEdits) -> DemoEdits:
        return DemoEdits.model_validate(edits.model_dump() | self.model_dump(exclude_none=True))


class DemoInfo(_Model):
    id: str
    name: str
    task: str
    prompt: str
    source: DemoSource
    frames: int = Field(description="frames after edits")
    rate_hz: float
    duration_s: float
    edits: DemoEdits
    tool_offset: tuple[float, float, float] = Field(
        (0.0, 0.0, 0.0), description="(3,) metres: the tool offset the demo is retargeted with (its edit, else its own)")
    created_at: str
    summary: dict[str, Any] = Field(default_factory=dict, description="RobotDemo.summary() of the edited demo")
    warnings: list[str] = Field(default_factory=list, description=(
        "what looks physically wrong with the edited demo (hand.plausibility: bone lengths, reach); a demo with "
        "warnings is stored only when the upload said force=true"))


class CreatedId(_Model):
    id: str


class SimulatedDemoRequest(_Model):
    task: str
    seed: int = Field(0, ge=0, le=2**31 - 1)


class RecordDemoRequest(_Model):
    rig_id: str = Field(pattern=ID_PATTERN)
    seconds: float = Field(gt=0, le=120, description="how long to record, seconds")
    task: str
    prompt: str | None = Field(None, max_length=500)
    force: bool = Field(False, description="store a demo that is only suspicious (e.g. out of reach), with warnings")


class RolloutRequest(_Model):
    demo_id: str = Field(pattern=ID_PATTERN)
    method: MethodName = "demodiffusion"
    noise_level: float = Field(DEFAULT_NOISE_LEVEL, ge=0.0, le=1.0, allow_inf_nan=False,
                               description="k = s*/S in [0, 1]")
    seed: int = Field(0, ge=0, le=2**31 - 1)
    robot: Literal["sim", "franka"] = Field("sim", description="which robot moves: the simulator, or the Franka "
                                                     "the studio was started with (--robot franka)")
    confirmed: bool = Field(False, description="a rollout on a real robot runs only with confirmed = true: the "
                                               "operator has checked the workspace is clear")


class RolloutCreated(_Model):
    job_id: str
    rollout_id: str


class RolloutInfo(_Model):
    id: str
    demo_id: str
    method: MethodName
    noise_level: float
    seed: int
    robot: str
    state: JobState
    job_id: str
    success: bool | None = None
    steps: int = 0
    seconds: float = 0.0
    sim_steps_per_s: float = 0.0
    created_at: str
    mcap_bytes: int = 0
    error: str | None = None
    outcome: Literal["success", "failure", "interrupted", "cancelled", "failed"] | None = Field(
        default=None, description="how the task ended: success / failure (the episode ran to its end), interrupted "
        "(the server stopped mid-run; steps and log are what was written), cancelled, failed (an error)")


class Preview(_Model):
    demo_id: str
    method: MethodName
    noise_level: float
    seed: int
    timestamps: list[float] = Field(description="(T,) seconds")
    retargeted_tcp: list[list[float]] = Field(description="(T, 3) metres, robot base frame")
    refined_tcp: list[list[float]] = Field(description="(T, 3) metres")
    retargeted_gripper: list[float] = Field(description="(T,) closing in [0, 1]")
    refined_gripper: list[float] = Field(description="(T,) closing in [0, 1]")
    chunks: int
    denoising_steps: int = Field(description="n = round(S k): denoising steps run (the paper's s*)")
    inference_steps: int = Field(description="S, the policy's denoising steps")
    seconds: float = Field(description="wall time of the refinement call")
    cached: bool = Field(default=False, description="True when the same preview (demo version, k, seed) was reused")
    policy_samples: list[list[list[float]]] = Field(
        default_factory=list,
        description="(n, T, 3) base-policy (k = 1) TCP paths of this and the next seeds: the policy's prior, "
                    "as far as prefetched (empty until then)")
    policy_samples_gripper: list[list[float]] = Field(
        default_factory=list,
        description="(n, T) closing in [0, 1] of each `policy_samples` path, in the same order")


class RigInfo(_Model):
    id: str
    name: str
    cameras: list[str]
    created_at: str
    report: dict[str, Any] | None = None
    rig: dict[str, Any]


@dataclass(frozen=True, eq=False)
class DemoData:
    """What the 3D view draws for one demo (edits applied).

    Attributes:
        info: the demo's record.
        hand: the edited hand trajectory (T, 21, 3).
        robot_demo: the retargeted demo: TCP poses (T, 4, 4), IK joints, gripper.
        task: the task name.
        layout: `sim.task.layout_to_dict` of the demo's scene.
        rig: the capture rig, when the demo came from one.
    """

    info: DemoInfo
    hand: HandTrajectory
    robot_demo: RobotDemo
    task: str
    layout: dict
    rig: CameraRig | None = None


class RobotStatus(_Model):
    """One robot the service can move (`server.robots`)."""

    name: str
    real: bool = Field(description="hardware: rollouts ask for confirmation; no object state")
    description: str
    holder: str | None = Field(None, description="the session holding it (rollout, replay, teleop), if any")
    since: str | None = None
    estopped: bool = False
    estop_reason: str | None = None
    estopped_at: str | None = None


class RobotStopRequest(_Model):
    reason: str = Field("e-stop (API)", max_length=200)


class RobotStopResult(_Model):
    stopped: list[str] = Field(description="robots a session was holding when the e-stop was hit")
    latched: list[str] = Field(description="every robot: all refuse new sessions until released")


class RobotReleaseRequest(_Model):
    robot: str = Field("sim", max_length=50)
