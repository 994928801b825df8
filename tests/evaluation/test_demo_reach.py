"""bench.demo_reach: counting the frames an IK solution holds at a joint limit."""
from __future__ import annotations

import numpy as np

from bench.demo_reach import frames_at_limit
from demodiffusion_core.robot.model import PandaModel


def test_frames_at_a_limit_are_counted_per_joint_on_either_side() -> None:
    limits = PandaModel().limits
    middle = 0.5 * (limits.lower + limits.upper)
    q = np.tile(middle, (5, 1))
    q[0, 1] = limits.lower[1] + 5e-4   # joint 2 near its lower limit
    q[1, 1] = limits.lower[1]          # joint 2 at it
    q[2, 4] = limits.upper[4] - 2e-4   # joint 5 near its upper limit
    q[3, 6] = limits.upper[6] + 0.01   # joint 7 past its upper limit (counts as at it)
    q[4, 0] = limits.upper[0] - 0.01   # joint 1 close, but outside the tolerance
    np.testing.assert_array_equal(frames_at_limit(q, limits, 1e-3), [0, 2, 0, 0, 1, 0, 1])
    np.testing.assert_array_equal(frames_at_limit(q, limits, 0.02), [1, 2, 0, 0, 1, 0, 1])
