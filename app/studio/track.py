"""What the timeline plays: a robot (and optionally a hand) over time.

A `Track` is built from a demo (the IK of its retargeted poses, the human hand) or from
a rollout's log (the robot's measured joints), so one timeline and one scene serve
both: scrubbing a demo and replaying a rollout.

Units: seconds, radians, metres; world = robot base frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demodiffusion_core.checks import as_array, check_timestamps, same_length
from demodiffusion_core.errors import ValidationError

#: Panda finger travel, metres per finger (0 = closed, 0.04 = open).
FINGER_OPEN_M = 0.04


@dataclass(frozen=True, eq=False)
class Track:
    """A timeline's content.

    Attributes:
        label: what it is ("demo <name>", "rollout <id>").
        timestamps: (T,) seconds, strictly increasing.
        q: (T, 7) arm joints, radians.
        finger: (T,) finger position per finger, metres in [0, 0.04] (0 = closed).
        tcp: (T, 3) TCP positions, metres.
        hand: (T, 21, 3) hand keypoints (NaN where not measured), or None.
        objects: body -> (T, 4, 4) world poses of the task's objects (a replayed
            rollout's log), or None (a demo: the objects stay where the scene put them).
    """

    label: str
    timestamps: np.ndarray
    q: np.ndarray
    finger: np.ndarray
    tcp: np.ndarray
    hand: np.ndarray | None = None
    objects: dict[str, np.ndarray] | None = None

    def __post_init__(self) -> None:
        ts = as_array("timestamps", self.timestamps, (None,))
        if len(ts) == 0:
            raise ValidationError(f"{self.label}: 0 frames, expected at least 1")
        check_timestamps("timestamps", ts)
        q = as_array("q", self.q, (None, 7))
        finger = np.clip(as_array("finger", self.finger, (None,)), 0.0, FINGER_OPEN_M)
        tcp = as_array("tcp", self.tcp, (None, 3))
        arrays, names = [ts, q, finger, tcp], ["timestamps", "q", "finger", "tcp"]
        if self.hand is not None:
            hand = np.asarray(self.hand, dtype=np.float64)
            if hand.shape != (len(ts), 21, 3):
                raise ValidationError(f"hand: shape {hand.shape}, expected ({len(ts)}, 21, 3)")
            object.__setattr__(self, "hand", hand)
        for body, poses in (self.objects or {}).items():
            if np.shape(poses) != (len(ts), 4, 4):
                raise ValidationError(f"objects[{body!r}]: shape {np.shape(poses)}, expected ({len(ts)}, 4, 4)")
        same_length(names, arrays)
        for name, value in zip(names, arrays):
            object.__setattr__(self, name, value)

    @property
    def num_frames(self) -> int:
        return len(self.timestamps)

    @property
    def duration(self) -> float:
        return float(self.timestamps[-1] - self.timestamps[0])

    def frame_at(self, seconds: float) -> int:
        """Index of the last frame at or before `seconds` from the start (clamped)."""
        t = self.timestamps[0] + seconds
        return int(np.clip(np.searchsorted(self.timestamps, t, side="right") - 1, 0, self.num_frames - 1))


def finger_from_closing(closing: np.ndarray) -> np.ndarray:
    """(T,) finger position in metres from a gripper closing command in [0, 1] (1 = closed)."""
    return FINGER_OPEN_M * (1.0 - np.clip(np.asarray(closing, dtype=np.float64), 0.0, 1.0))
