"""franky-sim as a fixture: the libfranka-protocol simulator (`franky-sim -s mujoco`)
started by the tests themselves, polled until it accepts a connection, and stopped by
its pid. Tests that need it skip with the reason when franky is not installed (the
`franky` extra, which `make install` and CI install)."""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

#: franky-sim's ports on 127.0.0.1: the robot and the gripper.
ROBOT_PORT, GRIPPER_PORT = 1337, 1338


def _port_open(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _franky_sim_command() -> list[str]:
    exe = Path(sys.executable).parent / "franky-sim"
    path = str(exe) if exe.exists() else shutil.which("franky-sim")
    if path is None:
        pytest.skip("franky-sim is not installed (pip install -e '.[franky]'; make install does)")
    return [path, "-s", "mujoco"]  # its default backend ("auto") looks for genesis and crashes


@pytest.fixture(scope="session")
def franky_sim(tmp_path_factory) -> str:
    """Start franky-sim, wait until both ports accept and franky connects; yield its IP."""
    franky = pytest.importorskip("franky", reason="franky-control is not installed (the 'franky' extra)")
    if _port_open(ROBOT_PORT):
        pytest.fail(f"127.0.0.1:{ROBOT_PORT} is already in use: another franky-sim or robot server runs here; "
                    "stop it first (these tests start their own)")
    log = tmp_path_factory.mktemp("franky-sim") / "franky-sim.log"
    env = dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    with log.open("wb") as out:
        proc = subprocess.Popen(_franky_sim_command(), stdout=out, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
    try:
        deadline = time.monotonic() + 120.0
        while not (_port_open(ROBOT_PORT) and _port_open(GRIPPER_PORT)):
            if proc.poll() is not None:
                pytest.fail(f"franky-sim exited with {proc.returncode}: {log.read_text()[-2000:]}")
            if time.monotonic() > deadline:
                pytest.fail(f"franky-sim did not open ports {ROBOT_PORT}/{GRIPPER_PORT} in 120 s: {log.read_text()[-2000:]}")
            time.sleep(0.2)
        franky.Robot("127.0.0.1", realtime_config=franky.RealtimeConfig.Ignore)  # it answers the protocol
        yield "127.0.0.1"
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
