"""bench.demo_fidelity: the person's re-plan chunks line up with what the executor did."""
from __future__ import annotations

import numpy as np
import pytest

from bench.demo_fidelity import demo_chunks
from demodiffusion_core.evaluation.fidelity import tcp_after
from demodiffusion_core.robot.model import PandaModel


@pytest.mark.slow
def test_chunks_predict_where_the_kinematic_rollout_went() -> None:
    chunks = demo_chunks(1, 31000, n_obs_steps=2, horizon=10, tasks=("close_microwave",))
    assert len(chunks) > 10 and set(chunks.tasks) == {"close_microwave"}
    assert chunks.obs.shape == (len(chunks), 2, 28) and chunks.expert.shape == (len(chunks), 10, 8)
    # The newest observation of each history is the robot at that re-plan ...
    np.testing.assert_allclose(chunks.obs[:, -1, :7], chunks.q)
    # ... and integrating the chunk's 8 executed velocities from there predicts (by FK) the
    # TCP at the next re-plan: the chunk, joints and history belong to the same instant.
    model = PandaModel()
    predicted = tcp_after(model, chunks.q[:-1], chunks.expert[:-1, :8, :7], chunks.dt)
    reached = model.fk(chunks.q[1:])[:, :3, 3]
    error = np.linalg.norm(predicted - reached, axis=-1)
    assert np.median(error) < 0.003
    # Shifted by one re-plan the same comparison is far off (the test can fail).
    shifted = np.linalg.norm(tcp_after(model, chunks.q[:-2], chunks.expert[1:-1, :8, :7], chunks.dt) - reached[1:], axis=-1)
    assert np.median(shifted) > 3 * np.median(error)
