"""A rollout killed mid-run: after the restart its record and its MCAP log agree
(steps, bytes, outcome "interrupted"), and the log opens with mcap's standard indexed
reader, not only with stream readers."""
from __future__ import annotations

import sqlite3

from mcap.reader import make_reader

from demodiffusion_core.logs.rollout_log import TOPIC_ACTION, read_rollout_log
from server.schemas import RolloutRequest


def test_restart_after_a_kill_mid_rollout(make_service, release_bytes, tmp_path) -> None:
    data_dir = tmp_path / "data"
    service = make_service(data_dir=data_dir)
    demo = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    job, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo.id, method="kinematic"))
    assert service.wait_job(job.id, timeout=240).state == "succeeded"
    path = service.rollout_mcap_path(rollout_id)
    service.close()
    # What a SIGKILL at about step 170 leaves: the flushed chunks, no summary, no footer,
    # a record cut in the middle; the index still says "running".
    whole = path.read_bytes()
    path.write_bytes(whole[: int(0.6 * len(whole)) + 7])
    with open(path, "rb") as f:
        try:
            sum(1 for _ in make_reader(f).iter_messages())
            indexed_before = True
        except Exception:  # noqa: BLE001 - what mcap's indexed reader does with a cut file
            indexed_before = False
    assert not indexed_before
    db = sqlite3.connect(data_dir / "index.sqlite")
    row = db.execute("SELECT data FROM rollouts WHERE id = ?", (rollout_id,)).fetchone()[0]
    db.execute("UPDATE rollouts SET state = 'running', data = ? WHERE id = ?",
               (row.replace('"state": "succeeded"', '"state": "running"'), rollout_id))
    db.commit()
    db.close()

    restarted = make_service(data_dir=data_dir)
    info = restarted.get_rollout(rollout_id)
    assert info.state == "failed" and info.outcome == "interrupted" and info.success is None
    assert "interrupted" in info.error
    log = read_rollout_log(path)
    assert 100 < log.steps < 281 and info.steps == log.steps
    assert info.mcap_bytes == path.stat().st_size
    assert log.complete and log.result is None and "interrupted" in log.metadata
    with open(path, "rb") as f:  # the standard, indexed reader
        reader = make_reader(f)
        actions = sum(1 for _, channel, _ in reader.iter_messages() if channel.topic == TOPIC_ACTION)
        assert reader.get_summary() is not None
    assert actions == info.steps


def test_rollouts_are_listed_newest_first(client, service, release_bytes) -> None:
    demo = service.import_demo(release_bytes, "closelaptop.npy", "close_laptop")
    ids = []
    for seed in (0, 1):
        job, rollout_id = service.start_rollout(RolloutRequest(demo_id=demo.id, method="kinematic", seed=seed))
        ids.append(rollout_id)
    listed = [r["id"] for r in client.get("/api/rollouts").json()]
    assert listed == ids[::-1]
    for rollout_id in ids:
        service.wait_job(service.get_rollout(rollout_id).job_id, timeout=240)
