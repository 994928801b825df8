"""Physical plausibility of a demo, on the real release demo and on the ways a person
gets it wrong (units, frame, not a hand), with the messages they read."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.errors import DemoFormatError
from demodiffusion_core.hand.io import load_release_npy
from demodiffusion_core.hand.plausibility import (
    ImplausibleDemoError,
    SuspiciousDemoError,
    check_demo,
    check_hand,
    check_keypoint_bytes,
    check_reach,
    format_length,
    require_plausible,
)
from demodiffusion_core.types import HandTrajectory


@pytest.fixture(scope="module")
def keypoints(real_demo_path) -> np.ndarray:
    return np.load(real_demo_path)


def hand(kp: np.ndarray) -> HandTrajectory:
    return HandTrajectory.from_keypoints(np.asarray(kp, dtype=np.float64), rate_hz=15.0)


def test_the_real_demo_is_plausible(keypoints, real_demo_path) -> None:
    assert check_hand(load_release_npy(real_demo_path)[0]) == ()
    assert check_demo(hand(keypoints), np.ones(len(keypoints), bool)) == ()


@pytest.mark.parametrize("case, transform, needles", [
    ("scaled 1e6", lambda kp: kp * 1e6, ["km", "1e+06 times too large"]),
    ("int64 millimetres", lambda kp: np.round(kp * 1000).astype(np.int64), ["millimetres", "multiply them by 0.001"]),
    ("centimetres", lambda kp: kp * 100, ["centimetres"]),
    ("inches", lambda kp: kp / 0.0254, ["inches"]),
    ("shifted 5 m", lambda kp: kp + np.array([5.0, 0.0, 0.0]), ["5.", " m from the robot base", "not in the robot base frame"]),
    ("collapsed", lambda kp: np.repeat(kp[:, :1], 21, axis=1), ["collapse onto one point"]),
])
def test_impossible_demos_name_the_unit_or_distance(keypoints, case, transform, needles) -> None:
    findings = check_hand(hand(transform(keypoints)))
    assert [f.level for f in findings] == ["impossible"], findings
    for needle in needles:
        assert needle in findings[0].message, (case, findings[0].message)
    with pytest.raises(ImplausibleDemoError):
        require_plausible(findings, force=True)  # force never stores the impossible


def test_shift_distance_is_the_measured_one(keypoints) -> None:
    shifted = keypoints + np.array([5.0, 0.0, 0.0])
    wrist = np.nanmedian(np.linalg.norm(shifted[:, 0], axis=-1))
    (finding,) = check_hand(hand(shifted))
    assert format_length(wrist) in finding.message


def test_random_points_of_hand_size_are_suspicious(keypoints) -> None:
    rng = np.random.default_rng(0)
    centre = np.nanmedian(keypoints[:, 0], axis=0)
    points = centre + rng.uniform(-0.06, 0.06, keypoints.shape)  # a hand-sized cloud, no skeleton
    findings = check_hand(hand(points))
    assert [f.code for f in findings] == ["not_a_hand"] and findings[0].level == "suspicious", findings
    with pytest.raises(SuspiciousDemoError, match="force=true"):
        require_plausible(findings)
    assert require_plausible(findings, force=True) == (findings[0].message,)


def test_reach_is_suspicious_for_most_frames_only() -> None:
    assert check_reach(np.r_[np.ones(150, bool), np.zeros(132, bool)]) is None  # 47 % out: fine
    finding = check_reach(np.r_[np.ones(100, bool), np.zeros(182, bool)])
    assert finding.level == "suspicious" and "182 of 282 frames" in finding.message


@pytest.mark.parametrize("data, needle", [(b"", "empty"), (np.random.default_rng(1).bytes(300), "not a keypoint file"),
                                          (b"GIF89a....", "not a keypoint file")])
def test_file_that_is_no_keypoint_format(data, needle) -> None:
    with pytest.raises(DemoFormatError, match=needle) as info:
        check_keypoint_bytes(data, "x.npy")
    assert "allow_pickle" not in str(info.value)


def test_format_length() -> None:
    assert format_length(885_000.0) == "885 km"
    assert format_length(5.54) == "5.54 m"
    assert format_length(0.085) == "8.5 cm"
    assert format_length(0.003) == "3 mm"
