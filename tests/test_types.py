"""Construction-time validation of the core data types (DESIGN.md section 4)."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.types import (
    ActionChunk,
    HandTrajectory,
    RetargetParams,
)

T = 10


def _kp(n: int = T) -> np.ndarray:
    rng = np.random.default_rng(0)
    return rng.uniform(0.1, 0.6, size=(n, 21, 3))


def _hand(**changes):
    fields = dict(
        keypoints=_kp(), valid=np.ones((T, 21), bool),
        timestamps=np.arange(T) / 15.0, rate_hz=15.0,
    )
    fields.update(changes)
    return HandTrajectory(**fields)


# --- HandTrajectory ------------------------------------------------------------------

def test_hand_trajectory_valid_construction_keeps_values():
    kp = _kp()
    traj = _hand(keypoints=kp)
    np.testing.assert_array_equal(traj.keypoints, kp)
    assert traj.keypoints.dtype == np.float64
    assert traj.num_frames == T
    assert traj.handedness == "right"
    assert traj.rate_hz == 15.0
    # default confidence: 1 where valid, 0 where not
    np.testing.assert_array_equal(traj.confidence, np.ones((T, 21)))


@pytest.mark.parametrize("shape", [(T, 20, 3), (T, 21, 2), (T, 21), (T, 21, 3, 1), (21, 3)])
def test_hand_trajectory_rejects_wrong_keypoint_shape(shape):
    with pytest.raises(ValidationError, match="keypoints"):
        _hand(keypoints=np.zeros(shape))


def test_hand_trajectory_rejects_zero_frames():
    with pytest.raises(ValidationError, match="keypoints"):
        HandTrajectory(np.zeros((0, 21, 3)), np.zeros((0, 21), bool), np.zeros(0), 15.0)


@pytest.mark.parametrize("shape", [(T, 20), (T,), (T, 21, 1)])
def test_hand_trajectory_rejects_wrong_valid_shape(shape):
    with pytest.raises(ValidationError, match="valid"):
        _hand(valid=np.ones(shape, bool))


def test_hand_trajectory_rejects_timestamps_length_mismatch():
    with pytest.raises(ValidationError) as exc:
        _hand(timestamps=np.arange(T - 1) / 15.0)
    msg = str(exc.value)
    assert "timestamps" in msg and "keypoints" in msg


@pytest.mark.parametrize("n_valid", [T - 1, T + 1, 1])
def test_hand_trajectory_rejects_valid_length_mismatch(n_valid):
    # `valid` with a different frame count than `keypoints` must be a ValidationError
    # that names both fields, not a numpy broadcasting/indexing error.
    with pytest.raises(ValidationError) as exc:
        _hand(valid=np.ones((n_valid, 21), bool))
    msg = str(exc.value)
    assert "valid" in msg and "keypoints" in msg


def test_hand_trajectory_rejects_2d_timestamps():
    with pytest.raises(ValidationError, match="timestamps"):
        _hand(timestamps=np.arange(T)[:, None] / 15.0)


@pytest.mark.parametrize("bad", ["repeat", "decrease"])
def test_hand_trajectory_rejects_non_increasing_timestamps(bad):
    ts = np.arange(T) / 15.0
    if bad == "repeat":
        ts[5] = ts[4]
    else:
        ts[5] = ts[4] - 0.01
    with pytest.raises(ValidationError, match="timestamps.*increasing"):
        _hand(timestamps=ts)


def test_hand_trajectory_rejects_nan_timestamps():
    ts = np.arange(T) / 15.0
    ts[3] = np.nan
    with pytest.raises(ValidationError, match="timestamps"):
        _hand(timestamps=ts)


@pytest.mark.parametrize("hand", ["Right", "both", "", None, "l"])
def test_hand_trajectory_rejects_bad_handedness(hand):
    with pytest.raises(ValidationError, match="handedness"):
        _hand(handedness=hand)


def test_hand_trajectory_accepts_left():
    assert _hand(handedness="left").handedness == "left"


@pytest.mark.parametrize("rate", [0.0, -15.0, np.nan, np.inf])
def test_hand_trajectory_rejects_bad_rate(rate):
    with pytest.raises(ValidationError, match="rate_hz"):
        _hand(rate_hz=rate)


@pytest.mark.parametrize("value", [-0.01, 1.01, np.nan])
def test_hand_trajectory_rejects_confidence_outside_unit_interval(value):
    conf = np.full((T, 21), 0.5)
    conf[2, 3] = value
    with pytest.raises(ValidationError, match="confidence"):
        _hand(confidence=conf)


def test_hand_trajectory_rejects_confidence_wrong_shape():
    with pytest.raises(ValidationError, match="confidence"):
        _hand(confidence=np.full((T - 1, 21), 0.5))


def test_hand_trajectory_accepts_confidence_bounds():
    conf = np.zeros((T, 21))
    conf[::2] = 1.0
    traj = _hand(confidence=conf)
    np.testing.assert_array_equal(traj.confidence, conf)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_hand_trajectory_rejects_valid_but_not_finite(value):
    kp = _kp()
    kp[4, 7, 1] = value
    with pytest.raises(ValidationError, match="frame 4 keypoint 7"):
        _hand(keypoints=kp)


def test_hand_trajectory_invalid_entries_become_nan():
    kp = _kp()
    valid = np.ones((T, 21), bool)
    valid[3, 5] = False
    kp[4, 6] = np.nan
    valid[4, 6] = False
    traj = _hand(keypoints=kp, valid=valid)
    assert np.isnan(traj.keypoints[3, 5]).all()  # a finite value under valid=False is erased
    assert np.isnan(traj.keypoints[4, 6]).all()
    assert np.isfinite(traj.keypoints[valid]).all()
    assert traj.confidence[3, 5] == 0.0 and traj.confidence[0, 0] == 1.0


def test_hand_trajectory_from_keypoints_marks_nan_invalid():
    kp = _kp()
    kp[2, 9, 0] = np.nan  # one coordinate missing makes the whole keypoint invalid
    traj = HandTrajectory.from_keypoints(kp, rate_hz=30.0, handedness="left")
    assert not traj.valid[2, 9]
    assert traj.valid.sum() == T * 21 - 1
    assert np.isnan(traj.keypoints[2, 9]).all()
    np.testing.assert_allclose(traj.timestamps, np.arange(T) / 30.0)
    assert traj.handedness == "left"


def test_hand_trajectory_arrays_are_read_only():
    traj = _hand()
    for name in ("keypoints", "valid", "timestamps", "confidence"):
        arr = getattr(traj, name)
        assert not arr.flags.writeable, name
        with pytest.raises(ValueError):
            arr[0] = 0


def test_hand_trajectory_does_not_alias_inputs():
    kp = _kp()
    valid = np.ones((T, 21), bool)
    ts = np.arange(T) / 15.0
    traj = _hand(keypoints=kp, valid=valid, timestamps=ts)
    kp[0, 0, 0] = 99.0
    valid[1, 1] = False
    ts[0] = -5.0
    assert traj.keypoints[0, 0, 0] != 99.0
    assert traj.valid[1, 1]
    assert traj.timestamps[0] == 0.0


def test_hand_trajectory_is_frozen():
    traj = _hand()
    with pytest.raises(AttributeError):
        traj.rate_hz = 30.0  # type: ignore[misc]


def test_hand_trajectory_replace_revalidates():
    traj = _hand()
    assert traj.replace(handedness="left").handedness == "left"
    with pytest.raises(ValidationError, match="rate_hz"):
        traj.replace(rate_hz=-1.0)


# --- RetargetParams ------------------------------------------------------------------

def test_retarget_params_defaults():
    p = RetargetParams()
    assert p.variant == "all-fingers"
    assert p.smoothing == "zero-phase"
    assert p.close_threshold == 0.8
    assert p.tool_offset == (0.0, 0.0, 0.0)


@pytest.mark.parametrize(
    "changes, field",
    [
        (dict(variant="three-finger"), "variant"),
        (dict(variant=""), "variant"),
        (dict(smoothing="kalman"), "smoothing"),
        (dict(smoothing="zero_phase"), "smoothing"),
        (dict(close_threshold=-0.1), "close_threshold"),
        (dict(close_threshold=1.1), "close_threshold"),
        (dict(close_threshold=np.nan), "close_threshold"),
        (dict(max_width=0.0), "max_width"),
        (dict(max_width=-0.08), "max_width"),
        (dict(max_width=np.inf), "max_width"),
        (dict(ema_alpha=0.0), "ema_alpha"),
        (dict(ema_alpha=1.5), "ema_alpha"),
        (dict(cutoff_hz=0.0), "cutoff_hz"),
        (dict(max_gap_s=-0.1), "max_gap_s"),
        (dict(outlier_threshold=-0.01), "outlier_threshold"),
        (dict(outlier_window=0), "outlier_window"),
        (dict(outlier_window=8), "outlier_window"),
        (dict(outlier_window=-3), "outlier_window"),
        (dict(tool_offset=(0.0, 0.0)), "tool_offset"),
        (dict(tool_offset=(0.0, np.nan, 0.0)), "tool_offset"),
    ],
)
def test_retarget_params_rejects(changes, field):
    with pytest.raises(ValidationError, match=field):
        RetargetParams(**changes)


def test_retarget_params_rejects_non_integer_outlier_window():
    # "an odd number of frames": 2.5 frames is not one (2.5 % 2 == 0.5 slips through).
    with pytest.raises(ValidationError, match="outlier_window"):
        RetargetParams(outlier_window=2.5)  # type: ignore[arg-type]


@pytest.mark.parametrize("value", [0.0, 1.0])
def test_retarget_params_close_threshold_bounds_accepted(value):
    assert RetargetParams(close_threshold=value).close_threshold == value


def test_retarget_params_accepts_variants_and_outlier_disable():
    p = RetargetParams(variant="thumb-index", smoothing="ema", outlier_threshold=0.0, outlier_window=1)
    assert p.variant == "thumb-index" and p.outlier_threshold == 0.0


# --- ActionChunk ---------------------------------------------------------------------

def test_action_chunk_accessors():
    a = np.zeros((10, 8))
    a[:, :7] = np.arange(7) * 0.1
    a[:, 7] = np.linspace(0, 1, 10)
    chunk = ActionChunk(a)
    assert chunk.horizon == 10
    assert chunk.rate_hz == 15.0
    np.testing.assert_array_equal(chunk.joint_velocities, a[:, :7])
    np.testing.assert_array_equal(chunk.gripper, a[:, 7])
    assert not chunk.actions.flags.writeable


@pytest.mark.parametrize("value", [-0.01, 1.01])
def test_action_chunk_rejects_gripper_outside_unit_interval(value):
    a = np.zeros((10, 8))
    a[3, 7] = value
    with pytest.raises(ValidationError, match="gripper"):
        ActionChunk(a)


@pytest.mark.parametrize("shape", [(10, 7), (10, 9), (8,), (10, 8, 1)])
def test_action_chunk_rejects_wrong_width(shape):
    with pytest.raises(ValidationError, match="actions"):
        ActionChunk(np.zeros(shape))


def test_action_chunk_rejects_non_finite_and_bad_rate():
    a = np.zeros((10, 8))
    a[0, 0] = np.nan
    with pytest.raises(ValidationError, match="actions"):
        ActionChunk(a)
    with pytest.raises(ValidationError, match="rate_hz"):
        ActionChunk(np.zeros((10, 8)), rate_hz=0.0)
