"""The MuJoCo simulation: scene, robot, tasks, experts, synthetic humans, datasets.

MuJoCo picks its GL backend when it is first imported; every module here imports it
after this package, so headless EGL is the default (set MUJOCO_GL yourself to change it).
"""
import os

os.environ.setdefault("MUJOCO_GL", "egl")
