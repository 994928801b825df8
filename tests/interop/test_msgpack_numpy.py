"""Our msgpack-numpy codec against openpi's own (openpi_client.msgpack_numpy): the same
bytes on the wire, each reads the other's."""
from __future__ import annotations

import numpy as np
import pytest

from demodiffusion_core.errors import ValidationError
from demodiffusion_core.interop import msgpack_numpy as ours

openpi = pytest.importorskip("openpi_client.msgpack_numpy")


def _message() -> dict:
    rng = np.random.default_rng(0)
    return {
        "observation": rng.normal(size=(2, 28)),
        "init_actions": rng.normal(size=(10, 8)).astype(np.float32),
        "ids": np.arange(12, dtype=np.int64).reshape(3, 4),
        "mask": np.array([True, False, True]),
        "image": rng.integers(0, 255, (4, 5, 3), dtype=np.uint8),
        "empty": np.zeros((0, 8)),
        "noise_level": np.float64(0.4),
        "seed": np.int32(7),
        "prompt": "close the laptop",
        "nested": {"a": [1, 2.5, "x"], "b": None},
    }


def _assert_same(a, b) -> None:
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    elif isinstance(a, np.generic):
        assert type(a) is type(b) and a == b
    else:
        assert a == b


def test_same_bytes_as_openpi() -> None:
    msg = _message()
    assert ours.packb(msg) == openpi.packb(msg)


def test_each_reads_the_other() -> None:
    msg = _message()
    _assert_same(ours.unpackb(openpi.packb(msg)), openpi.unpackb(openpi.packb(msg)))
    _assert_same(openpi.unpackb(ours.packb(msg)), ours.unpackb(ours.packb(msg)))
    back = ours.unpackb(ours.packb(msg))
    for key in ("observation", "init_actions", "ids", "mask", "image", "empty"):
        _assert_same(msg[key], back[key])
    assert back["prompt"] == "close the laptop" and back["nested"] == {"a": [1, 2.5, "x"], "b": None}


def test_non_contiguous_arrays_travel_in_c_order() -> None:
    a = np.arange(24.0).reshape(4, 6)[:, ::2]
    np.testing.assert_array_equal(ours.unpackb(ours.packb(a)), a)


@pytest.mark.parametrize("bad", [np.array([object()]), np.array([1 + 2j]), np.zeros(2, dtype=[("x", "f8")])])
def test_refuses_what_openpi_refuses(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        openpi.packb(bad)
    with pytest.raises(ValidationError, match="cannot be sent"):
        ours.packb(bad)


def test_garbage_is_a_clear_error() -> None:
    with pytest.raises(ValidationError, match="not a msgpack message"):
        ours.unpackb(b"\xc1\xc1garbage")
