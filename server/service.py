"""The studio service: one object that owns the demo store, the rigs, the policy, the
simulated robot and the job runner. The REST routes (`server.api`) and the viser UI
(`app.studio`) both call it, so they do the same thing the same way.

Threading: every public method may be called from any thread. Long work (simulated
demos, rollouts, seeding the examples) runs as jobs (`server.jobs`); `preview` runs in
the caller's thread and is fast (the k-independent part is cached per demo version).
The policy is loaded once, lazily, and shared; torch's thread count is the caller's
choice (the `studio` command sets it).
"""
from __future__ import annotations

import json
import logging
import shutil
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Hashable

import numpy as np

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.capture.rig import CameraRig
from demodiffusion_core.checks import check_positive, check_unit_interval
from demodiffusion_core.demo import RobotDemo, retarget_to_robot
from demodiffusion_core.errors import DemoDiffusionError, ValidationError
from demodiffusion_core.hand.io import load_npz, load_release_npy, save_npz
from demodiffusion_core.hand.plausibility import check_demo, check_hand, check_keypoint_bytes, require_plausible
from demodiffusion_core.policy.policy import DiffusionPolicy
from demodiffusion_core.policy.schedules import steps_for_noise_level
from demodiffusion_core.preview import PreviewPlan, plan_preview
from demodiffusion_core.preview import preview as run_preview
from demodiffusion_core.robot.ik import IKSolver
from demodiffusion_core.rollout import METHODS, ExecutorConfig
from demodiffusion_core.types import HandTrajectory, RetargetParams
from server.episodes import EpisodeStore
from server.errors import Cancelled, NotFoundError, PayloadTooLargeError
from server.jobs import JobContext, JobRunner
from server.prefetch import PreviewPrefetcher
from server.recovery import recover_rollout
from server.robots import RobotRegistry, RobotSpec, check_rollout, session_environment
from server.scenes import SceneSuggestion, check_scene, placed_layout, suggest_scene
from server.schemas import (
    DEFAULT_NOISE_LEVEL,
    DemoData,
    DemoEdits,
    DemoEditsPatch,
    DemoInfo,
    Health,
    JobInfo,
    PolicyInfo,
    Preview,
    RigInfo,
    RolloutInfo,
    RolloutRequest,
    TaskInfo,
)
from server.storage import Storage, check_id, now_iso, read_json, write_json
from server.teleop import TeleopManager

#: The real release demo shipped with the package, and the task it shows.
RELEASE_EXAMPLE = ("closelaptop_righthand_3d_keypoints.npy", "close_laptop")
#: Marker written once the example demos were created (so they are made on first start only).
EXAMPLES_MARKER = "examples.json"
#: Base-policy (k = 1) sample paths in a preview's prior cloud (once prefetched).
PRIOR_SAMPLES = 5
#: Longest recording from connected cameras one job makes, seconds.
MAX_RECORD_SECONDS = 120.0
#: The policy camera whose latest frame `rollout_frame` returns.
FRAME_CAMERA = "exterior"


@dataclass(frozen=True)
class ServiceConfig:
    """Attributes:
    data_dir: the data folder (demos, rollouts, rigs, index).
    policy_path: checkpoint; None -> the bundled `policy-default.ckpt`.
    policy_url: ws://host:port of a policy server (`demodiffusion policy serve`); when set
        it is used instead of `policy_path`, for previews and rollouts alike.
    max_upload_bytes: largest accepted upload (413 above).
    seed_examples: on first start, create the real closelaptop demo (its scene fitted
        to its hand path: `server.scenes`) and one synthetic demo per task (as a
        background job).
    open_loop: actions executed per re-plan (the paper's 8).
    image_every: the rollout log stores camera images every this many steps.
    frame_every: `rollout_frame` is refreshed every this many steps.
    viser_port: port of the viser UI beside the API, if one runs (shown by /api/health
        so the landing page links to it).
    prefetch_previews: compute the other noise levels of a previewed demo in idle time.
    """

    data_dir: Path = Path("recordings")
    policy_path: Path | None = None
    policy_url: str | None = None
    max_upload_bytes: int = 64 * 2**20
    seed_examples: bool = True
    open_loop: int = 8
    image_every: int = 4
    frame_every: int = 4
    viser_port: int | None = None
    prefetch_previews: bool = True
    #: Robots beside the simulator (`server.robots.RobotSpec`), e.g. the Franka of
    #: `studio --robot franka --robot-ip IP`.
    robots: tuple[RobotSpec, ...] = ()


@dataclass(frozen=True, eq=False)
class _Derived:
    """One version (edits) of a demo, ready to preview or execute."""

    meta: dict
    edits: DemoEdits
    hand: HandTrajectory
    robot_demo: RobotDemo

    @property
    def layout(self) -> dict:
        """The scene every use of this version builds: the demo's layout with the
        objects of `edits.scene` placed there (`server.scenes`)."""
        return placed_layout(self.meta["layout"], self.edits.scene)


class _LRU:
    """A small thread-safe least-recently-used map (keys are tuples starting with an id)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable) -> Any:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
            return None

    def put(self, key: Hashable, value: Any) -> None:
        with self._lock:
            self._items[key] = value
            self._items.move_to_end(key)
            while len(self._items) > self.size:
                self._items.popitem(last=False)

    def drop(self, predicate: Callable[[Hashable], bool]) -> None:
        with self._lock:
            for key in [k for k in self._items if predicate(k)]:
                del self._items[key]


def apply_edits(hand: HandTrajectory, edits: DemoEdits) -> HandTrajectory:
    """The hand trajectory with trim, time offset (a hold of the first frame) and nudge.

    Raises:
        ValidationError: the trim leaves fewer than 2 frames.
    """
    T = hand.num_frames
    keep = T - edits.trim_start - edits.trim_end
    if T < 2:
        raise ValidationError(f"the demo has {T} frame; a demonstration is a motion, expected at least 2 frames "
                              f"(the release demo has 282 at 15 Hz)")
    if keep < 2:
        raise ValidationError(f"trimming {edits.trim_start} frames at the start and {edits.trim_end} at the end leaves "
                              f"{max(keep, 0)} of the demo's {T} frames; expected at least 2 frames to remain")
    sl = slice(edits.trim_start, T - edits.trim_end)
    kp, valid, conf = hand.keypoints[sl], hand.valid[sl], hand.confidence[sl]
    hold = int(round(edits.time_offset_s * hand.rate_hz))
    if hold:
        kp, valid, conf = (np.concatenate([np.repeat(x[:1], hold, axis=0), x]) for x in (kp, valid, conf))
    kp = kp + np.asarray(edits.nudge, dtype=np.float64)
    n = len(kp)
    return HandTrajectory(kp, valid, np.arange(n) / hand.rate_hz, hand.rate_hz, hand.handedness, conf)


class StudioService:
    """See the module docstring and the SERVICE_API contract.

    Args:
        config: where the data lives, limits, defaults.
        policy: inject an already loaded policy (tests); None loads `config.policy_path`
            (or the bundled checkpoint) on first use.
        policy_hash: the injected policy's identifier, logged with rollouts.
        camera_sources: opens the cameras of a rig for recording (default
            `capture.live.open_sources`: the OpenCV / RealSense cameras connected).
    """

    def __init__(self, config: ServiceConfig, *, policy: DiffusionPolicy | None = None,
                 policy_hash: str | None = None,
                 camera_sources: Callable[[CameraRig], list] | None = None) -> None:
        self.config = config
        self._camera_sources = camera_sources
        self.storage = Storage(config.data_dir)
        self.jobs = JobRunner(self.storage)
        self._policy = policy
        self._policy_hash = policy_hash or ("injected" if policy is not None else None)
        self._policy_lock = threading.Lock()
        self._write_lock = threading.RLock()
        self._local = threading.local()
        self._derived = _LRU(16)
        self._plans = _LRU(16)
        # Previews are deterministic in (demo version, policy, k, seed): scrubbing back to a
        # value already seen redraws at once instead of re-running the policy (~25 ms per
        # denoising step for a 282-frame demo on one core).
        self._previews = _LRU(256)
        self._compute_lock = threading.Lock()
        self._prefetcher = PreviewPrefetcher(lambda target, n: self._preview_level(target[0], n, target[1]),
                                             self._prefetch_failed)
        self._frames = _LRU(8)
        #: Which robots exist, their leases and the e-stop (`server.robots`).
        self.robots = RobotRegistry(config.robots)
        #: Teleoperation sessions and the episodes they record (`server.teleop`, `server.episodes`).
        self.episodes = EpisodeStore(config.data_dir)
        self.teleop = TeleopManager(self.robots, self.episodes, get_policy=lambda: self._get_policy()[:2],
                                    load_rig=lambda rig_id: self._load_rig(rig_id), camera_sources=camera_sources)
        self._version: str | None = None
        self._started = False

    # ================================================================== lifecycle

    def start(self) -> None:
        """Open storage, mark interrupted jobs and rollouts failed, start the workers,
        and seed the example demos (as a job) on first start."""
        from demodiffusion_core.version import code_version

        self.storage.open()
        self.episodes.open()
        self._version = code_version()
        self.jobs.start()
        for data in self.storage.unfinished("rollouts"):  # the record and the log agree again (server.recovery)
            self.storage.update("rollouts", data["id"], **recover_rollout(self.storage, data))
        self._started = True
        if self.config.seed_examples and not (self.storage.data_dir / EXAMPLES_MARKER).exists():
            self.jobs.submit("seed-examples", self._seed_examples_job, message="creating the example demos")

    def close(self) -> None:
        """Stop every robot (e-stop), cancel running jobs, stop the workers, close the index."""
        self.teleop.close()
        self.robots.close()
        self._prefetcher.close()
        if self._started:
            self.jobs.stop()
            self._started = False
        self.storage.close()

    def __enter__(self) -> "StudioService":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ================================================================== catalog

    def health(self) -> Health:
        policy = "not loaded yet (loads on first use)"
        if self._policy is not None:
            policy = f"loaded: {self._policy.config.name} ({self._policy_hash[:12]})"
        return Health(status="ok", version=self._version or "unknown", policy=policy,
                      demos=self.storage.count("demos"), rollouts=self.storage.count("rollouts"),
                      jobs_running=self.jobs.running, viser_port=self.config.viser_port)

    def tasks(self) -> list[TaskInfo]:
        from demodiffusion_core.sim.tasks import TASK_CLASSES

        return [TaskInfo(name=c.name, prompt=c.prompt, description=c.success_rule) for c in TASK_CLASSES.values()]

    def policies(self) -> list[PolicyInfo]:
        policy, digest, path = self._get_policy()
        c = policy.config
        return [PolicyInfo(name=c.name, path=path, checkpoint_hash=digest, objective=c.objective,
                           steps=c.inference_steps, params=policy.num_parameters, horizon=c.horizon,
                           n_obs_steps=c.n_obs_steps)]

    def _get_policy(self) -> tuple[DiffusionPolicy, str, str]:
        """(policy, checkpoint hash, path): loaded once, on first use, shared."""
        with self._policy_lock:
            path = self.config.policy_path
            if self._policy is None and self.config.policy_url:
                from demodiffusion_core.policy.remote import RemotePolicy

                self._policy = RemotePolicy(self.config.policy_url)
                self._policy_hash = self._policy.config.checkpoint_sha256 or f"remote:{self.config.policy_url}"
            if self._policy is None:
                from demodiffusion_core.policy.bundled import bundled_checkpoint_path
                from demodiffusion_core.policy.checkpoint import file_hash, load_policy

                path = Path(path) if path is not None else bundled_checkpoint_path()
                self._policy, _ = load_policy(path)
                self._policy_hash = file_hash(path)
                # The generalist never saw the tasks' prompts: encode them once here, at load,
                # so that no preview or rollout pays for loading the text encoder.
                from demodiffusion_core.sim.tasks import TASK_CLASSES

                prompts = [cls.prompt for cls in TASK_CLASSES.values()]
                self._policy.embed_prompts(prompts, len(prompts))
                self.config = _with_policy_path(self.config, path)
            return self._policy, str(self._policy_hash), str(self.config.policy_path or self.config.policy_url or "<injected>")

    def _solver(self) -> IKSolver:
        """This thread's IK solver (pinocchio data is per thread)."""
        solver = getattr(self._local, "solver", None)
        if solver is None:
            solver = self._local.solver = IKSolver()
        return solver

    # ================================================================== demos

    def list_demos(self) -> list[DemoInfo]:
        return [DemoInfo.model_validate(d) for d in self.storage.list("demos")]

    def get_demo(self, demo_id: str) -> DemoInfo:
        return DemoInfo.model_validate(self.storage.get("demos", demo_id, "demo"))

    def import_demo(self, data: bytes, filename: str, task: str, prompt: str | None = None,
                    name: str | None = None, *, force: bool = False) -> DemoInfo:
        """Import keypoints: the authors' release `.npy` (T, 21, 3) or our `.npz`.

        The file is checked (format, then physical plausibility: `hand.plausibility`),
        retargeted and stored; nothing is stored if any step fails. A demo that is only
        suspicious (e.g. out of reach for most frames) is refused unless `force`, and then
        stored with its warnings (`DemoInfo.warnings`).
        """
        from demodiffusion_core.sim.tasks import make_task

        self._check_size(len(data), filename)
        task_obj = make_task(task)
        label = Path(filename or "upload").name or "upload"
        check_keypoint_bytes(data, label)
        if data[:2] == b"PK":
            hand, _ = load_npz(data, label=label)
            source, input_name = "npz", "input.npz"
        else:
            hand, _ = load_release_npy(data, label=label)
            source, input_name = "release-npy", "input.npy"
        return self._create_demo(hand, lambda path: atomic_write(path, lambda f: f.write(data)), input_name,
                                 source=source, task=task_obj.name, prompt=prompt or task_obj.prompt,
                                 name=name or Path(label).stem, tool_offset=(0.0, 0.0, 0.0), layout=None,
                                 force=force)

    def import_demo_from_videos(self, videos: dict[str, bytes], rig_id: str, task: str,
                                prompt: str | None = None, *, force: bool = False) -> JobInfo:
        """Multi-view videos of a hand (view name = rig camera name) -> a demo, as a job
        (`capture.process.process_demo` with MediaPipe per view, then triangulation and
        filtering); the job's result is `{"demo_id": ...}`. The videos, the rig and the
        processing report are kept in the demo's folder."""
        from demodiffusion_core.sim.tasks import make_task

        task_obj = make_task(task)
        rig = self._load_rig(rig_id)
        if len(videos) < 2:
            raise ValidationError(f"videos: {len(videos)} given, expected at least 2 views")
        unknown = sorted(set(videos) - set(rig.names))
        if unknown:
            raise ValidationError(f"videos: view(s) {unknown} are not cameras of rig {rig_id}; expected some of "
                                  f"{list(rig.names)}")
        self._check_size(sum(len(v) for v in videos.values()), "videos")
        job_id = self.storage.new_id("jobs")
        scratch = self.storage.scratch(job_id)
        try:
            paths = {}
            for view, data in videos.items():
                paths[view] = atomic_write(scratch / f"{view}.video", lambda f, data=data: f.write(data))
        except BaseException:
            shutil.rmtree(scratch, ignore_errors=True)
            raise

        def job(ctx: JobContext) -> dict:
            try:
                def keep(folder: Path) -> None:
                    (folder / "videos").mkdir()
                    for path in paths.values():
                        path.rename(folder / "videos" / path.name)

                return self._demo_from_views(ctx, rig, rig_id, paths, task_obj.name, prompt, source="videos",
                                             name=f"{task_obj.name} (videos, {len(paths)} views)", keep=keep,
                                             force=force)
            finally:
                shutil.rmtree(scratch, ignore_errors=True)

        def skipped() -> None:
            shutil.rmtree(scratch, ignore_errors=True)

        return self.jobs.submit("process-demo", job, job_id=job_id, on_skip=skipped,
                                message=f"queued: {len(videos)} videos of {task_obj.name}")

    def record_demo_from_cameras(self, rig_id: str, seconds: float, task: str, prompt: str | None = None, *,
                                 force: bool = False) -> JobInfo:
        """Record the connected cameras of rig `rig_id` for `seconds`, then process the
        recording as videos (MediaPipe per view, triangulation, filtering) into a demo; a
        job whose result is `{"demo_id", "views", "notes"}`. The MCAP recording is kept in
        the demo's folder.

        Raises:
            CameraError: at once, when no camera (or fewer than the rig needs) is connected.
        """
        from demodiffusion_core.capture.live import open_sources, read_recording, record
        from demodiffusion_core.sim.tasks import make_task

        task_obj = make_task(task)
        rig = self._load_rig(rig_id)
        seconds = check_positive("seconds", seconds)
        if seconds > MAX_RECORD_SECONDS:
            raise ValidationError(f"seconds: {seconds}, expected at most {MAX_RECORD_SECONDS} s")
        sources = (self._camera_sources or open_sources)(rig)
        job_id = self.storage.new_id("jobs")
        scratch = self.storage.scratch(job_id)

        def close_sources() -> None:
            for source in sources:
                source.close()

        def job(ctx: JobContext) -> dict:
            path = scratch / "recording.mcap"
            try:
                try:
                    record(sources, path, seconds, rig=rig,
                           progress=lambda f, m: (ctx.check_cancelled(), ctx.progress(0.4 * f, m)))
                finally:
                    close_sources()
                recording = read_recording(path)
                views = {name: (lambda view=view: view) for name, view in recording.views.items()}
                return self._demo_from_views(
                    ctx, rig, rig_id, views, task_obj.name, prompt, source="cameras",
                    name=f"{task_obj.name} (cameras, {len(views)} views)",
                    keep=lambda folder: path.rename(folder / "recording.mcap"), start=0.4, force=force)
            finally:
                shutil.rmtree(scratch, ignore_errors=True)

        def skipped() -> None:
            close_sources()
            shutil.rmtree(scratch, ignore_errors=True)

        return self.jobs.submit("record-demo", job, job_id=job_id, on_skip=skipped, lane="cameras",
                                message=f"queued: {seconds:g} s from {len(sources)} cameras")

    def _demo_from_views(self, ctx: JobContext, rig: CameraRig, rig_id: str, views: dict, task: str,
                         prompt: str | None, *, source: str, name: str, keep: Callable[[Path], None],
                         start: float = 0.0, force: bool = False) -> dict:
        """Per-view MediaPipe, triangulation and filtering of `views` (name -> video path or
        opener), then a new demo that keeps the inputs (`keep(folder)`), the rig and the
        processing report."""
        from demodiffusion_core.capture.process import process_demo
        from demodiffusion_core.hand.estimators.mediapipe import MediaPipeConfig, MediaPipeEstimator
        from demodiffusion_core.sim.tasks import make_task

        def progress(fraction: float, message: str) -> None:
            ctx.check_cancelled()
            ctx.progress(start + (0.9 - start) * fraction, message)

        hand, report = process_demo(rig, views, MediaPipeEstimator(MediaPipeConfig()), progress=progress)
        ctx.progress(0.95, "retargeting")

        def extras(folder: Path) -> None:
            keep(folder)
            write_json(folder / "rig.json", rig.to_dict())
            write_json(folder / "process_report.json", report.to_dict(hand))

        info = self._create_demo(hand, lambda path: save_npz(hand, path), "input.npz", source=source, task=task,
                                 prompt=prompt or make_task(task).prompt, name=name, tool_offset=(0.0, 0.0, 0.0),
                                 layout=None, extras=extras, meta_extra={"rig_id": rig_id}, force=force)
        return {"demo_id": info.id, "views": sorted(views), "notes": list(report.notes)}

    def create_simulated_demo(self, task: str, seed: int) -> JobInfo:
        """A synthetic human demo of `task` (the `human` seed stream, `seed`) recorded by
        the simulated capture rig (per-view synthetic estimates, triangulated), as a job
        whose result is `{"demo_id": ...}`; the rig is stored with the demo."""
        from demodiffusion_core.sim.tasks import make_task

        task_obj = make_task(task)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValidationError(f"seed: {seed!r}, expected a non-negative integer")

        def job(ctx: JobContext) -> dict:
            ctx.progress(0.1, f"synthesizing a human demo of {task_obj.name}")
            info = self._simulated_demo(task_obj.name, seed)
            return {"demo_id": info.id}

        return self.jobs.submit("simulate-demo", job, message=f"queued: simulated demo of {task_obj.name}")

    def edit_demo(self, demo_id: str, edits: DemoEdits | DemoEditsPatch) -> DemoInfo:
        """Replace the demo's edits (a patch changes only the fields it gives). The
        edited demo is derived first; nothing is written if that fails."""
        with self._write_lock:
            current = self.get_demo(demo_id)
            new = edits.apply(current.edits) if isinstance(edits, DemoEditsPatch) else DemoEdits.model_validate(edits)
            derived = self._derive(demo_id, new)
            folder = self.storage.folder("demos", demo_id)
            history = read_json(folder / "edits.json")
            history.append({"at": now_iso(), "edits": new.model_dump()})
            derived.robot_demo.save(folder / "retargeted.npz")
            write_json(folder / "edits.json", history)
            info = self._demo_info(derived, current.id, current.created_at)
            self.storage.put("demos", demo_id, info.model_dump())
            return info

    def fit_scene(self, demo_id: str) -> SceneSuggestion:
        """The placement of the demo's task objects fitted to its (edited) hand path
        (`server.scenes.suggest_scene`); PATCH it as `edits.scene` to use it."""
        d = self._derive(demo_id, self.get_demo(demo_id).edits)
        return suggest_scene(demo_id, d.meta["task"], d.hand, self._retarget_params(d.meta, d.edits), d.meta["layout"])

    def delete_demo(self, demo_id: str) -> None:
        """Remove the demo's folder and index row; its rollouts and their logs stay."""
        with self._write_lock:
            self.get_demo(demo_id)
            self.storage.delete("demos", demo_id)
            self.storage.remove_folder("demos", demo_id)
            self._derived.drop(lambda key: key[0] == demo_id)
            self._plans.drop(lambda key: key[0] == demo_id)
            self._previews.drop(lambda key: key[0] == demo_id)

    def demo_data(self, demo_id: str) -> DemoData:
        info = self.get_demo(demo_id)
        d = self._derive(demo_id, info.edits)
        rig = None
        rig_file = self.storage.folder("demos", demo_id) / "rig.json"
        if rig_file.is_file():
            from demodiffusion_core.capture.rig import load_rig

            rig = load_rig(rig_file)
        return DemoData(info=info, hand=d.hand, robot_demo=d.robot_demo, task=d.meta["task"], layout=d.layout,
                        rig=rig)

    def preview(self, demo_id: str, method: str = "demodiffusion", noise_level: float = DEFAULT_NOISE_LEVEL,
                seed: int = 0) -> Preview:
        """Retargeted vs refined TCP paths of the demo in its scene (see core `preview`).
        method "kinematic" forces k = 0, "policy" k = 1. A preview depends on k only
        through n = round(S k) denoising steps, so it is reused per (demo version, n,
        seed); `prefetch_previews` fills the other levels in idle time."""
        if method not in METHODS:
            raise ValidationError(f"method: {method!r}, expected one of {', '.join(METHODS)}")
        k = check_unit_interval("noise_level", noise_level)
        k = {"kinematic": 0.0, "policy": 1.0}.get(method, k)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValidationError(f"seed: {seed!r}, expected a non-negative integer")
        self._prefetcher.touch()
        policy, _, _ = self._get_policy()
        S = policy.config.inference_steps
        version = self._preview_version(demo_id)
        preview, cached = self._preview_level(demo_id, steps_for_noise_level(k, S), seed, version)
        prior = [p for s in self._prior_seeds(seed) if (p := self._previews.get(version + (s, S))) is not None]
        return preview.model_copy(deep=True, update={"method": method, "noise_level": k, "cached": cached,
                                                     "policy_samples": [p.refined_tcp for p in prior],
                                                     "policy_samples_gripper": [p.refined_gripper for p in prior]})

    @staticmethod
    def _prior_seeds(seed: int) -> list[int]:
        """Seeds whose base-policy (k = 1) paths make the faint prior cloud of a preview."""
        return [seed + i for i in range(PRIOR_SAMPLES)]

    def prefetch_previews(self, demo_id: str, seed: int = 0, noise_level: float = DEFAULT_NOISE_LEVEL) -> int:
        """Compute, in idle time, the previews of every noise level of this demo and seed,
        nearest to `noise_level` first, then the base-policy paths of the next seeds (the
        prior cloud, `Preview.policy_samples`); replaces an earlier request. Returns how
        many are queued (those not cached yet)."""
        version = self._preview_version(demo_id)
        if not self.config.prefetch_previews:
            return 0
        policy, _, _ = self._get_policy()
        S = policy.config.inference_steps
        here = steps_for_noise_level(check_unit_interval("noise_level", noise_level), S)
        items = [((demo_id, seed), n) for n in sorted(range(S + 1), key=lambda n: (abs(n - here), n))]
        items += [((demo_id, s), S) for s in self._prior_seeds(seed)[1:]]  # the prior cloud, last
        items = [((d, s), n) for (d, s), n in items if self._previews.get(version + (s, n)) is None]
        self._prefetcher.request(items)
        return len(items)

    def wait_prefetched(self, timeout: float = 120.0) -> bool:
        """Block until every prefetch asked for is done (benchmarks, tests)."""
        return self._prefetcher.wait_done(timeout)

    def _preview_version(self, demo_id: str) -> tuple:
        """(demo id, its edits, policy hash): what a demo's previews are cached under,
        followed by (seed, n)."""
        return (demo_id, self.get_demo(demo_id).edits.model_dump_json(), self._get_policy()[1])

    def _preview_level(self, demo_id: str, n: int, seed: int, version: tuple | None = None) -> tuple[Preview, bool]:
        """(the preview at n of S denoising steps, whether it came from the cache)."""
        version = version or self._preview_version(demo_id)
        key = version + (seed, n)
        cached = self._previews.get(key)
        if cached is not None:
            return cached, True
        edits = DemoEdits.model_validate_json(version[1])
        policy, _, _ = self._get_policy()
        S = policy.config.inference_steps
        with self._compute_lock:  # one policy call at a time: two would thrash the cores
            cached = self._previews.get(key)
            if cached is not None:
                return cached, True
            plan = self._plan(demo_id, edits, policy)
            result = run_preview(plan, policy, n / S, seed, solver=self._solver())
        preview = Preview(
            demo_id=demo_id, method="demodiffusion", noise_level=n / S, seed=seed, denoising_steps=n,
            inference_steps=S, timestamps=result.timestamps.tolist(), retargeted_tcp=result.retargeted_tcp.tolist(),
            refined_tcp=result.refined_tcp.tolist(), retargeted_gripper=result.retargeted_gripper.tolist(),
            refined_gripper=result.refined_gripper.tolist(), chunks=plan.num_chunks, seconds=result.seconds,
        )
        self._previews.put(key, preview)
        return preview, False

    @staticmethod
    def _prefetch_failed(exc: BaseException) -> None:
        """A prefetch of a demo deleted or edited meanwhile fails quietly (nothing asked for it)."""
        if not isinstance(exc, (NotFoundError, ValidationError)):
            logging.getLogger(__name__).warning("preview prefetch failed: %s", exc)

    # ------------------------------------------------------------------ demo internals

    def _check_size(self, size: int, what: str) -> None:
        if size > self.config.max_upload_bytes:
            raise PayloadTooLargeError(f"{what}: {size} bytes, expected at most {self.config.max_upload_bytes} bytes")

    def _create_demo(self, hand: HandTrajectory, write_input, input_name: str, *, source: str, task: str,  # noqa: ANN001
                     prompt: str, name: str, tool_offset: tuple[float, float, float], layout: dict | None,
                     extras=None, meta_extra: dict | None = None, force: bool = False) -> DemoInfo:  # noqa: ANN001
        """Check plausibility, retarget (which validates), then store folder + index row;
        nothing on failure. Impossible input is refused; suspicious input unless `force`."""
        from demodiffusion_core.sim.task import layout_to_dict
        from demodiffusion_core.sim.tasks import make_task

        if layout is None:
            layout = layout_to_dict(make_task(task).nominal_layout())
        demo_id = self.storage.new_id("demos")
        created = now_iso()
        meta = {"id": demo_id, "name": str(name)[:200], "task": task, "prompt": str(prompt)[:500], "source": source,
                "created_at": created, "input": input_name, "rate_hz": hand.rate_hz, "input_frames": hand.num_frames,
                "tool_offset": list(tool_offset), "layout": layout} | (meta_extra or {})
        edits = DemoEdits()
        edited = apply_edits(hand, edits)
        require_plausible(check_hand(edited), force=True, what=meta["name"])  # the impossible, before any IK
        robot_demo = retarget_to_robot(edited, self._retarget_params(meta, edits), self._solver())
        warnings = require_plausible(check_demo(edited, robot_demo.ik.reachable), force=force, what=meta["name"])
        if warnings:
            meta["forced"] = {"at": created, "warnings": list(warnings)}
        derived = _Derived(meta, edits, edited, robot_demo)
        info = self._demo_info(derived, demo_id, created)
        with self._write_lock:
            incoming = self.storage.incoming("demos", demo_id)
            try:
                write_input(incoming / input_name)
                write_json(incoming / "demo.json", meta)
                write_json(incoming / "edits.json", [{"at": created, "edits": edits.model_dump()}])
                robot_demo.save(incoming / "retargeted.npz")
                if extras is not None:
                    extras(incoming)
                self.storage.commit_folder("demos", demo_id, incoming)
            except BaseException:
                shutil.rmtree(incoming, ignore_errors=True)
                raise
            self.storage.put("demos", demo_id, info.model_dump(), created_at=created)
        self._derived.put((demo_id, edits.model_dump_json()), derived)
        return info

    def _simulated_demo(self, task: str, seed: int) -> DemoInfo:
        from demodiffusion_core.sim.episodes import episode_seed_sequence
        from demodiffusion_core.sim.capture_demo import capture_with_rig
        from demodiffusion_core.sim.human import HumanDemoParams, retarget_tool_offset, synthesize_demo
        from demodiffusion_core.sim.task import layout_to_dict
        from demodiffusion_core.sim.tasks import make_task

        params = HumanDemoParams()
        rng = np.random.default_rng(episode_seed_sequence(task, seed, "human"))
        human = synthesize_demo(make_task(task), params, rng)
        # Recorded as a real demo is: the capture cameras see the true keypoints through
        # the synthetic estimator, and the hand is triangulated back.
        capture = capture_with_rig(human, rng)
        hand = capture.hand

        def extras(folder: Path) -> None:
            write_json(folder / "rig.json", capture.rig.to_dict())
            write_json(folder / "capture_report.json", capture.triangulation.summary())

        return self._create_demo(hand, lambda path: save_npz(hand, path), "input.npz", source="simulated",
                                 task=task, prompt=make_task(task).prompt, name=f"{task} (synthetic human, seed {seed})",
                                 tool_offset=tuple(float(v) for v in retarget_tool_offset(params)),
                                 layout=layout_to_dict(human.layout), extras=extras)

    @staticmethod
    def _retarget_params(meta: dict, edits: DemoEdits) -> RetargetParams:
        offset = meta["tool_offset"] if edits.tool_offset is None else edits.tool_offset
        return RetargetParams(variant=edits.variant, close_threshold=edits.close_threshold, smoothing=edits.smoothing,
                              tool_offset=tuple(offset))

    def _derive(self, demo_id: str, edits: DemoEdits) -> _Derived:
        """The demo with `edits` applied, retargeted (cached per demo and edits)."""
        key = (demo_id, edits.model_dump_json())
        cached = self._derived.get(key)
        if cached is not None:
            return cached
        folder = self.storage.folder("demos", demo_id)
        if not folder.is_dir():
            raise NotFoundError(f"demo {demo_id!r} does not exist")
        meta = read_json(folder / "demo.json")
        check_scene(meta["task"], edits.scene)
        path = folder / meta["input"]
        raw = path.read_bytes()
        hand = load_npz(raw, label=path.name)[0] if meta["input"].endswith(".npz") else \
            load_release_npy(raw, rate_hz=meta["rate_hz"], label=path.name)[0]
        edited = apply_edits(hand, edits)
        robot_demo = retarget_to_robot(edited, self._retarget_params(meta, edits), self._solver())
        derived = _Derived(meta, edits, edited, robot_demo)
        self._derived.put(key, derived)
        return derived

    def _demo_info(self, d: _Derived, demo_id: str, created_at: str) -> DemoInfo:
        r = d.robot_demo.retargeted
        return DemoInfo(id=demo_id, name=d.meta["name"], task=d.meta["task"], prompt=d.meta["prompt"],
                        source=d.meta["source"], frames=r.num_frames, rate_hz=r.rate_hz,
                        duration_s=float(r.timestamps[-1] - r.timestamps[0]), edits=d.edits, created_at=created_at,
                        tool_offset=self._retarget_params(d.meta, d.edits).tool_offset,
                        summary=d.robot_demo.summary(),
                        warnings=[f.message for f in check_demo(d.hand, d.robot_demo.ik.reachable)])

    def _plan(self, demo_id: str, edits: DemoEdits, policy: DiffusionPolicy) -> PreviewPlan:
        key = (demo_id, edits.model_dump_json(), policy.config.horizon, policy.config.n_obs_steps)
        plan = self._plans.get(key)
        if plan is None:
            d = self._derive(demo_id, edits)
            object_state, prompt = self._initial_scene_state(d)
            plan = plan_preview(d.robot_demo, object_state, prompt, horizon=policy.config.horizon,
                                n_obs_steps=policy.config.n_obs_steps, open_loop=self.config.open_loop,
                                solver=self._solver())
            self._plans.put(key, plan)
        return plan

    @staticmethod
    def _initial_scene_state(d: _Derived) -> tuple[np.ndarray, str]:
        """(11,) object state of the demo's scene at reset, and the task's prompt."""
        from demodiffusion_core.sim.task import TaskEnv, layout_from_dict
        from demodiffusion_core.sim.tasks import make_task

        env = TaskEnv(make_task(d.meta["task"]), layout_from_dict(d.layout))
        try:
            obs = env.reset(d.robot_demo.ik.joints.q[0])
            return np.array(obs.object_state), obs.prompt
        finally:
            env.close()

    # ================================================================== examples

    def _seed_examples_job(self, ctx: JobContext) -> dict:
        """The real release closelaptop demo and one synthetic demo per task; examples
        already present (an interrupted earlier run) are not made twice."""
        from importlib import resources

        from demodiffusion_core.sim.tasks import TASK_CLASSES

        names = {d.name for d in self.list_demos()}
        created = []
        steps = 1 + len(TASK_CLASSES)
        filename, task = RELEASE_EXAMPLE
        name = f"{Path(filename).stem} (release)"
        if name not in names:
            ctx.progress(0.0, f"importing the release demo {filename}")
            data = (resources.files("demodiffusion_core") / "data" / filename).read_bytes()
            demo_id = self.import_demo(data, filename, task, name=name).id
            # its scene fitted to the hand's path (server.scenes), so that executing it is a fair test
            self.edit_demo(demo_id, DemoEditsPatch(scene=self.fit_scene(demo_id).placement))
            created.append(demo_id)
        for i, task_name in enumerate(TASK_CLASSES, start=1):
            ctx.check_cancelled()
            if f"{task_name} (synthetic human, seed 0)" in names:
                continue
            ctx.progress(i / steps, f"synthesizing a human demo of {task_name}")
            created.append(self._simulated_demo(task_name, 0).id)
        write_json(self.storage.data_dir / EXAMPLES_MARKER, {"created_at": now_iso(), "demo_ids": created})
        return {"demo_ids": created}

    # ================================================================== rollouts

    def start_rollout(self, request: RolloutRequest) -> tuple[JobInfo, str]:
        """Queue a rollout on its robot's lane; returns (job, rollout_id) at once."""
        request = RolloutRequest.model_validate(request)
        check_rollout(self.robots, request.robot, request.method, request.confirmed)
        info = self.get_demo(request.demo_id)
        derived = self._derive(request.demo_id, info.edits)
        needs_policy = request.method != "kinematic"
        policy = self._get_policy()[0] if needs_policy else None
        config = ExecutorConfig(method=request.method, noise_level=request.noise_level, seed=request.seed,
                                horizon=policy.config.horizon if policy else 10, open_loop=self.config.open_loop)
        rollout_id = self.storage.new_id("rollouts")
        job_id = self.storage.new_id("jobs")
        record = RolloutInfo(id=rollout_id, demo_id=request.demo_id, method=request.method,
                             noise_level=config.noise_level, seed=request.seed, robot=request.robot, state="queued",
                             job_id=job_id, created_at=now_iso())
        with self._write_lock:
            folder = self.storage.commit_folder("rollouts", rollout_id, self.storage.incoming("rollouts", rollout_id))
            self.storage.put("rollouts", rollout_id, record.model_dump(), state="queued")

        def job(ctx: JobContext) -> dict:
            return self._run_rollout(ctx, rollout_id, folder, derived, config, request)

        def skipped() -> None:
            self.storage.update("rollouts", rollout_id, state="cancelled", error=None)

        job_info = self.jobs.submit("rollout", job, lane=f"robot:{request.robot}", job_id=job_id,
                                    message=f"queued on robot {request.robot}", on_skip=skipped)
        return job_info, rollout_id

    def _run_rollout(self, ctx: JobContext, rollout_id: str, folder: Path, d: _Derived, config: ExecutorConfig,
                     request: RolloutRequest) -> dict:
        from demodiffusion_core.logs.rollout_log import RolloutLogger, RolloutMetadata
        from demodiffusion_core.rollout import execute

        self.storage.update("rollouts", rollout_id, state="running")
        policy, digest = (None, "")
        if config.noise_level > 0:
            policy, digest, _ = self._get_policy()
        total = max(d.robot_demo.retargeted.num_frames - 1, 1)
        steps = 0
        mcap = folder / "rollout.mcap"
        lease = self.robots.lease(request.robot, f"rollout {rollout_id}")
        real = self.robots.spec(request.robot).real
        try:
            env, owned = session_environment(lease, d.meta["task"], d.layout, d.robot_demo.ik.joints.q[0])
        except BaseException:
            lease.release()
            raise
        try:
            solver = env.ik_solver() if real else self._solver()  # a real arm: IK on its own model and limits
            metadata = RolloutMetadata(method=config.method, noise_level=config.noise_level, seed=config.seed,
                                       task=d.meta["task"], demo_id=request.demo_id, policy_hash=digest,
                                       code_version=self._version or "", horizon=config.horizon,
                                       open_loop=config.open_loop,
                                       extra=(("robot", request.robot), ("rollout_id", rollout_id))
                                       + _scene_extra(d))
            from server.world_source import SimWorld

            world = None if real else SimWorld(env)  # the simulated objects' poses in the log (a real robot has none)
            with RolloutLogger(mcap, metadata=metadata, model=solver.model, env=env, demo=d.robot_demo, hand=d.hand,
                               image_every=0 if real else self.config.image_every, world=world) as logger:
                def on_step(obs: object) -> None:
                    nonlocal steps
                    ctx.check_cancelled()
                    logger.on_step(obs)
                    if not real and steps % self.config.frame_every == 0:
                        self._frames.put(rollout_id, env.robot.render(FRAME_CAMERA))
                    steps += 1
                    ctx.progress((steps - 1) / total, f"step {steps - 1} of {total}")

                ctx.progress(0.0, "running")
                episode = execute(env, d.robot_demo, config, policy, solver, on_step=on_step,
                                  on_replan=logger.on_replan)
                logger.finish(episode)
        except BaseException as exc:
            state = "cancelled" if isinstance(exc, Cancelled) else "failed"
            self.storage.update("rollouts", rollout_id, state=state, steps=_logged_steps(mcap, max(steps - 1, 0)),
                                outcome=state, error=None if state == "cancelled" else f"{type(exc).__name__}: {exc}",
                                mcap_bytes=mcap.stat().st_size if mcap.exists() else 0)
            raise
        finally:
            if owned:
                env.close()
            lease.release()
        result = {"success": episode.success, "steps": episode.steps, "seconds": episode.seconds,
                  "sim_steps_per_s": episode.steps / episode.seconds if episode.seconds > 0 else 0.0,
                  "replans": len(episode.replans),
                  "plan_ms_mean": 1e3 * float(np.mean([r.plan_seconds for r in episode.replans])),
                  "task": d.meta["task"], "method": config.method, "noise_level": config.noise_level,
                  "seed": config.seed, "policy_hash": digest, "demo_id": request.demo_id}
        write_json(folder / "result.json", result)
        self.storage.update("rollouts", rollout_id, state="succeeded", success=episode.success, steps=episode.steps,
                            outcome="success" if episode.success else "failure",
                            seconds=episode.seconds, sim_steps_per_s=result["sim_steps_per_s"],
                            mcap_bytes=mcap.stat().st_size)
        return {"rollout_id": rollout_id} | result

    def list_rollouts(self) -> list[RolloutInfo]:
        """Every rollout, newest first."""
        return [self._rollout_info(d) for d in self.storage.list("rollouts", newest_first=True)]

    def get_rollout(self, rollout_id: str) -> RolloutInfo:
        return self._rollout_info(self.storage.get("rollouts", rollout_id, "rollout"))

    def _rollout_info(self, data: dict) -> RolloutInfo:
        info = RolloutInfo.model_validate(data)
        if info.state == "running":  # the log grows while it runs
            path = self.storage.folder("rollouts", info.id) / "rollout.mcap"
            info = info.model_copy(update={"mcap_bytes": path.stat().st_size if path.exists() else 0})
        return info

    def rollout_mcap_path(self, rollout_id: str) -> Path:
        info = self.get_rollout(rollout_id)
        path = self.storage.folder("rollouts", rollout_id) / "rollout.mcap"
        if not path.is_file():
            raise NotFoundError(f"rollout {rollout_id} has no MCAP log yet (state {info.state})")
        return path

    def rollout_frame(self, rollout_id: str) -> np.ndarray | None:
        """The latest policy-camera image (H, W, 3) uint8 of a rollout this process ran."""
        check_id(rollout_id, "rollout id")
        return self._frames.get(rollout_id)

    # ================================================================== jobs

    def get_job(self, job_id: str) -> JobInfo:
        return self.jobs.get(job_id)

    def list_jobs(self) -> list[JobInfo]:
        return self.jobs.list()

    def cancel_job(self, job_id: str) -> JobInfo:
        return self.jobs.cancel(job_id)

    def wait_job(self, job_id: str, timeout: float = 120.0) -> JobInfo:
        """Block until the job finishes (scripts, tests, benchmarks)."""
        return self.jobs.wait(job_id, timeout)

    # ================================================================== rigs

    def add_rig(self, data: bytes, name: str | None = None) -> RigInfo:
        """Store a camera rig (the `capture.rig` JSON format), validated first."""
        from demodiffusion_core.capture.rig import load_rig

        self._check_size(len(data), "rig")
        return self._store_rig(load_rig(data), name or "rig", None)

    def get_rig(self, rig_id: str) -> RigInfo:
        return RigInfo.model_validate(self.storage.get("rigs", rig_id, "rig"))

    def list_rigs(self) -> list[RigInfo]:
        return [RigInfo.model_validate(d) for d in self.storage.list("rigs")]

    def calibrate_rig(self, images: dict[str, list[bytes]], board: dict, name: str | None = None, *,
                      T_world_board: list | np.ndarray | None = None) -> JobInfo:
        """ChArUco calibration of a rig (`capture.calibration.calibrate_rig`), as a job.

        Args:
            images: camera name -> one encoded image (PNG/JPEG) per view; view i of
                every camera shows the board at the same instant; an empty bytes
                object where a camera has no image of that view.
            board: `CharucoBoardSpec` fields (squares, square_size, marker_size,
                dictionary, legacy_pattern).
            name: the rig's name.
            T_world_board: (4, 4) the board's pose in the robot base frame in the first
                view, metres (None: the world is that board's frame).

        The job's result is `{"rig_id": ..., "rms_px": ...}`; the report is stored with the rig.
        """
        import cv2

        from demodiffusion_core.capture.charuco import CharucoBoardSpec

        if not isinstance(board, dict):
            raise ValidationError(f"board: {type(board).__name__}, expected an object of CharucoBoardSpec fields")
        try:
            spec = CharucoBoardSpec(**{k: tuple(v) if k == "squares" else v for k, v in board.items()})
        except TypeError as exc:
            raise ValidationError(f"board: {exc}; expected squares, square_size, marker_size, dictionary, "
                                  "legacy_pattern") from exc
        T_wb = None
        if T_world_board is not None:
            from demodiffusion_core.checks import as_array

            T_wb = as_array("T_world_board", T_world_board, (4, 4))
        if len(images) < 1 or len({len(v) for v in images.values()}) != 1:
            raise ValidationError(f"images: views per camera {({k: len(v) for k, v in images.items()})}, expected "
                                  "the same number of views (>= 1) for every camera")
        self._check_size(sum(len(b) for v in images.values() for b in v), "images")
        views: dict[str, list[np.ndarray | None]] = {}
        for cam, encoded in images.items():
            views[cam] = []
            for i, data in enumerate(encoded):
                if not data:
                    views[cam].append(None)
                    continue
                image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
                if image is None:
                    raise ValidationError(f"images: camera {cam!r} view {i} is not a decodable image (PNG/JPEG)")
                views[cam].append(cv2.cvtColor(image, cv2.COLOR_BGR2RGB))

        def job(ctx: JobContext) -> dict:
            from demodiffusion_core.capture.calibration import calibrate_rig

            def progress(fraction: float, message: str) -> None:
                ctx.check_cancelled()
                ctx.progress(0.95 * fraction, message)

            rig, report = calibrate_rig(views, spec, T_world_board=T_wb, progress=progress)
            info = self._store_rig(rig, name or "calibrated rig", report.to_dict())
            return {"rig_id": info.id, "rms_px": report.rms_px, "warnings": list(report.warnings)}

        return self.jobs.submit("calibrate", job, message=f"queued: calibrating {len(views)} cameras")

    def _store_rig(self, rig, name: str, report: dict | None) -> RigInfo:  # noqa: ANN001 - a CameraRig
        rig_id = self.storage.new_id("rigs")
        info = RigInfo(id=rig_id, name=name[:200], cameras=list(rig.names), created_at=now_iso(), report=report,
                       rig=rig.to_dict())
        with self._write_lock:
            incoming = self.storage.incoming("rigs", rig_id)
            try:
                write_json(incoming / "rig.json", rig.to_dict())
                if report is not None:
                    write_json(incoming / "report.json", report)
                self.storage.commit_folder("rigs", rig_id, incoming)
            except BaseException:
                shutil.rmtree(incoming, ignore_errors=True)
                raise
            self.storage.put("rigs", rig_id, info.model_dump())
        return info

    def _load_rig(self, rig_id: str):  # noqa: ANN202 - a CameraRig
        from demodiffusion_core.capture.rig import load_rig

        self.get_rig(rig_id)
        return load_rig(self.storage.folder("rigs", rig_id) / "rig.json")

def _scene_extra(d: _Derived) -> tuple[tuple[str, str], ...]:
    """The rollout log's record of the scene it ran in when a scene edit placed it
    (`extra.layout`; without one the demo's recorded layout is that scene), so that the
    log is replayed in it (e.g. `export lerobot`)."""
    return (("layout", json.dumps(d.layout)),) if d.edits.scene else ()


def _logged_steps(mcap: Path, fallback: int) -> int:
    """Control steps the (closed) log of a stopped rollout holds, so record and file agree."""
    from demodiffusion_core.logs.rollout_log import read_rollout_log

    try:
        return read_rollout_log(mcap).steps if mcap.exists() else 0
    except DemoDiffusionError:
        return fallback


def _with_policy_path(config: ServiceConfig, path: Path) -> ServiceConfig:
    import dataclasses

    return dataclasses.replace(config, policy_path=path)

