"""Array validation used by the data types' constructors.

Each check returns a fresh, read-only numpy array of the requested dtype, or raises a
`ValidationError` that names the field, what was seen and what was expected.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from demodiffusion_core.errors import ValidationError

Shape = Sequence[int | None]


def _shape_text(shape: Shape) -> str:
    return "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"


def as_array(
    name: str,
    value: object,
    shape: Shape,
    dtype: type = np.float64,
    *,
    finite: bool = True,
) -> np.ndarray:
    """Convert `value` to an array of `shape` (None = any length) and `dtype`.

    Args:
        name: field name used in the error message.
        value: anything numpy can convert.
        shape: expected shape; `None` entries match any size.
        dtype: target dtype (float64, bool, ...).
        finite: for float arrays, reject NaN and inf.

    Returns:
        A read-only copy with the target dtype.
    """
    try:
        arr = np.array(value, dtype=dtype, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValidationError(f"{name}: cannot be read as {np.dtype(dtype).name} ({exc})") from exc
    if arr.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, arr.shape)):
        raise ValidationError(f"{name}: shape {arr.shape}, expected {_shape_text(shape)}")
    if finite and np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))
        raise ValidationError(
            f"{name}: {len(bad)} non-finite value(s), first at index {tuple(int(i) for i in bad[0])}; "
            "expected finite numbers"
        )
    arr.setflags(write=False)
    return arr


def same_length(names: Sequence[str], arrays: Sequence[np.ndarray]) -> int:
    """Check that arrays share their first dimension; return it."""
    lengths = {n: len(a) for n, a in zip(names, arrays)}
    if len(set(lengths.values())) > 1:
        seen = ", ".join(f"{n}={v}" for n, v in lengths.items())
        raise ValidationError(f"frame counts disagree: {seen}; expected one length T for all")
    return next(iter(lengths.values()))


def check_timestamps(name: str, timestamps: np.ndarray) -> None:
    """Timestamps must be strictly increasing seconds."""
    if len(timestamps) > 1 and not np.all(np.diff(timestamps) > 0):
        i = int(np.argmin(np.diff(timestamps) > 0))
        raise ValidationError(
            f"{name}: not strictly increasing at index {i + 1} "
            f"({timestamps[i]:.6f} s then {timestamps[i + 1]:.6f} s)"
        )


def check_positive(name: str, value: float) -> float:
    """A finite, strictly positive scalar."""
    v = float(value)
    if not np.isfinite(v) or v <= 0:
        raise ValidationError(f"{name}: {value!r}, expected a finite number > 0")
    return v


def check_unit_interval(name: str, value: float, *, open_low: bool = False) -> float:
    """A scalar in [0, 1] (or (0, 1] with open_low)."""
    v = float(value)
    ok = np.isfinite(v) and (0 < v if open_low else 0 <= v) and v <= 1
    if not ok:
        interval = "(0, 1]" if open_low else "[0, 1]"
        raise ValidationError(f"{name}: {value!r}, expected a number in {interval}")
    return v


def check_count(name: str, value: object) -> int:
    """A whole number >= 1 (an int, not a bool or a float), or a ValidationError."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValidationError(f"{name}: {value!r}, expected a whole number >= 1")
    return int(value)
