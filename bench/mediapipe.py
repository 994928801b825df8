"""Benchmark: MediaPipe Hands frames per second at 640x480 on this CPU.

Measured on three kinds of frame, each in static-image mode (`estimate`: palm
detection on every frame) and video mode (`estimate_video`: tracking seeds each frame
from the last):
- blank: a uniform grey frame (palm detection only, finds nothing);
- noise: uniform random pixels (same, on a busy image);
- hand: `drawn_hand`, a flat drawing of an open right hand (skin-coloured palm,
  fingers and thumb) that MediaPipe does detect, moving 4 px a frame.
Video mode builds and closes a fresh graph per call (about 0.1 s, included: that is
what a video costs). The 1-minute load average is reported, because on a shared
machine other work slows every figure.
  No photograph of a real hand ships with the installed packages, so the drawing is
  the stand-in; the figure for it includes the landmark model.

`drawn_hand` also returns where it drew each of the 21 keypoints, so the tests use it
to check MediaPipe's pixel conversion and handedness on a real detection.
"""
from __future__ import annotations

import os
import time

import cv2
import numpy as np

from demodiffusion_core.hand.estimators.mediapipe import MediaPipeConfig, MediaPipeEstimator

WIDTH, HEIGHT = 640, 480
_SKIN_BGR = (120, 160, 220)
_CREASE_BGR = (100, 135, 195)
_BACKGROUND_BGR = (200, 210, 220)
#: Fingers index, middle, ring, pinky: base and tip offsets (pixels at scale 1) and radius.
_FINGERS = (((45, -50), (65, -170), 16), ((15, -57), (22, -200), 18), ((-18, -55), (-22, -195), 18),
            ((-50, -45), (-70, -170), 17))


def drawn_hand(
    width: int = WIDTH, height: int = HEIGHT, scale: float = 0.8, center: tuple[float, float] = (320, 300)
) -> tuple[np.ndarray, np.ndarray]:
    """A flat drawing of an open right hand, palm to the camera, fingers up.

    Args:
        width, height: image size, pixels.
        scale: hand size (1 = about 300 px from wrist to middle fingertip; MediaPipe
            finds it at 0.6-0.9 of that on a 640x480 frame).
        center: palm centre, pixels.

    Returns:
        (rgb (H, W, 3) uint8, keypoints (21, 2) pixels where each keypoint was drawn,
        in MediaPipe's order: wrist, thumb CMC-MCP-IP-tip, then index, middle, ring,
        pinky MCP-PIP-DIP-tip).
    """
    cx, cy = center
    s = scale
    img = np.full((height, width, 3), _BACKGROUND_BGR, np.uint8)

    def px(dx: float, dy: float) -> np.ndarray:
        return np.array([cx + dx * s, cy + dy * s])

    def ipt(p: np.ndarray) -> tuple[int, int]:
        return int(round(p[0])), int(round(p[1]))

    forearm = np.array([px(-45, 90), px(45, 90), [cx + 55 * s, height], [cx - 55 * s, height]], np.int32)
    cv2.fillConvexPoly(img, forearm, _SKIN_BGR)
    palm = np.array([px(-60, 20), px(-55, -50), px(50, -55), px(65, 10), px(40, 100), px(-40, 100)], np.int32)
    cv2.fillPoly(img, [palm], _SKIN_BGR)
    keypoints = [px(0, 100)]
    thumb = [px(60, 60), px(115, 5), px(140, -45)]
    cv2.line(img, ipt(thumb[0]), ipt(thumb[1]), _SKIN_BGR, int(40 * s))
    cv2.line(img, ipt(thumb[1]), ipt(thumb[2]), _SKIN_BGR, int(34 * s))
    cv2.circle(img, ipt(thumb[2]), int(17 * s), _SKIN_BGR, -1)
    keypoints += [px(30, 75), thumb[0], thumb[1], thumb[2] + (thumb[2] - thumb[1]) * 0.25]
    for (bx, by), (tx, ty), r in _FINGERS:
        base, tip = px(bx, by), px(tx, ty)
        cv2.line(img, ipt(base), ipt(tip), _SKIN_BGR, int(2 * r * s))
        cv2.circle(img, ipt(tip), int(r * s), _SKIN_BGR, -1)
        joints = [base + f * (tip - base) for f in (0.45, 0.72)]
        for p in joints:
            half = r * s * 0.7
            cv2.line(img, ipt(p - [half, 0]), ipt(p + [half, 0]), _CREASE_BGR, 2)
        keypoints += [base, *joints, tip]
    img = cv2.GaussianBlur(img, (5, 5), 0)
    return np.ascontiguousarray(img[:, :, ::-1]), np.array(keypoints)


def _frames(kind: str, count: int, rng: np.random.Generator) -> list[np.ndarray]:
    if kind == "blank":
        return [np.full((HEIGHT, WIDTH, 3), 128, np.uint8)] * count
    if kind == "noise":
        return [rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8) for _ in range(count)]
    return [drawn_hand(center=(260 + 4 * abs(i % 60 - 30), 300))[0] for i in range(count)]


def _measure(est: MediaPipeEstimator, images: list[np.ndarray], repeats: int) -> dict:
    best_static = best_video = float("inf")
    found = 0
    for _ in range(max(1, repeats)):
        start = time.perf_counter()
        found = sum(est.estimate(im) is not None for im in images)
        best_static = min(best_static, time.perf_counter() - start)
        start = time.perf_counter()
        vk = est.estimate_video(images)
        best_video = min(best_video, time.perf_counter() - start)
    return {"static_fps": len(images) / best_static, "video_fps": len(images) / best_video,
            "static_detected": found, "video_detected": int(vk.detected.sum())}


#: Rows of the benchmark: (key, frame kind, max_num_hands).
ROWS = (("blank", "blank", 2), ("noise", "noise", 2), ("hand", "hand", 2), ("hand_1", "hand", 1))


def run(repeats: int = 5, frames: int = 60) -> dict:
    """Frames per second of `estimate` and `estimate_video` on blank, noise and hand
    frames with the default settings (max_num_hands 2), and on hand frames with
    max_num_hands 1 ("hand_1": video mode then tracks instead of also running the palm
    detector every frame to look for a second hand)."""
    rng = np.random.default_rng(0)
    out: dict = {"width": WIDTH, "height": HEIGHT, "frames": frames, "repeats": repeats,
                 "model_complexity": MediaPipeConfig().model_complexity, "cpu_count": os.cpu_count(),
                 "load_average_1min_before": os.getloadavg()[0]}
    images = {kind: _frames(kind, frames, rng) for kind in ("blank", "noise", "hand")}
    for key, kind, hands in ROWS:
        with MediaPipeEstimator(MediaPipeConfig(hand=None, max_num_hands=hands)) as est:
            est.estimate(images["blank"][0])  # load the graph once
            out[key] = _measure(est, images[kind], repeats) | {"max_num_hands": hands}
    out["load_average_1min_after"] = os.getloadavg()[0]
    return out


def describe(r: dict) -> str:
    lines = [f"MediaPipe Hands at {r['width']}x{r['height']}, model_complexity {r['model_complexity']}, "
             f"best of {r['repeats']} x {r['frames']} frames, {r['cpu_count']} CPUs, load average "
             f"{r['load_average_1min_before']:.1f} -> {r['load_average_1min_after']:.1f}"]
    for key, _, hands in ROWS:
        k = r[key]
        lines.append(f"  {key:6s} (max {hands} hands): static {k['static_fps']:6.1f} fps ({k['static_detected']}/{r['frames']} found), "
                     f"video {k['video_fps']:6.1f} fps ({k['video_detected']}/{r['frames']} found)")
    return "\n".join(lines)
