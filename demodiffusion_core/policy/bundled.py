"""Where the bundled pre-trained policy lives (shipped inside the package)."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

from demodiffusion_core.errors import DemoFormatError

BUNDLED_NAME = "policy-default.ckpt"


def bundled_checkpoint_path() -> Path:
    """Path of the bundled checkpoint; raises if the package was installed without it."""
    path = Path(str(resources.files("demodiffusion_core") / "data" / BUNDLED_NAME))
    if not path.is_file():
        raise DemoFormatError(
            f"the bundled policy {path} is missing; reproduce it with `make policy` (see README)"
        )
    return path
