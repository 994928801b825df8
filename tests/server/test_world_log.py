"""Replays that show the world: a rollout's MCAP carries every task object's pose on
/tf, its geometry on /scene/objects, the articulations and a result marker; the lid
pose in the log is MuJoCo's pose for the logged hinge angle."""
from __future__ import annotations

import numpy as np
from mcap.reader import make_reader

from demodiffusion_core.logs.rollout_log import OBJECT_FRAME_PREFIX, TOPIC_OBJECTS, TOPIC_TF, read_rollout_log
from server.schemas import RolloutRequest


def test_the_lid_closing_is_in_the_log(service) -> None:
    import mujoco

    from demodiffusion_core.sim.task import TaskEnv, layout_from_dict
    from demodiffusion_core.sim.tasks import make_task

    job = service.wait_job(service.create_simulated_demo("close_laptop", 0).id, timeout=240)
    demo_id = job.result["demo_id"]
    run, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo_id, method="kinematic"))
    assert service.wait_job(run.id, timeout=300).state == "succeeded"
    info = service.get_rollout(rollout_id)
    log = read_rollout_log(service.rollout_mcap_path(rollout_id))
    assert {"laptop", "laptop_lid"} <= set(log.object_poses) and set(log.object_shapes) >= {"laptop", "laptop_lid"}
    hinge = log.object_joints["laptop_hinge"]
    assert len(hinge) == len(log.times) == len(log.object_poses["laptop_lid"])
    assert np.degrees(hinge[0]) > 60 and info.success and np.degrees(hinge[-1]) < 10  # it closed
    # the logged lid pose is MuJoCo's for the logged hinge angle (an independent forward pass)
    env = TaskEnv(make_task("close_laptop"), layout_from_dict(service.demo_data(demo_id).layout))
    try:
        env.reset()
        env.data.qpos[env.model.joint("laptop_hinge").qposadr[0]] = hinge[-1]
        mujoco.mj_forward(env.model, env.data)
        lid = env.model.body("laptop_lid").id
        np.testing.assert_allclose(log.object_poses["laptop_lid"][-1][:3, 3], env.data.xpos[lid], atol=2e-3)
        np.testing.assert_allclose(log.object_poses["laptop_lid"][-1][:3, :3], env.data.xmat[lid].reshape(3, 3),
                                   atol=2e-2)
    finally:
        env.close()
    # Foxglove's view: frame-locked entities on the object frames, and the result marker
    with open(service.rollout_mcap_path(rollout_id), "rb") as f:
        frames, marker = set(), None
        for _, channel, message in make_reader(f).iter_messages(topics=[TOPIC_TF, TOPIC_OBJECTS]):
            import json

            data = json.loads(message.data)
            if channel.topic == TOPIC_TF:
                frames |= {t["child_frame_id"] for t in data["transforms"]}
            else:
                for entity in data["entities"]:
                    if entity["id"] == "result":
                        marker = entity["texts"][0]["text"]
                    else:
                        assert entity["frame_locked"] and entity["frame_id"].startswith(OBJECT_FRAME_PREFIX)
    assert OBJECT_FRAME_PREFIX + "laptop_lid" in frames and marker == "success"
