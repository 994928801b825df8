"""The studio follows the store: demos and rollouts added, changed or deleted through
the REST API (or another client) appear in the panels without a refresh button.

`StoreWatcher` polls the service (cheap: two index queries) every `poll_s` seconds on
its own thread and compares a fingerprint of what is stored: demo ids and their edits,
rollout ids and their states. On a change it emits "demos" / "rollouts" (the panels
refresh their lists). When the demo on screen is gone, it is deselected: the scene
drops its paths, the panels say so, and every browser gets a notice.
"""
from __future__ import annotations

import threading
from typing import Any

from app.studio.panels.common import StudioContext


def demos_fingerprint(demos: list[Any]) -> tuple:
    """What a demo list shows: ids, names and edits (the frames change with the edits)."""
    return tuple((d.id, d.name, d.frames, d.edits.model_dump_json()) for d in demos)


def rollouts_fingerprint(rollouts: list[Any]) -> tuple:
    """What the rollout list shows: ids, states and outcomes."""
    return tuple((r.id, r.state, r.success) for r in rollouts)


class StoreWatcher:
    """Polls the store and tells the panels what changed (see the module docstring).

    Args:
        ctx: the viewer's context (service, selection, events).
        poll_s: seconds between polls.
    """

    def __init__(self, ctx: StudioContext, *, poll_s: float = 1.0) -> None:
        self.ctx = ctx
        self.poll_s = poll_s
        self.deselected: list[str] = []
        self._demos: tuple | None = None
        self._rollouts: tuple | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="studio-store-watcher", daemon=True)
        self._thread.start()

    def poll(self) -> None:
        """One look at the store; emits what changed since the last look."""
        service = self.ctx.service
        demos = service.list_demos()
        demos_now = demos_fingerprint(demos)
        if demos_now != self._demos:
            # The first look emits too: a demo stored between the panels' first listing and
            # this thread's first poll would otherwise never be shown.
            self._demos = demos_now
            self.ctx.emit("demos")  # the lists first: the dropdown then no longer offers a gone demo
        # Every poll, not only on a change: a demo selected just as it was deleted (the pick
        # finishing after the poll that saw the deletion) is caught by the next one.
        self._deselect_if_gone({d.id for d in demos})
        rollouts_now = rollouts_fingerprint(service.list_rollouts())
        if rollouts_now != self._rollouts:
            self._rollouts = rollouts_now
            self.ctx.emit("rollouts")

    def _deselect_if_gone(self, ids: set[str]) -> None:
        selected = self.ctx.selection.demo_id  # a plain read: the lock (which a preview may hold) only for a change
        if selected is None or selected in ids:
            return
        with self.ctx.lock:
            selected = self.ctx.selection.demo_id
            gone = selected is not None and selected not in ids
            name = getattr(getattr(self.ctx.selection.demo, "info", None), "name", selected)
            if gone:
                self.ctx.selection.demo_id = self.ctx.selection.demo = self.ctx.selection.preview = None
        if gone:
            self.ctx.emit("demos")  # the dropdown drops the gone demo and shows no selection
            self.deselected.append(selected)
            self.ctx.emit("deselected", selected)
            self.ctx.notify(None, "Demo removed", f"{name} ({selected}) was deleted elsewhere (the API or another "
                            "window); it is no longer selected. Pick another demo.", color="yellow", seconds=10.0)

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s) and not self.ctx.closed.is_set():
            try:
                self.poll()
            except Exception as exc:  # the store went away (shutdown) or a bug: shown, polling goes on
                if self._stop.is_set() or self.ctx.closed.is_set():
                    return
                self.ctx.report(None, "Follow the store", exc)
                self._stop.wait(5 * self.poll_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2 * self.poll_s + 1)
