"""LeRobot's own environment for tests/interop/test_lerobot_compat.py: made once per lock,
reused by every checkout and CI run on the machine.

LeRobot cannot live in the project's .venv (DESIGN.md section 7: lerobot-dataset pins
OpenCV < 4.13 and imports a torchvision whose PyPI wheels need PyPI's CUDA torch), so it
gets a venv of its own, installed from `lerobot-lock.txt`: every package pinned with its
PyPI sha256, installed with `--no-deps --require-hashes` (nothing is resolved on the day,
nothing comes from another host). The venv lives in

    ${XDG_CACHE_HOME:-~/.cache}/demodiffusion/lerobot-<first 12 hex of sha256(lock)>/

(or $DEMODIFFUSION_LEROBOT_VENV), so a fresh clone finds it again and a changed lock gets
a new one. It counts as made only once `.complete` is written after an import check; a
half-made one (a killed run) is removed and made again. A file lock serialises two runs
making it at once.

    python -m tests.interop.lerobot_env            make it (if missing), print its path
    python -m tests.interop.lerobot_env lock       re-resolve lerobot-requirements.in into
                                                   lerobot-lock.txt (README "Updating the lock")

The lock is the resolution of `lerobot-requirements.in` minus `EXCLUDED`: packages that
neither `import torch` (torch's libraries' ELF dependencies) nor LeRobot's dataset code
(its imports) load, so LeRobot's reader and writer run unmodified without them.
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REQUIREMENTS = HERE / "lerobot-requirements.in"
LOCK = HERE / "lerobot-lock.txt"
#: Resolved but never loaded by `import torch` or by LeRobot's dataset code (checked: the
#: compat tests pass without them), left out to save ~1 GB of the ~7 GB environment.
EXCLUDED = {
    "triton": "torch.compile's GPU kernel compiler; no GPU code runs",
    "nvidia-cusolver-cu12": "only libtorch_cuda_linalg.so (loaded on first CUDA linear algebra) needs it",
    "nvidia-cuda-nvrtc-cu12": "only libcaffe2_nvrtc.so (CUDA JIT, loaded on use) needs it",
    "cmake": "a build tool; no package here is built from source",
    "opencv-python-headless": "not imported by ledataset (its videos go through PyAV and torchvision)",
    "imageio": "not imported by ledataset",
    "imageio-ffmpeg": "only imageio uses it",
}
#: What the import check loads: the reader/writer module the tests drive.
IMPORT_CHECK = "from ledataset.datasets.lerobot_dataset import LeRobotDataset"
COMPLETE = ".complete"


class LeRobotEnvError(RuntimeError):
    """The environment could not be made (pip or the import check failed)."""


def lock_key(lock: Path = LOCK) -> str:
    """12 hex digits of the lock's sha256 (with the Python version it was made for)."""
    h = hashlib.sha256(lock.read_bytes())
    h.update(f"py{sys.version_info.major}.{sys.version_info.minor}".encode())
    return h.hexdigest()[:12]


def venv_dir() -> Path:
    """Where the environment of the current lock lives."""
    if os.environ.get("DEMODIFFUSION_LEROBOT_VENV"):
        return Path(os.environ["DEMODIFFUSION_LEROBOT_VENV"])
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return cache / "demodiffusion" / f"lerobot-{lock_key()}"


def python_of(venv: Path) -> Path:
    return venv / "bin" / "python"


def is_complete(venv: Path) -> bool:
    return (venv / COMPLETE).is_file() and python_of(venv).is_file()


def _pip_env() -> dict[str, str]:
    """pip's environment: PyPI only (no find-links of this machine's CPU torch, whose
    build does not fit PyPI's torchvision), no project constraints, no wheel cache
    (it would double the ~4 GB of downloads on disk)."""
    env = dict(os.environ, PIP_FIND_LINKS="", PIP_CONSTRAINT="", PIP_NO_CACHE_DIR="1",
               PIP_DISABLE_PIP_VERSION_CHECK="1")
    env.pop("PYTHONPATH", None)
    return env


def ensure(log=print) -> Path:
    """The Python of LeRobot's environment, made first if missing (minutes: ~4 GB of wheels).

    Raises:
        LeRobotEnvError: pip failed or the import check failed (the half-made venv is removed).
    """
    venv = venv_dir()
    if is_complete(venv):
        return python_of(venv)
    venv.parent.mkdir(parents=True, exist_ok=True)
    with open(venv.parent / f"{venv.name}.lock", "w") as lock_file:
        fcntl.flock(lock_file, fcntl.LOCK_EX)  # another run may be making it right now
        if is_complete(venv):
            return python_of(venv)
        if venv.exists():
            log(f"lerobot env: removing the half-made {venv}")
            shutil.rmtree(venv)
        start = time.perf_counter()
        log(f"lerobot env: making {venv} from {LOCK.name} (first use on this machine: about 4 GB of PyPI wheels, "
            "several minutes)")
        steps = (
            [sys.executable, "-m", "venv", str(venv)],
            [str(python_of(venv)), "-m", "pip", "install", "--progress-bar", "off", "--no-deps", "--require-hashes",
             "--only-binary", ":all:", "-r", str(LOCK)],
            [str(python_of(venv)), "-c", IMPORT_CHECK],
        )
        for cmd in steps:
            proc = subprocess.run(cmd, check=False, env=_pip_env())
            if proc.returncode != 0:
                shutil.rmtree(venv, ignore_errors=True)
                raise LeRobotEnvError(f"making LeRobot's environment failed (exit {proc.returncode}): {' '.join(cmd)}")
        seconds = time.perf_counter() - start
        size = sum(p.stat().st_size for p in venv.rglob("*") if p.is_file() and not p.is_symlink())
        (venv / COMPLETE).write_text(json.dumps({"lock": lock_key(), "seconds": round(seconds, 1), "bytes": size}) + "\n")
        log(f"lerobot env: made in {seconds:.0f} s, {size / 1e9:.1f} GB")
    return python_of(venv)


# ---------------------------------------------------------------------------- the lock


def _requirements() -> list[str]:
    return [line.split("#")[0].strip() for line in REQUIREMENTS.read_text().splitlines() if line.split("#")[0].strip()]


def resolve() -> list[dict]:
    """pip's resolution of lerobot-requirements.in for this Python (metadata only, no install)."""
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "report.json"
        cmd = [sys.executable, "-m", "pip", "install", "--dry-run", "--ignore-installed", "--quiet", "--only-binary",
               ":all:", "--report", str(report), *_requirements()]
        subprocess.run(cmd, check=True, env=_pip_env())
        return json.loads(report.read_text())["install"]


def write_lock(items: list[dict]) -> str:
    """lerobot-lock.txt's text for a pip report's `install` list."""
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    lines = [(f"# LeRobot's environment for tests/interop/test_lerobot_compat.py (Python {version}, Linux x86_64), "
              "from lerobot-requirements.in."),
             "# Generated by `make lock-lerobot` (python -m tests.interop.lerobot_env lock); do not edit by hand.",
             "# Installed with pip install --no-deps --require-hashes: every package is here, with its PyPI hash.",
             ""]
    kept, left = [], []
    for item in sorted(items, key=lambda i: i["metadata"]["name"].lower()):
        name = item["metadata"]["name"].lower().replace("_", "-")
        pin = f"{name}=={item['metadata']['version']}"
        if name in EXCLUDED:
            left.append(f"#   {pin}: {EXCLUDED[name]}")
            continue
        sha = item["download_info"]["archive_info"]["hashes"]["sha256"]
        kept.append(f"{pin} \\\n    --hash=sha256:{sha}")
    return "\n".join(lines + kept + ["", "# Resolved but left out (tests/interop/lerobot_env.py EXCLUDED):", *left]) + "\n"


def main(argv: list[str]) -> int:
    if argv == ["lock"]:
        text = write_lock(resolve())
        LOCK.write_text(text)
        print(f"wrote {LOCK} ({sum(1 for line in text.splitlines() if '==' in line and not line.startswith('#'))} "
              f"packages); the environment's key is now {lock_key()}")
        return 0
    if argv:
        print(__doc__, file=sys.stderr)
        return 2
    try:
        print(ensure(log=lambda m: print(m, file=sys.stderr, flush=True)))
    except LeRobotEnvError as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
