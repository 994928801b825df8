"""openpi's msgpack + NumPy wire format (`openpi_client.msgpack_numpy`), written here.

A NumPy array travels as a msgpack map with byte-string keys

    {b"__ndarray__": True, b"data": <raw bytes, C order>, b"dtype": <dtype.str>, b"shape": [...]}

and a NumPy scalar as {b"__npgeneric__": True, b"data": <python value>, b"dtype": <dtype.str>}.
Object, void and complex arrays are refused (openpi refuses them too: no pickle ever
crosses the wire). Everything else is plain msgpack with `use_bin_type` (str stays str,
bytes stay bytes). `tests/interop/test_msgpack_numpy.py` checks that these bytes are the
ones `openpi_client.msgpack_numpy` produces and reads.
"""
from __future__ import annotations

from typing import Any

import msgpack
import numpy as np

from demodiffusion_core.errors import ValidationError

_ARRAY = b"__ndarray__"
_SCALAR = b"__npgeneric__"
_REFUSED_KINDS = ("V", "O", "c")


def _encode(obj: Any) -> Any:
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind in _REFUSED_KINDS:
        raise ValidationError(f"msgpack-numpy: dtype {obj.dtype} cannot be sent, expected a numeric or bool array")
    if isinstance(obj, np.ndarray):
        return {_ARRAY: True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str, b"shape": obj.shape}
    if isinstance(obj, np.generic):
        return {_SCALAR: True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"msgpack-numpy: cannot serialize {type(obj).__name__}")


def _decode(obj: dict) -> Any:
    if _ARRAY in obj:
        dtype = np.dtype(obj[b"dtype"])
        if dtype.kind in _REFUSED_KINDS:
            raise ValidationError(f"msgpack-numpy: dtype {dtype} refused, expected a numeric or bool array")
        return np.frombuffer(obj[b"data"], dtype=dtype).reshape(tuple(obj[b"shape"]))
    if _SCALAR in obj:
        return np.dtype(obj[b"dtype"]).type(obj[b"data"])
    return obj


def packb(obj: Any) -> bytes:
    """msgpack bytes of `obj` (dicts, lists, str, numbers, NumPy arrays and scalars)."""
    return msgpack.packb(obj, default=_encode, use_bin_type=True)


def unpackb(data: bytes) -> Any:
    """The object of `packb`'s bytes; arrays come back read-only (views of the frame).

    Raises:
        ValidationError: the bytes are not one msgpack object in this format.
    """
    try:
        return msgpack.unpackb(data, object_hook=_decode, raw=False)
    except ValidationError:
        raise
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        raise ValidationError(f"msgpack-numpy: not a msgpack message ({type(exc).__name__}: {exc})") from exc
