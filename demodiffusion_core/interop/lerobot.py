"""LeRobotDataset v3.0 out and in, written with pyarrow/pandas (videos: `lerobot_video`).

Layout (LeRobot's own, codebase_version "v3.0"):

    OUT/meta/info.json                           fps, robot_type, features, totals, paths
    OUT/meta/stats.json                          per feature: min, max, mean, std, count, q01..q99
    OUT/meta/tasks.parquet                       index "task" (the prompt), column task_index
    OUT/meta/episodes/chunk-000/file-000.parquet one row per episode: length, tasks, where its
                                                 rows and video frames are, its stats
    OUT/data/chunk-000/file-000.parquet          one row per frame
    OUT/videos/<key>/chunk-000/file-000.mp4      each camera, episodes back to back

How our episodes (docs/dataset.md: the sim dataset and teleop episodes share it) map
onto LeRobot features, one frame per control step at 15 Hz:

| LeRobot feature | shape | ours |
| --- | --- | --- |
| observation.state | (8,) | q (7, rad) + gripper_opening (1 = open) |
| observation.velocity | (7,) | dq (rad/s) |
| observation.ee_pose | (7,) | TCP position (m) + quat_wxyz, robot base frame |
| observation.environment_state | (11,) | object_state |
| action | (8,) | the label: 7 joint velocities (rad/s) + gripper closing (1 = closed) |
| action.executed | (8,) | what the robot was sent (label + injected noise) |
| observation.images.<camera> | (H, W, 3) video | the policy cameras, where present |
| task | | the prompt |

Reading back (`read_episodes`) needs observation.state, action and
observation.environment_state (what the policy is conditioned on and predicts); the
others are rebuilt when absent (ee_pose by forward kinematics through a callback,
velocity by finite differences, action.executed = action), and any other missing
feature is named in the refusal.
"""
from __future__ import annotations

import json
import shutil
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from demodiffusion_core.errors import DemoFormatError, ValidationError

CODEBASE_VERSION = "v3.0"
FPS = 15
ROBOT_TYPE = "panda"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_MB = 100
VIDEO_FILES_SIZE_MB = 200
INFO = "meta/info.json"
STATS = "meta/stats.json"
TASKS = "meta/tasks.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
IMAGE_PREFIX = "observation.images."
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)

JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
#: Our per-step features: LeRobot key -> (dtype, names).
FEATURES: dict[str, tuple[str, list[str]]] = {
    "observation.state": ("float32", JOINTS + ["gripper_opening"]),
    "observation.velocity": ("float32", [f"{j}.vel" for j in JOINTS]),
    "observation.ee_pose": ("float32", ["x", "y", "z", "qw", "qx", "qy", "qz"]),
    "observation.environment_state": ("float32", ["target_x", "target_y", "target_z", "target_qw", "target_qx",
                                                  "target_qy", "target_qz", "goal_x", "goal_y", "goal_z",
                                                  "articulation_angle"]),
    "action": ("float32", [f"{j}.vel" for j in JOINTS] + ["gripper_closing"]),
    "action.executed": ("float32", [f"{j}.vel" for j in JOINTS] + ["gripper_closing"]),
}
#: Features an import cannot do without.
REQUIRED = ("observation.state", "action", "observation.environment_state")
#: LeRobot's bookkeeping columns of every frame.
DEFAULT_FEATURES = {
    "timestamp": "float32", "frame_index": "int64", "episode_index": "int64", "index": "int64", "task_index": "int64",
}


@dataclass(frozen=True, eq=False)
class RobotEpisode:
    """One episode in our terms (docs/dataset.md), N control steps.

    Attributes:
        q, dq: (N, 7) rad, rad/s. gripper_opening: (N,) 1 = open.
        tcp_pose: (N, 4, 4) robot base frame. object_state: (N, 11).
        actions, executed_actions: (N, 8) DROID actions.
        timestamps: (N,) s. prompt, task: the instruction and the task's name.
        images: camera name -> (N, H, W, 3) uint8 frames (may be empty).
        extra: scalar metadata kept in the episode's row (seed, source, ...).
    """

    q: np.ndarray
    dq: np.ndarray
    gripper_opening: np.ndarray
    tcp_pose: np.ndarray
    object_state: np.ndarray
    actions: np.ndarray
    executed_actions: np.ndarray
    timestamps: np.ndarray
    prompt: str
    task: str = ""
    images: dict[str, np.ndarray] = field(default_factory=dict)
    extra: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.actions)
        shapes = {"q": (n, 7), "dq": (n, 7), "gripper_opening": (n,), "tcp_pose": (n, 4, 4), "object_state": (n, 11),
                  "actions": (n, 8), "executed_actions": (n, 8), "timestamps": (n,)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValidationError(f"{name}: shape {np.shape(getattr(self, name))}, expected {shape} (N = {n} steps)")
        for cam, frames in self.images.items():
            if frames.ndim != 4 or len(frames) != n or frames.shape[-1] != 3 or frames.dtype != np.uint8:
                raise ValidationError(f"images[{cam!r}]: {frames.shape} {frames.dtype}, expected ({n}, H, W, 3) uint8")

    @property
    def num_frames(self) -> int:
        return len(self.actions)


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 4) unit quaternions (w, x, y, z), w >= 0."""
    from scipy.spatial.transform import Rotation

    xyzw = Rotation.from_matrix(R).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    return wxyz * np.where(wxyz[:, :1] < 0, -1.0, 1.0)


def matrix_from_ee_pose(pose: np.ndarray) -> np.ndarray:
    """(N, 7) position + quat_wxyz -> (N, 4, 4) poses."""
    from scipy.spatial.transform import Rotation

    out = np.tile(np.eye(4), (len(pose), 1, 1))
    out[:, :3, :3] = Rotation.from_quat(np.asarray(pose[:, [4, 5, 6, 3]], dtype=np.float64)).as_matrix()
    out[:, :3, 3] = pose[:, :3]
    return out


def frame_values(ep: RobotEpisode) -> dict[str, np.ndarray]:
    """LeRobot feature -> (N, D) float32 values of one episode."""
    ee = np.concatenate([ep.tcp_pose[:, :3, 3], quat_wxyz_from_matrix(ep.tcp_pose[:, :3, :3])], axis=1)
    values = {
        "observation.state": np.concatenate([ep.q, ep.gripper_opening[:, None]], axis=1),
        "observation.velocity": ep.dq,
        "observation.ee_pose": ee,
        "observation.environment_state": ep.object_state,
        "action": ep.actions,
        "action.executed": ep.executed_actions,
    }
    return {k: np.asarray(v, dtype=np.float32) for k, v in values.items()}


def feature_stats(values: np.ndarray) -> dict[str, list]:
    """LeRobot's stats of a (N, ...) array over its first axis (images: per channel, in [0, 1])."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 4:  # (N, H, W, C) frames -> per channel, shaped (C, 1, 1) as LeRobot keeps them
        v = v.reshape(-1, v.shape[-1]) / 255.0
        shape: tuple[int, ...] = (v.shape[-1], 1, 1)
    else:
        v = v.reshape(len(v), -1)
        shape = (v.shape[-1],)
    out = {"min": v.min(0), "max": v.max(0), "mean": v.mean(0), "std": v.std(0)}
    out.update({f"q{int(round(q * 100)):02d}": np.quantile(v, q, axis=0) for q in QUANTILES})
    stats = {k: np.asarray(x).reshape(shape).tolist() for k, x in out.items()}
    stats["count"] = [len(values)]
    return stats


def _merge_stats(parts: list[tuple[dict, int]]) -> dict:
    """Dataset stats from per-episode stats: exact min/max/mean/std, count-weighted
    quantiles (LeRobot aggregates its quantiles the same way)."""
    counts = np.array([n for _, n in parts], dtype=np.float64)
    w = counts / counts.sum()
    first = parts[0][0]
    mean = sum(wi * np.asarray(s["mean"]) for (s, _), wi in zip(parts, w))
    var = sum(wi * (np.asarray(s["std"]) ** 2 + (np.asarray(s["mean"]) - mean) ** 2) for (s, _), wi in zip(parts, w))
    out = {"min": np.min([s["min"] for s, _ in parts], axis=0).tolist(),
           "max": np.max([s["max"] for s, _ in parts], axis=0).tolist(),
           "mean": np.asarray(mean).tolist(), "std": np.sqrt(var).tolist(), "count": [int(counts.sum())]}
    for key in first:
        if key.startswith("q") and key[1:].isdigit():
            out[key] = np.asarray(sum(wi * np.asarray(s[key]) for (s, _), wi in zip(parts, w))).tolist()
    return out


def _arrow_type(dtype: str, dim: int):
    import pyarrow as pa

    return pa.list_(pa.field("item", pa.from_numpy_dtype(np.dtype(dtype))), dim)  # HF datasets' Sequence(length=dim)


def write_dataset(
    episodes: Iterable[RobotEpisode],
    out: str | Path,
    *,
    fps: int = FPS,
    robot_type: str = ROBOT_TYPE,
    videos: bool = False,
    progress: Callable[[int], None] | None = None,
) -> dict:
    """Write episodes as a LeRobotDataset v3.0 in `out` (must not exist or be empty).

    Args:
        episodes: our episodes (with `images` when `videos`).
        out: the dataset root.
        fps: frame rate (our control rate, 15 Hz).
        robot_type: info.json's robot_type.
        videos: encode each episode's `images` as observation.images.<camera> videos.
        progress: called with the number of episodes written so far.

    Returns:
        The info.json contents.
    """
    final = Path(out)
    if final.exists() and any(final.iterdir()):
        raise ValidationError(f"{final}: exists and is not empty; expected a new folder for the LeRobot dataset")
    out = final.with_name(final.name + ".partial")  # renamed when complete: no half-written dataset under `out`
    if out.exists():
        shutil.rmtree(out)
    (out / "meta").mkdir(parents=True)
    try:
        info = _write(episodes, out, fps, robot_type, videos, progress)
    except BaseException:
        shutil.rmtree(out, ignore_errors=True)
        raise
    if final.exists():
        final.rmdir()
    out.rename(final)
    return info


def _write(episodes: Iterable[RobotEpisode], out: Path, fps: int, robot_type: str, videos: bool,
           progress: Callable[[int], None] | None) -> dict:
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    from demodiffusion_core.interop.lerobot_video import VideoWriter, video_info

    tasks: dict[str, int] = {}
    columns: dict[str, list] = {}
    episode_rows: list[dict] = []
    ep_stats: list[tuple[dict, int]] = []
    writers: dict[str, VideoWriter] = {}
    shapes: dict[str, tuple[int, ...]] = {}
    index = 0
    cameras: list[str] | None = None
    for e, ep in enumerate(episodes):
        n = ep.num_frames
        if n == 0:
            raise ValidationError(f"episode {e}: no frames")
        ep_cameras = sorted(ep.images) if videos else []
        if cameras is None:
            cameras = ep_cameras
        elif ep_cameras != cameras:
            raise ValidationError(f"episode {e}: cameras {ep_cameras}, expected {cameras} like the first episode")
        task_index = tasks.setdefault(ep.prompt, len(tasks))
        values = frame_values(ep)
        t = (np.arange(n) / fps).astype(np.float32)
        per_frame = dict(values, timestamp=t, frame_index=np.arange(n), episode_index=np.full(n, e),
                         index=np.arange(index, index + n), task_index=np.full(n, task_index))
        for key, v in per_frame.items():
            columns.setdefault(key, []).append(v)
        stats = {k: feature_stats(v) for k, v in per_frame.items()}
        row: dict = {"episode_index": e, "tasks": [ep.prompt], "length": n, "data/chunk_index": 0, "data/file_index": 0,
                     "dataset_from_index": index, "dataset_to_index": index + n}
        for cam in ep_cameras:
            key = IMAGE_PREFIX + cam
            frames = ep.images[cam]
            if key not in writers:
                path = out / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
                writers[key] = VideoWriter(path, fps, frames.shape[2], frames.shape[1])
                shapes[key] = tuple(frames.shape[1:])
            elif tuple(frames.shape[1:]) != shapes[key]:
                raise ValidationError(f"episode {e}: {cam} frames {frames.shape[1:]}, expected {shapes[key]}")
            start = writers[key].frames / fps
            writers[key].write(frames)
            row.update({f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                        f"videos/{key}/from_timestamp": start, f"videos/{key}/to_timestamp": start + n / fps})
            stats[key] = feature_stats(frames)
        for key, s in stats.items():
            for name, value in s.items():
                row[f"stats/{key}/{name}"] = value
        row["meta/episodes/chunk_index"] = 0
        row["meta/episodes/file_index"] = 0
        for k, v in {**ep.extra, "task": ep.task}.items():  # our provenance, beside LeRobot's columns
            row[f"demodiffusion/{k}"] = str(v)
        episode_rows.append(row)
        ep_stats.append((stats, n))
        index += n
        if progress is not None:
            progress(e + 1)
    if not episode_rows:
        raise ValidationError("no episodes to export")
    for w in writers.values():
        w.close()

    features: dict[str, dict] = {}
    for key, (dtype, names) in FEATURES.items():
        features[key] = {"dtype": dtype, "shape": [len(names)], "names": names}
    for key in writers:
        h, w, c = shapes[key]
        path = out / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
        features[key] = {"dtype": "video", "shape": [h, w, c], "names": ["height", "width", "channels"],
                         "info": video_info(path, fps)}
    for key, dtype in DEFAULT_FEATURES.items():
        features[key] = {"dtype": dtype, "shape": [1], "names": None}

    arrays, fields = [], []
    for key in list(FEATURES) + list(DEFAULT_FEATURES):
        v = np.concatenate(columns[key])
        if key in FEATURES:
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), type=_arrow_type(FEATURES[key][0], v.shape[1])))
        else:
            arrays.append(pa.array(v.astype(DEFAULT_FEATURES[key])))
        fields.append(key)
    pq.write_table(pa.Table.from_arrays(arrays, names=fields), _mkparent(out / DATA_PATH.format(chunk_index=0, file_index=0)))
    pd.DataFrame({"task_index": list(tasks.values())}, index=pd.Index(list(tasks), name="task")).to_parquet(
        _mkparent(out / TASKS))
    pd.DataFrame(episode_rows).to_parquet(_mkparent(out / EPISODES), index=False)

    stats_all = {key: _merge_stats([(s[key], n) for s, n in ep_stats]) for key in ep_stats[0][0]}
    (out / STATS).write_text(json.dumps(stats_all, indent=2))
    info = {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type,
        "total_episodes": len(episode_rows), "total_frames": index, "total_tasks": len(tasks),
        "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_MB, "fps": fps,
        "splits": {"train": f"0:{len(episode_rows)}"}, "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if writers else None, "features": features,
    }
    (out / INFO).write_text(json.dumps(info, indent=4))
    return info


def _mkparent(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


# ------------------------------------------------------------------------------ reading


def read_info(root: str | Path) -> dict:
    """meta/info.json of a v3.0 dataset (checked)."""
    path = Path(root) / INFO
    if not path.is_file():
        raise DemoFormatError(f"{root}: no {INFO}; expected a LeRobotDataset v3.0 folder")
    info = json.loads(path.read_text())
    if info.get("codebase_version") != CODEBASE_VERSION:
        raise DemoFormatError(f"{root}: codebase_version {info.get('codebase_version')!r}, expected {CODEBASE_VERSION!r} "
                              "(convert older datasets with LeRobot's convert_dataset_v21_to_v30)")
    return info


def missing_features(info: dict) -> list[str]:
    """The features an import needs that the dataset lacks (or has with another shape)."""
    feats = info.get("features", {})
    missing = []
    for key in REQUIRED:
        want = len(FEATURES[key][1])
        got = feats.get(key)
        if got is None:
            missing.append(f"{key} ({want} values: {', '.join(FEATURES[key][1])})")
        elif list(got.get("shape", [])) != [want]:
            missing.append(f"{key} with shape [{want}] (has {got.get('shape')})")
    return missing


def read_episodes(
    root: str | Path,
    *,
    forward_kinematics: Callable[[np.ndarray], np.ndarray] | None = None,
    videos: bool = True,
) -> Iterator[RobotEpisode]:
    """Our episodes from a LeRobotDataset v3.0 (ours or LeRobot's writer's).

    Args:
        root: the dataset folder.
        forward_kinematics: (N, 7) joints -> (N, 4, 4) TCP poses, used when the dataset
            has no observation.ee_pose.
        videos: decode observation.images.* videos into `images`.

    Raises:
        DemoFormatError: not a v3.0 dataset, or missing features (all named).
    """
    import pandas as pd

    from demodiffusion_core.interop.lerobot_video import read_frames

    root = Path(root)
    info = read_info(root)
    missing = missing_features(info)
    feats = info["features"]
    if "observation.ee_pose" not in feats and forward_kinematics is None:
        missing.append("observation.ee_pose (7 values: x, y, z, qw, qx, qy, qz), or joint positions to compute it from")
    if missing:
        raise DemoFormatError(f"{root}: cannot import: missing {'; '.join(missing)}")
    fps = float(info["fps"])
    episodes = pd.read_parquet(root / "meta" / "episodes").sort_values("episode_index")
    tasks = pd.read_parquet(root / TASKS)
    task_of = {int(i): str(t) for t, i in zip(tasks.index, tasks["task_index"])}
    data = pd.read_parquet(root / "data")
    video_keys = [k for k, f in feats.items() if f.get("dtype") == "video"] if videos else []
    for _, row in episodes.iterrows():
        e = int(row["episode_index"])
        rows = data[data["episode_index"] == e].sort_values("frame_index")
        n = len(rows)
        if n != int(row["length"]):
            raise DemoFormatError(f"{root}: episode {e} has {n} frames in data/, its metadata says {int(row['length'])}")

        def col(key: str, rows=rows) -> np.ndarray:  # noqa: ANN001 - this episode's rows
            return np.stack(rows[key].to_numpy()).astype(np.float64)

        state = col("observation.state")
        q, grip = state[:, :7], state[:, 7]
        tcp = matrix_from_ee_pose(col("observation.ee_pose")) if "observation.ee_pose" in feats \
            else forward_kinematics(q)
        dq = col("observation.velocity") if "observation.velocity" in feats else np.gradient(q, 1 / fps, axis=0) \
            if n > 1 else np.zeros_like(q)
        actions = col("action")
        executed = col("action.executed") if "action.executed" in feats else actions.copy()
        images = {}
        for key in video_keys:
            path = root / info["video_path"].format(video_key=key, chunk_index=int(row[f"videos/{key}/chunk_index"]),
                                                    file_index=int(row[f"videos/{key}/file_index"]))
            start = float(row[f"videos/{key}/from_timestamp"])
            images[key.removeprefix(IMAGE_PREFIX)] = read_frames(path, start, n, fps)
        ti = int(rows["task_index"].iloc[0])
        extra = {k.split("/", 1)[1]: str(row[k]) for k in row.index if str(k).startswith("demodiffusion/")}
        yield RobotEpisode(q=q, dq=dq, gripper_opening=grip, tcp_pose=tcp, object_state=col("observation.environment_state"),
                           actions=actions, executed_actions=executed,
                           timestamps=rows["timestamp"].to_numpy().astype(np.float64), prompt=task_of.get(ti, ""),
                           task=extra.pop("task", ""), images=images, extra=extra)
