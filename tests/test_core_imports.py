"""The core runs without the simulator: no module of `demodiffusion_core` outside
`sim/` imports MuJoCo or `demodiffusion_core.sim` (at the top or inside a function),
except the faces that choose the simulated backend, listed here with the reason.

A second check imports the real-robot path (executor, safety layer, Franka backend,
rollout logs) in a fresh interpreter and asserts that neither mujoco nor
demodiffusion_core.sim got loaded."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "demodiffusion_core"
FORBIDDEN = ("mujoco", "demodiffusion_core.sim")
#: Modules outside sim/ that may import the simulator, and why.
SIM_FACES = {
    # evaluation runs the methods on the simulated tasks: the simulator is what it measures
    "evaluation/harness.py": "evaluates methods on the simulated tasks (scenes, humans, episodes)",
}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def _offenders() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for path in sorted(CORE.rglob("*.py")):
        rel = path.relative_to(CORE).as_posix()
        if rel.startswith("sim/"):
            continue
        bad = [f"line {line}: {name}" for line, name in _imports(path)
               if any(name == f or name.startswith(f + ".") for f in FORBIDDEN)]
        if bad:
            out[rel] = bad
    return out


def test_no_core_module_outside_sim_imports_the_simulator() -> None:
    offenders = {k: v for k, v in _offenders().items() if k not in SIM_FACES}
    assert not offenders, f"modules outside sim/ that import MuJoCo or demodiffusion_core.sim: {offenders}"


def test_the_listed_sim_faces_exist_and_still_need_the_simulator() -> None:
    offenders = _offenders()
    stale = [k for k in SIM_FACES if k not in offenders]
    assert not stale, f"listed as sim faces but no longer import the simulator (remove them from SIM_FACES): {stale}"


def test_the_real_robot_path_loads_without_the_simulator() -> None:
    code = (
        "import sys\n"
        "import demodiffusion_core.rollout, demodiffusion_core.robot.safety, demodiffusion_core.robot.franka\n"
        "import demodiffusion_core.logs.rollout_log, demodiffusion_core.hand.chains, demodiffusion_core.demo\n"
        "loaded = [m for m in sys.modules if m == 'mujoco' or m.startswith('mujoco.') or m.startswith('demodiffusion_core.sim')]\n"
        "print(','.join(loaded))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "", f"loaded by the real-robot path: {proc.stdout.strip()}"
