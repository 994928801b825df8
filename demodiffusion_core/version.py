"""The code version recorded in checkpoints, datasets and logs."""
from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path


_NOT_CODE = (":(exclude)docs", ":(exclude)README.md")


def code_version(root: Path | None = None) -> str:
    """`<package version>+<git commit>` (with `-dirty` for uncommitted changes to the
    code), or the package version alone outside a git checkout.

    Changes under `docs/` and to `README.md` do not count as dirty: they hold prose and
    the results files that commands write (`make results` rewrites `docs/results/` while
    it runs), and no behaviour depends on them.

    Args:
        root: the checkout to describe; default, the one this package is imported from.
    """
    try:
        version = metadata.version("demodiffusion-studio")
    except metadata.PackageNotFoundError:
        version = "0+unknown"
    root = Path(__file__).resolve().parents[1] if root is None else Path(root)
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, capture_output=True, text=True, timeout=5)
        if commit.returncode != 0:
            return version
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".", *_NOT_CODE],
                               cwd=root, capture_output=True, text=True, timeout=5)
        return f"{version}+{commit.stdout.strip()}{'-dirty' if dirty.stdout.strip() else ''}"
    except (OSError, subprocess.TimeoutExpired):
        return version
