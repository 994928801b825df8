"""After a crash: make an interrupted rollout's record and its MCAP log agree.

A rollout the server was running when it died (SIGKILL, power loss) leaves an index
row in state "running" and a log without summary or footer (every chunk flushed so far
is intact: `logs.mcap_io`). `recover_rollout` rewrites the log with a summary, so that
mcap's indexed reader opens it too, records why it ends early (metadata "interrupted"),
reads back how far it got, and returns the record's new fields: state "failed",
outcome "interrupted", the steps and bytes of the file as it now is.
"""
from __future__ import annotations

import logging
from pathlib import Path

from demodiffusion_core.logs.mcap_io import McapLogError, recover_mcap
from demodiffusion_core.logs.rollout_log import LOG_FILE_NAME, read_rollout_log
from server.storage import Storage, now_iso, write_json

_log = logging.getLogger(__name__)


def recover_rollout(storage: Storage, data: dict) -> dict:
    """Recover one unfinished rollout (its index row `data`); returns the changes to
    store. A log that cannot be read is kept as it is and the error says so."""
    rollout_id = data["id"]
    was = data.get("state", "running")
    error = f"interrupted: the server stopped while this rollout was {was}"
    changes: dict = {"state": "failed", "outcome": "interrupted", "success": None, "error": error}
    folder = storage.folder("rollouts", rollout_id)
    path: Path = folder / LOG_FILE_NAME
    if not path.is_file():
        return changes | {"steps": 0, "mcap_bytes": 0}
    try:
        recover_mcap(path, {"interrupted": {"reason": error, "recovered_at": now_iso()}})
        log = read_rollout_log(path)
    except McapLogError as exc:
        _log.warning("rollout %s: its log could not be recovered: %s", rollout_id, exc)
        return changes | {"mcap_bytes": path.stat().st_size,
                          "error": f"{error}; its log could not be recovered ({exc})"}
    steps = log.steps
    write_json(folder / "result.json", {"outcome": "interrupted", "success": None, "steps": steps,
                                        "error": error, "demo_id": data.get("demo_id")})
    return changes | {"steps": steps, "mcap_bytes": path.stat().st_size}
