"""A worker thread that runs the latest request only: the refined-path preview.

The s*/S slider sends a stream of values while it is dragged. `LatestWins` keeps only
the newest pending request (older ones are dropped and counted), and starts at most one
computation per `debounce_s`: a lone change starts at once, a burst collapses into one
computation per window, and the last value of the burst is always computed. The
computation and the drawing run on the worker thread, so GUI callbacks return at once
and the UI stays responsive.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from typing import Callable, Generic, TypeVar

R = TypeVar("R")
_log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Submitted(Generic[R]):
    """A request and when its event happened (`time.perf_counter()` seconds)."""

    request: R
    event_time: float


class LatestWins(Generic[R]):
    """Run `handle(submitted)` on one worker thread for the newest request.

    Args:
        handle: does the work (compute and draw); exceptions go to `on_error`.
        on_error: called with (submitted, exception) on the worker thread.
        debounce_s: minimum time between the starts of two computations.
        on_drop: called (on the submitting thread) when a pending request is replaced.
        name: thread name.
    """

    def __init__(
        self,
        handle: Callable[[Submitted[R]], None],
        on_error: Callable[[Submitted[R], BaseException], None],
        *,
        debounce_s: float = 0.06,
        on_drop: Callable[[], None] | None = None,
        name: str = "latest-wins",
    ) -> None:
        self._handle = handle
        self._on_error = on_error
        self._on_drop = on_drop
        self._debounce_s = debounce_s
        self._cond = threading.Condition()
        self._pending: Submitted[R] | None = None
        self._busy = False
        self._closed = False
        self._last_start = -float("inf")
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, request: R, event_time: float | None = None) -> None:
        """Queue `request`, replacing any request not yet started."""
        item = Submitted(request, time.perf_counter() if event_time is None else event_time)
        with self._cond:
            dropped = self._pending is not None
            self._pending = item
            self._cond.notify_all()
        if dropped and self._on_drop is not None:
            self._on_drop()

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until nothing is pending or running; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._pending is not None or self._busy:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self, timeout: float = 5.0) -> None:
        with self._cond:
            self._closed = True
            self._pending = None
            self._cond.notify_all()
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def _next(self) -> Submitted[R] | None:
        with self._cond:
            while not self._closed:
                if self._pending is None:
                    self._cond.wait()
                    continue
                wait = self._last_start + self._debounce_s - time.perf_counter()
                if wait > 0:
                    self._cond.wait(wait)
                    continue
                item, self._pending = self._pending, None
                self._busy = True
                self._last_start = time.perf_counter()
                return item
            return None

    def _run(self) -> None:
        while (item := self._next()) is not None:
            try:
                self._handle(item)
            except Exception as exc:  # reported to the UI by on_error, never lost
                try:
                    self._on_error(item, exc)
                except Exception:
                    _log.exception("error handler failed on %r (original error: %r)", item.request, exc)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
