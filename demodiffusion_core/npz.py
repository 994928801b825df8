"""Opening our `.npz` files (a path or an upload's bytes) with errors that say what was wrong."""
from __future__ import annotations

import io
import os
import zipfile
from typing import Sequence

import numpy as np

from demodiffusion_core.errors import DemoFormatError


def open_npz(source: str | os.PathLike | bytes, label: str, keys: Sequence[str],
             optional: str = "") -> np.lib.npyio.NpzFile:
    """The archive at `source`, opened without pickle, holding at least `keys`.

    Args:
        source: a path, or the file's bytes.
        label: how errors name the file.
        keys: required array names.
        optional: text naming optional keys, appended to the "expected" part of errors.

    Returns:
        The open archive (use it as a context manager).

    Raises:
        DemoFormatError: no such file, a folder, not an .npz archive, or a key missing.
    """
    expected = ", ".join(keys) + optional
    try:
        data = np.load(io.BytesIO(bytes(source)) if isinstance(source, (bytes, bytearray)) else source,
                       allow_pickle=False)
    except FileNotFoundError as exc:
        raise DemoFormatError(f"{label}: no such file") from exc
    except IsADirectoryError as exc:
        raise DemoFormatError(f"{label}: is a folder, expected an .npz file with keys {expected}") from exc
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise DemoFormatError(f"{label}: not a readable .npz file ({exc}); expected keys {expected}") from exc
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise DemoFormatError(f"{label}: a plain .npy array, expected an .npz archive with keys {expected}")
    missing = [k for k in keys if k not in data.files]
    if missing:
        data.close()
        raise DemoFormatError(f"{label}: missing key(s) {', '.join(missing)}; expected {expected}")
    return data
