"""code_version: the commit, and "-dirty" only for uncommitted changes to the code."""
from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path

import pytest

from demodiffusion_core.version import code_version


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", *args], cwd=root, check=True, capture_output=True, text=True).stdout.strip()


@pytest.fixture
def checkout(tmp_path: Path) -> Path:
    """A tiny git checkout with code, docs and a results file, all committed."""
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "mod.py").write_text("X = 1\n")
    (tmp_path / "docs" / "results").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "run.json").write_text("{}\n")
    (tmp_path / "README.md").write_text("# readme\n")
    _git(tmp_path, "init", "-q")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    return tmp_path


def test_clean_checkout_names_its_commit(checkout: Path) -> None:
    commit = _git(checkout, "rev-parse", "--short", "HEAD")
    assert code_version(checkout).endswith("+" + commit)


def test_rewritten_results_and_prose_are_not_dirty(checkout: Path) -> None:
    (checkout / "docs" / "results" / "run.json").write_text('{"success": 0.5}\n')
    (checkout / "README.md").write_text("# readme, edited\n")
    (checkout / "untracked.py").write_text("Y = 2\n")
    assert not code_version(checkout).endswith("-dirty")


def test_changed_code_is_dirty(checkout: Path) -> None:
    (checkout / "pkg" / "mod.py").write_text("X = 2\n")
    assert code_version(checkout).endswith("-dirty")


def test_outside_a_checkout_gives_the_package_version(tmp_path: Path) -> None:
    assert code_version(tmp_path) == metadata.version("demodiffusion-studio")
