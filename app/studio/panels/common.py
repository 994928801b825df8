"""What every panel shares: the service, the scene, the current selection, and the
guard that turns any exception in a callback into a visible notification.

`StudioContext.guard(fn)` wraps a GUI callback: an exception becomes a red viser
notification for the client that triggered it (for every client when none did, e.g.
a programmatic change) and a log record, and the UI stays usable. Background work
(job polling, playback) runs through `StudioContext.spawn`, guarded the same way.
"""
from __future__ import annotations

import logging
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import viser

from app.studio.latency import RedrawStats
from app.studio.scene import StudioScene

_log = logging.getLogger("app.studio")

#: Job states after which a job changes no more.
FINAL_STATES = ("succeeded", "failed", "cancelled")


def is_user_error(exc: BaseException) -> bool:
    """Bad input or a refused request (the person can fix it), not a bug."""
    from demodiffusion_core.errors import DemoDiffusionError
    from server.errors import ServiceError

    return isinstance(exc, (DemoDiffusionError, ServiceError, JobFailed))


def describe_error(exc: BaseException) -> str:
    """One line for the user: the message of a user error as it is (it says what was
    wrong and what was expected); for anything else the error type too (a bug)."""
    text = str(exc).strip() or repr(exc)
    return text if is_user_error(exc) else f"{type(exc).__name__}: {text}"


@dataclass
class Selection:
    """What the studio shows now (guarded by `StudioContext.lock`).

    Attributes:
        demo_id: the demo picked, or None.
        demo: its `DemoData` (what the 3D view draws), or None.
        preview: the last preview drawn.
        rollout_id: the rollout last launched or replayed.
        showing: what the solid path shows: "preview" (the Refine settings) or
            "rollout" (an executed path, live or replayed).
    """

    demo_id: str | None = None
    demo: Any = None
    preview: Any = None
    rollout_id: str | None = None
    showing: str = "preview"


@dataclass
class StudioContext:
    """Shared by the panels of one viewer.

    Attributes:
        service: the studio service (`server.service.StudioService`).
        server: the viser server.
        scene: the 3D scene.
        stats: slider-to-redraw latency.
        api_url: base URL of the REST API (for download links), or None if unknown.
    """

    service: Any
    server: viser.ViserServer
    scene: StudioScene
    stats: RedrawStats = field(default_factory=RedrawStats)
    api_url: str | None = None
    selection: Selection = field(default_factory=Selection)
    lock: threading.RLock = field(default_factory=threading.RLock)
    closed: threading.Event = field(default_factory=threading.Event)
    errors: list[str] = field(default_factory=list)
    _listeners: dict[str, list[Callable[..., None]]] = field(default_factory=dict)

    # ------------------------------------------------------------------ notifications

    def notify(self, client: viser.ClientHandle | None, title: str, body: str, *,
               color: str = "blue", seconds: float | None = 5.0, loading: bool = False):
        """Show a notification to `client` (to every connected client if None).

        Returns the notification handles (to update or remove them)."""
        targets = [client] if client is not None else list(self.server.get_clients().values())
        handles = []
        for c in targets:
            try:
                handles.append(c.add_notification(title, body, color=color, auto_close_seconds=seconds,
                                                  loading=loading, with_close_button=True))
            except Exception:  # a client that just went away
                _log.debug("notification to a closed client", exc_info=True)
        return handles

    def report(self, client: viser.ClientHandle | None, what: str, exc: BaseException) -> None:
        """Make an error visible: a red notification, the log, and `errors` (for tests)."""
        message = describe_error(exc)
        self.errors.append(f"{what}: {message}")
        if is_user_error(exc):  # one line: the person's input, not our code, was wrong
            _log.info("%s refused: %s", what, message)
        else:
            _log.warning("%s failed: %s\n%s", what, message, "".join(traceback.format_exception(exc)))
        self.notify(client, f"{what} failed", message, color="red", seconds=12.0)

    def guard(self, what: str, fn: Callable[..., None]) -> Callable[..., None]:
        """`fn(event, *args)` as a GUI callback that never raises: errors become
        notifications to the event's client."""

        def guarded(event: viser.GuiEvent, *args: Any) -> None:
            try:
                fn(event, *args)
            except Exception as exc:
                self.report(event.client, what, exc)

        guarded.__name__ = getattr(fn, "__name__", what)
        return guarded

    def spawn(self, what: str, fn: Callable[[], None], client: viser.ClientHandle | None = None) -> threading.Thread:
        """Run `fn` on a daemon thread; an exception becomes a notification."""

        def run() -> None:
            try:
                fn()
            except Exception as exc:
                self.report(client, what, exc)

        thread = threading.Thread(target=run, name=f"studio-{what}", daemon=True)
        thread.start()
        return thread

    # ------------------------------------------------------------------ events between panels

    def on(self, event: str, callback: Callable[..., None]) -> None:
        """Subscribe to an event: "demo" (demo_data), "demos" (), "rollouts" (), "rigs" (),
        "replay" (rollout_id)."""
        self._listeners.setdefault(event, []).append(callback)

    def emit(self, event: str, *args: Any) -> None:
        """Call every subscriber; one failing subscriber does not stop the others."""
        for callback in self._listeners.get(event, []):
            try:
                callback(*args)
            except Exception as exc:
                self.report(None, f"update after {event}", exc)

    # ------------------------------------------------------------------ jobs

    def wait_job(self, job_id: str, on_progress: Callable[[Any], None] | None = None,
                 poll_s: float = 0.25, timeout_s: float = 3600.0) -> Any:
        """Poll a job until it is final; returns its last `JobInfo`, or None when the
        viewer closes first (callers then stop quietly)."""
        deadline = time.monotonic() + timeout_s
        while True:
            job = self.service.get_job(job_id)
            if on_progress is not None:
                on_progress(job)
            if job.state in FINAL_STATES:
                return job
            if self.closed.is_set():
                return None
            if time.monotonic() > deadline:
                raise TimeoutError(f"job {job_id} still {job.state} after {timeout_s:.0f} s")
            self.closed.wait(poll_s)


class JobFailed(RuntimeError):
    """A background job (a recording, a rollout) did not succeed; its text is the job's error."""


def job_failed(job: Any) -> JobFailed:
    """The error to report for a job that did not succeed."""
    detail = job.error or job.message or "no detail given"
    return JobFailed(f"{detail} (job {job.id}, {job.kind}, {job.state})")


class IdDropdown:
    """A dropdown whose options are labels of stored records, keyed by their ids.

    The placeholder is always the first option. When the picked record disappears (or
    none was picked) the dropdown shows the first record (`pick_first`, quietly), or the
    placeholder (`pick_first=False`: nothing is picked until the user picks).
    `refresh(pairs)` replaces the options without firing the change callback;
    `on_pick(callback)` gets the picked id (never the placeholder).
    """

    def __init__(self, gui: viser.GuiApi, label: str, placeholder: str, hint: str | None = None, *,
                 pick_first: bool = True) -> None:
        self._placeholder = placeholder
        self._pick_first = pick_first
        self._ids: dict[str, str] = {}
        self._quiet = False
        self._callbacks: list[Callable[[viser.GuiEvent, str], None]] = []
        self.handle = gui.add_dropdown(label, (placeholder,), initial_value=placeholder, hint=hint)
        self.handle.on_update(self._changed)

    @property
    def selected_id(self) -> str | None:
        return self._ids.get(self.handle.value)

    def label_of(self, record_id: str) -> str | None:
        for label, rid in self._ids.items():
            if rid == record_id:
                return label
        return None

    def refresh(self, pairs: list[tuple[str, str]], select: str | None = None) -> None:
        """Set the options to `pairs` of (id, label); keep or set the selected id quietly."""
        keep = select or self.selected_id
        self._ids = {label: rid for rid, label in pairs}
        if self._pick_first and pairs and (keep is None or self.label_of(keep) is None):
            keep = pairs[0][0]
        options = (self._placeholder,) + tuple(self._ids)
        self._quiet = True
        try:
            self.handle.options = options
            wanted = self.label_of(keep) if keep else None
            self.handle.value = wanted if wanted is not None else self._placeholder
        finally:
            self._quiet = False

    @property
    def ids(self) -> list[str]:
        """The ids offered, in order."""
        return list(self._ids.values())

    def select(self, record_id: str) -> None:
        """Pick `record_id` as if the user did (fires the callbacks)."""
        label = self.label_of(record_id)
        if label is None:
            raise KeyError(f"{record_id} is not among the options")
        if self.handle.value == label:  # viser fires nothing for an unchanged value
            self._changed(viser.GuiEvent(client=None, client_id=None, target=self.handle))
        else:
            self.handle.value = label

    def on_pick(self, callback: Callable[[viser.GuiEvent, str], None]) -> None:
        """`callback(event, id)` when an id is picked (guard it: it runs as a GUI callback)."""
        self._callbacks.append(callback)

    def _changed(self, event: viser.GuiEvent) -> None:
        rid = self.selected_id
        if self._quiet or rid is None:
            return
        for callback in self._callbacks:
            callback(event, rid)
