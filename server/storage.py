"""The studio's data folder: a folder per demo, rollout and rig, and an SQLite index.

Layout under `data_dir` (default `recordings/`):

    index.sqlite                  the index (WAL mode): demos, rollouts, rigs, jobs
    demos/<id>/input.npy|.npz     the uploaded or synthesized keypoints, verbatim
    demos/<id>/demo.json          task, prompt, source, scene layout, retargeting base
    demos/<id>/edits.json         the non-destructive edit list (newest last)
    demos/<id>/retargeted.npz     the derived trajectory of the current edits
    rollouts/<id>/rollout.mcap    the execution log (streamed while the rollout runs)
    rollouts/<id>/result.json     the outcome (success, steps, timing)
    rigs/<id>/rig.json            a camera rig
    uploads/<job id>/             scratch space of a running job (videos being processed)

Guarantees:
- every file is written atomically (temp file + rename, `demodiffusion_core.atomic`);
  a new demo is assembled in a hidden `.incoming-<id>` folder and renamed into place
  before the index row is written, so the index never names a half-written folder;
- ids match `schemas.ID_PATTERN` and every path is resolved and checked to lie inside
  `data_dir` before it is used;
- deleting a demo removes its folder and index row only; rollouts keep their logs.
"""
from __future__ import annotations

import json
import re
import shutil
import sqlite3
import threading
import uuid
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

from demodiffusion_core.atomic import atomic_write
from demodiffusion_core.errors import ValidationError
from server.errors import NotFoundError
from server.schemas import ID_PATTERN

_ID = re.compile(ID_PATTERN)
#: Index tables; each row is (id, created_at, state, data JSON).
TABLES = ("demos", "rollouts", "rigs", "jobs")
_KIND_DIRS = {"demos": "demos", "rollouts": "rollouts", "rigs": "rigs"}
_ID_PREFIX = {"demos": "demo", "rollouts": "roll", "rigs": "rig", "jobs": "job"}
TERMINAL_STATES = ("succeeded", "failed", "cancelled")


def now_iso() -> str:
    """The current UTC time, ISO 8601 with microseconds."""
    return datetime.now(timezone.utc).isoformat(timespec="microseconds")


def check_id(value: str, what: str = "id") -> str:
    """`value` if it is a well-formed id, else a ValidationError naming the format."""
    if not isinstance(value, str) or not _ID.fullmatch(value):
        raise ValidationError(f"{what}: {str(value)[:80]!r} is not a valid id; expected e.g. 'demo-0123456789ab' "
                              f"(a lowercase prefix, '-', 12 hex digits)")
    return value


def write_json(path: Path, data: Any) -> Path:
    text = json.dumps(data, indent=2).encode()
    return atomic_write(path, lambda f: f.write(text))


def read_json(path: Path) -> Any:
    return json.loads(path.read_text(encoding="utf-8"))


class Storage:
    """The data folder and its index. Thread-safe (one connection behind a lock).

    Args:
        data_dir: the folder (created if missing).
    """

    def __init__(self, data_dir: str | Path) -> None:
        self.data_dir = Path(data_dir).expanduser().resolve()
        self._lock = threading.RLock()
        self._db: sqlite3.Connection | None = None

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Create the folders and the index; remove leftovers of interrupted writes."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        for kind in _KIND_DIRS.values():
            folder = self.data_dir / kind
            folder.mkdir(exist_ok=True)
            for leftover in folder.glob(".incoming-*"):
                shutil.rmtree(leftover, ignore_errors=True)
            for leftover in folder.glob(".deleted-*"):
                shutil.rmtree(leftover, ignore_errors=True)
        shutil.rmtree(self.data_dir / "uploads", ignore_errors=True)  # scratch of jobs that died with a process
        db = sqlite3.connect(self.data_dir / "index.sqlite", check_same_thread=False, isolation_level=None)
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=NORMAL")
        for table in TABLES:
            db.execute(f"CREATE TABLE IF NOT EXISTS {table} (id TEXT PRIMARY KEY, created_at TEXT NOT NULL, "
                       "state TEXT NOT NULL DEFAULT '', data TEXT NOT NULL)")
        self._db = db

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None

    @property
    def db(self) -> sqlite3.Connection:
        if self._db is None:
            raise RuntimeError("storage is not open; call Storage.open() first")
        return self._db

    # ------------------------------------------------------------------ ids and paths

    @staticmethod
    def new_id(table: str) -> str:
        return f"{_ID_PREFIX[table]}-{uuid.uuid4().hex[:12]}"

    def _inside(self, path: Path) -> Path:
        resolved = path.resolve()
        if not resolved.is_relative_to(self.data_dir):
            raise ValidationError(f"path {path} resolves outside the data folder {self.data_dir}")
        return resolved

    def folder(self, table: str, item_id: str) -> Path:
        """The folder of a demo, rollout or rig (it may not exist yet)."""
        check_id(item_id, f"{_ID_PREFIX[table]} id")
        return self._inside(self.data_dir / _KIND_DIRS[table] / item_id)

    def incoming(self, table: str, item_id: str) -> Path:
        """A hidden folder to assemble a new item in; `commit_folder` moves it into place."""
        check_id(item_id)
        path = self._inside(self.data_dir / _KIND_DIRS[table] / f".incoming-{item_id}")
        path.mkdir(parents=True)
        return path

    def scratch(self, job_id: str) -> Path:
        """A fresh scratch folder for a job (removed by the job, or at the next open)."""
        check_id(job_id, "job id")
        path = self._inside(self.data_dir / "uploads" / job_id)
        path.mkdir(parents=True)
        return path

    def commit_folder(self, table: str, item_id: str, incoming: Path) -> Path:
        final = self.folder(table, item_id)
        incoming.rename(final)
        return final

    def remove_folder(self, table: str, item_id: str) -> None:
        """Delete an item's folder: renamed aside first, so a crash leaves no half folder."""
        final = self.folder(table, item_id)
        if final.exists():
            trash = self._inside(final.parent / f".deleted-{item_id}")
            final.rename(trash)
            shutil.rmtree(trash, ignore_errors=True)

    # ------------------------------------------------------------------ index

    def put(self, table: str, item_id: str, data: dict, *, state: str = "", created_at: str | None = None) -> None:
        """Insert or replace a row."""
        assert table in TABLES
        check_id(item_id)
        with self._lock:
            self.db.execute(
                f"INSERT INTO {table} (id, created_at, state, data) VALUES (?, ?, ?, ?) "
                "ON CONFLICT(id) DO UPDATE SET state = excluded.state, data = excluded.data",
                (item_id, created_at or data.get("created_at") or now_iso(), state, json.dumps(data)),
            )

    def get(self, table: str, item_id: str, what: str | None = None) -> dict:
        """The row's data; NotFoundError if the id is unknown (ValidationError if malformed)."""
        assert table in TABLES
        check_id(item_id, f"{what or _ID_PREFIX[table]} id")
        with self._lock:
            row = self.db.execute(f"SELECT data FROM {table} WHERE id = ?", (item_id,)).fetchone()
        if row is None:
            raise NotFoundError(f"{what or _ID_PREFIX[table]} {item_id!r} does not exist")
        return json.loads(row[0])

    def exists(self, table: str, item_id: str) -> bool:
        with self._lock:
            return self.db.execute(f"SELECT 1 FROM {table} WHERE id = ?", (item_id,)).fetchone() is not None

    def list(self, table: str, *, newest_first: bool = False) -> list[dict]:
        """Every row's data, oldest first (newest first if asked)."""
        assert table in TABLES
        order = "DESC" if newest_first else "ASC"
        with self._lock:
            rows = self.db.execute(f"SELECT data FROM {table} ORDER BY created_at {order}, id {order}").fetchall()
        return [json.loads(r[0]) for r in rows]

    def delete(self, table: str, item_id: str) -> None:
        with self._lock:
            self.db.execute(f"DELETE FROM {table} WHERE id = ?", (item_id,))

    def count(self, table: str, *, state: str | None = None) -> int:
        with self._lock:
            if state is None:
                return int(self.db.execute(f"SELECT COUNT(*) FROM {table}").fetchone()[0])
            return int(self.db.execute(f"SELECT COUNT(*) FROM {table} WHERE state = ?", (state,)).fetchone()[0])

    def update(self, table: str, item_id: str, **changes: Any) -> dict:
        """Merge `changes` into a row's data (atomically under the lock); returns the new data."""
        with self._lock:
            data = self.get(table, item_id) | changes
            self.put(table, item_id, data, state=str(data.get("state", "")))
            return data

    def unfinished(self, table: str) -> Iterator[dict]:
        """Rows whose state is not terminal (queued or running)."""
        with self._lock:
            rows = self.db.execute(
                f"SELECT data FROM {table} WHERE state NOT IN ({','.join('?' * len(TERMINAL_STATES))}) AND state != ''",
                TERMINAL_STATES,
            ).fetchall()
        return iter([json.loads(r[0]) for r in rows])
