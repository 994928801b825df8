"""The Franka Panda model: one URDF (from `example-robot-data`) for every consumer.

pinocchio, viser (yourdfpy) and MuJoCo all load the same file found here, so that
there is one model and one truth (DESIGN.md section 6).
"""
from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pinocchio as pin

TCP_FRAME = "panda_hand_tcp"
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
#: A ready posture close to DROID's home (radians): a well-conditioned seed for IK.
HOME_Q = np.array([0.0, -np.pi / 5, 0.0, -4 * np.pi / 5, 0.0, 3 * np.pi / 5, np.pi / 4])


def robots_share_dir() -> Path:
    """`<site-packages>/cmeel.prefix/share`, against which `package://` URIs resolve."""
    for entry in sys.path:
        candidate = Path(entry) / "cmeel.prefix" / "share"
        if (candidate / "example-robot-data").is_dir():
            return candidate
    raise FileNotFoundError(
        "example-robot-data is not installed: no cmeel.prefix/share/example-robot-data on sys.path; "
        "install the project (make test / make studio) to get it"
    )


def panda_urdf_path() -> Path:
    """Path of the Panda URDF shipped by `example-robot-data`."""
    path = robots_share_dir() / "example-robot-data" / "robots" / "panda_description" / "urdf" / "panda.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"Panda URDF not found at {path}")
    return path


@dataclass(frozen=True)
class JointLimits:
    """Arm joint limits from the URDF.

    Attributes:
        lower, upper: (7,) radians.
        velocity: (7,) rad/s.
    """

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray

    def clip(self, q: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Clip (..., 7) joint positions into [lower + margin, upper - margin]."""
        return np.clip(q, self.lower + margin, self.upper - margin)

    def contains(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """(...,) bool: every joint within its limits."""
        return np.all((q >= self.lower - tol) & (q <= self.upper + tol), axis=-1)


class PandaModel:
    """pinocchio model of the Panda arm with the TCP frame `panda_hand_tcp`.

    The fingers are locked (reduced model), so configurations are the 7 arm joints.
    Each instance owns its pinocchio data: use one instance per thread.
    """

    def __init__(self, urdf_path: Path | None = None) -> None:
        full = pin.buildModelFromUrdf(str(urdf_path or panda_urdf_path()))
        locked = [full.getJointId(name) for name in FINGER_JOINTS]
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full))
        self.data = self.model.createData()
        self.tcp_frame_id = self.model.getFrameId(TCP_FRAME)
        if self.model.nq != len(ARM_JOINTS):
            raise RuntimeError(f"expected a 7-joint arm model, got nq={self.model.nq}")

    @cached_property
    def limits(self) -> JointLimits:
        m = self.model
        return JointLimits(
            lower=np.array(m.lowerPositionLimit, dtype=np.float64),
            upper=np.array(m.upperPositionLimit, dtype=np.float64),
            velocity=np.array(m.velocityLimit, dtype=np.float64),
        )

    def fk(self, q: np.ndarray) -> np.ndarray:
        """TCP pose(s) for joint positions.

        Args:
            q: (7,) or (T, 7) radians.

        Returns:
            (4, 4) or (T, 4, 4) float64 poses in the robot base frame.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape[-1] != self.model.nq:
            raise ValueError(f"q: shape {q.shape}, expected (..., {self.model.nq})")
        flat = q.reshape(-1, self.model.nq)
        out = np.empty((len(flat), 4, 4))
        for i, qi in enumerate(flat):
            pin.framesForwardKinematics(self.model, self.data, qi)
            out[i] = self.data.oMf[self.tcp_frame_id].homogeneous
        return out.reshape(q.shape[:-1] + (4, 4))

    def tcp_placement_and_jacobian(self, q: np.ndarray) -> tuple[pin.SE3, np.ndarray]:
        """TCP placement and its (6, 7) Jacobian in the TCP's local frame."""
        pin.computeJointJacobians(self.model, self.data, q)  # also runs forward kinematics
        placement = pin.updateFramePlacement(self.model, self.data, self.tcp_frame_id)
        return placement, pin.getFrameJacobian(self.model, self.data, self.tcp_frame_id, pin.LOCAL)
