"""Does a tracked hand make physical sense as a demonstration for the Panda?

Two levels of finding, each with a message a person can act on:
- *impossible*: the data cannot be a human hand in the robot base frame in metres.
  The hand's scale is checked through the median wrist-to-knuckle distance (keypoint 0
  to 5, 9, 13, 17; an adult's is 8-9 cm, the release demo's 8.5 cm): a scale that
  matches millimetres, centimetres or inches names that unit, any other the factor it
  is off by. A hand of the right size whose wrist lies metres from the robot base
  (the Panda reaches 0.855 m) is not in the robot's frame.
- *suspicious*: it may be a hand, but something is off: bone lengths that change a lot
  from frame to frame (a rigid hand's stay within a few per cent; random points or a
  broken tracker vary by a quarter or more), or a demo the arm cannot follow for most
  of its frames (`check_reach`, after IK).

`check_hand` returns every finding; `require_plausible` raises `ImplausibleDemoError`
for an impossible one and `SuspiciousDemoError` for a suspicious one unless forced.
Both are `ValidationError`s (HTTP 422 in the studio's API).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from demodiffusion_core.errors import DemoFormatError, ValidationError
from demodiffusion_core.types import HandTrajectory

#: Wrist-to-knuckle (metacarpal) pairs: keypoint 0 to the index, middle, ring, pinky bases.
PALM_PAIRS: tuple[tuple[int, int], ...] = ((0, 5), (0, 9), (0, 13), (0, 17))
#: Bones along each finger (wrist to tip), for the rigidity check.
FINGER_BONES: tuple[tuple[int, int], ...] = tuple(
    (a, b) for chain in ((0, 1, 2, 3, 4), (0, 5, 6, 7, 8), (0, 9, 10, 11, 12), (0, 13, 14, 15, 16), (0, 17, 18, 19, 20))
    for a, b in zip(chain[:-1], chain[1:]))
#: Median wrist-to-knuckle distance of a plausible human hand, metres (child to large adult).
PALM_RANGE_M = (0.04, 0.16)
#: A typical adult's, metres (the release demo: 0.085).
PALM_TYPICAL_M = 0.085
#: Units a hand of the right size may have been written in by mistake: name, metres per unit.
UNITS: tuple[tuple[str, float], ...] = (("millimetres", 1e-3), ("centimetres", 1e-2), ("inches", 0.0254))
#: The Panda's reach from its base, metres (Franka's data sheet).
PANDA_REACH_M = 0.855
#: A wrist farther than this from the robot base (median over frames) is not in its frame, metres.
MAX_WRIST_DISTANCE_M = 2.0
#: Median relative frame-to-frame spread of bone lengths above which the points are not a rigid hand.
MAX_BONE_SPREAD = 0.2
#: A demo is suspicious when more than this fraction of its frames is out of the arm's reach.
MAX_UNREACHABLE_FRACTION = 0.5

Level = Literal["impossible", "suspicious"]


@dataclass(frozen=True)
class Finding:
    """One thing wrong with a demo.

    Attributes:
        level: "impossible" (refused) or "suspicious" (refused unless forced).
        code: a short stable name ("scale", "distance", "not_a_hand", "reach").
        message: what was seen and what was expected, for a person.
    """

    level: Level
    code: str
    message: str


class ImplausibleDemoError(ValidationError):
    """The keypoints cannot be a human hand in the robot base frame, in metres."""


class SuspiciousDemoError(ValidationError):
    """The keypoints may be a hand, but the demo looks wrong (stored only when forced)."""


def format_length(metres: float) -> str:
    """A distance with a unit a person reads at a glance: 850 km, 5.6 m, 8.5 cm, 3 mm."""
    m = abs(float(metres))
    if not np.isfinite(m):
        return "infinite"
    if m >= 1e3:
        return f"{metres / 1e3:.3g} km"
    if m >= 1.0:
        return f"{metres:.3g} m"
    if m >= 0.01:
        return f"{metres * 100:.3g} cm"
    return f"{metres * 1e3:.3g} mm"


def _times(factor: float) -> str:
    """'7.7 times', '1e+06 times' (a power of ten from 100 on)."""
    return f"{factor:.2g} times" if factor < 100 else f"1e{int(round(np.log10(factor))):+03d} times"


def _median_distance(kp: np.ndarray, pairs: tuple[tuple[int, int], ...]) -> np.ndarray:
    """(len(pairs),) median over frames of each pair's distance (NaN where never both seen)."""
    d = np.stack([np.linalg.norm(kp[:, a] - kp[:, b], axis=-1) for a, b in pairs], axis=1)
    with np.errstate(all="ignore"):
        return np.nanmedian(d, axis=0) if np.isfinite(d).any() else np.full(len(pairs), np.nan)


def _scale_finding(palm: float) -> Finding | None:
    lo, hi = PALM_RANGE_M
    if lo <= palm <= hi:
        return None
    seen = f"the median wrist-to-knuckle distance, read as metres, is {format_length(palm)} (a human hand's: {lo * 100:g}-{hi * 100:g} cm)"
    for unit, metres in UNITS:
        if lo <= palm * metres <= hi:
            return Finding("impossible", "scale", f"{seen}: the keypoints look like {unit}, not metres; "
                           f"multiply them by {metres:g} (expected metres in the robot base frame)")
    if palm <= 0.0:
        return Finding("impossible", "not_a_hand", f"{seen}: every frame's keypoints collapse onto one point; "
                       "expected 21 distinct hand keypoints in metres")
    factor = palm / PALM_TYPICAL_M
    size = f"about {_times(factor)} too large" if factor > 1 else f"about {_times(1 / factor)} too small"
    return Finding("impossible", "scale", f"{seen}: the keypoints are {size} for a hand in metres; "
                   "expected 21 hand keypoints in metres in the robot base frame")


def check_hand(hand: HandTrajectory) -> tuple[Finding, ...]:
    """Scale, distance from the robot base and rigidity of a tracked hand (see the
    module docstring); empty when nothing looks wrong."""
    kp = np.asarray(hand.keypoints, dtype=np.float64)
    palm = float(np.nanmedian(_median_distance(kp, PALM_PAIRS))) if np.isfinite(kp).any() else float("nan")
    if not np.isfinite(palm):
        return (Finding("impossible", "not_a_hand", "the wrist and the knuckles (keypoints 0, 5, 9, 13, 17) are never "
                        "measured together; expected a tracked hand"),)
    scale = _scale_finding(palm)
    if scale is not None:
        return (scale,)  # distances and bones mean nothing at the wrong scale
    findings: list[Finding] = []
    with np.errstate(all="ignore"):
        wrist = float(np.nanmedian(np.linalg.norm(kp[:, 0], axis=-1)))
    if np.isfinite(wrist) and wrist > MAX_WRIST_DISTANCE_M:
        findings.append(Finding(
            "impossible", "distance",
            f"the wrist is {format_length(wrist)} from the robot base (median over frames); the Panda reaches "
            f"{format_length(PANDA_REACH_M)}: the keypoints are not in the robot base frame (expected metres from the "
            "robot's base, where the demo was recorded)"))
    lengths = np.stack([np.linalg.norm(kp[:, a] - kp[:, b], axis=-1) for a, b in FINGER_BONES], axis=1)
    with np.errstate(all="ignore"):
        median = np.nanmedian(lengths, axis=0)
        spread = float(np.nanmedian(np.nanmedian(np.abs(lengths - median) / median, axis=0)))
    if np.isfinite(spread) and spread > MAX_BONE_SPREAD:
        findings.append(Finding(
            "suspicious", "not_a_hand",
            f"the bone lengths change by {100 * spread:.0f} % from frame to frame (median); a hand's bones keep their "
            f"length (the release demo's: 3 %, limit {100 * MAX_BONE_SPREAD:.0f} %): these points may not be a tracked "
            "hand in the usual 21-keypoint order"))
    return tuple(findings)


def check_reach(reachable: np.ndarray) -> Finding | None:
    """A finding when more than `MAX_UNREACHABLE_FRACTION` of the frames is out of the
    arm's reach (`reachable`: (T,) bool, the IK's verdict per frame)."""
    reachable = np.asarray(reachable, dtype=bool).reshape(-1)
    if len(reachable) == 0:
        return None
    out = int((~reachable).sum())
    if out / len(reachable) <= MAX_UNREACHABLE_FRACTION:
        return None
    return Finding("suspicious", "reach",
                   f"{out} of {len(reachable)} frames are out of the robot's reach (IK finds no joints within 5 mm and "
                   f"2 deg); expected a demo the Panda can follow (it reaches {format_length(PANDA_REACH_M)} from its base)")


def check_demo(hand: HandTrajectory, reachable: np.ndarray) -> tuple[Finding, ...]:
    """Every finding of a retargeted demo: `check_hand`, then `check_reach`."""
    reach = check_reach(reachable)
    return check_hand(hand) + ((reach,) if reach is not None else ())


#: How the two keypoint file formats start: a .npy's magic, a zip archive's (our .npz).
NPY_MAGIC = b"\x93NUMPY"
ZIP_MAGIC = b"PK"


def check_keypoint_bytes(data: bytes, label: str) -> None:
    """Refuse, before any parser sees it, a file that is neither a .npy nor an .npz.

    Raises:
        DemoFormatError: empty, or neither magic at its start.
    """
    if not data:
        raise DemoFormatError(f"{label}: the file is empty; expected the release's (T, 21, 3) .npy or our .npz")
    if not (data.startswith(NPY_MAGIC) or data.startswith(ZIP_MAGIC)):
        raise DemoFormatError(f"{label}: not a keypoint file (it starts with {data[:8]!r}, neither a NumPy .npy nor an "
                              ".npz archive); expected the release's (T, 21, 3) .npy or our .npz")


def require_plausible(findings: tuple[Finding, ...] | list[Finding], *, force: bool = False, what: str = "demo") -> tuple[str, ...]:
    """Raise for what may not be stored; returns the messages of what is only suspicious
    (to keep as warnings when `force`).

    Raises:
        ImplausibleDemoError: some finding is impossible (`force` does not help).
        SuspiciousDemoError: some finding is suspicious and `force` is False.
    """
    impossible = [f.message for f in findings if f.level == "impossible"]
    if impossible:
        raise ImplausibleDemoError(f"{what}: " + "; ".join(impossible))
    suspicious = tuple(f.message for f in findings if f.level == "suspicious")
    if suspicious and not force:
        raise SuspiciousDemoError(f"{what}: " + "; ".join(suspicious) + ". If this is what you meant, send it again "
                                  "with force=true to store it with this warning")
    return suspicious
