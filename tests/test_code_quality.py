"""Static checks: no unused imports or variables, no undefined names (ruff's F rules)."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_pyflakes_rules_pass() -> None:
    ruff = shutil.which("ruff", path=str(Path(sys.executable).parent))
    if ruff is None:
        pytest.skip("ruff is not installed (it is in the 'dev' extra)")
    proc = subprocess.run([ruff, "check", "--select", "F", "--quiet", "demodiffusion_core", "server", "app", "bench", "tests"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
