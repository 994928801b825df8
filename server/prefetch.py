"""Prefetching the previews of every noise level while the studio is idle.

A preview depends on k only through n = round(S k), the number of denoising steps
(the paper's s*), so a demo has just S + 1 distinct previews per seed. While the user
looks at a demo, one background thread computes the levels not yet cached, nearest to
the current one first, so that scrubbing s*/S redraws from the cache. It never competes
with the user: it waits until no interactive preview has been asked for `idle_s`, and a
newer request replaces the older one.
"""
from __future__ import annotations

import threading
import time
from typing import Callable, Hashable, Sequence

#: compute(target, n): make sure the preview of `target` at n denoising steps is cached.
Compute = Callable[[Hashable, int], None]
#: report(exception): a failed prefetch (the demo was deleted, ...); prefetching goes on.
Report = Callable[[BaseException], None]


class PreviewPrefetcher:
    """One daemon thread that computes queued levels in idle time.

    Args:
        compute: fills the cache for (target, n).
        report: called with any exception `compute` raises.
        idle_s: how long after the last interactive preview it may start a level, seconds.
    """

    def __init__(self, compute: Compute, report: Report, idle_s: float = 0.3) -> None:
        self._compute, self._report, self._idle_s = compute, report, idle_s
        self._cond = threading.Condition()
        self._levels: list[tuple[Hashable, int]] = []
        self._last_touch = 0.0
        self._closed = False
        self._busy = False
        self._thread = threading.Thread(target=self._run, name="preview-prefetch", daemon=True)
        self._thread.start()

    def request(self, items: Sequence[tuple[Hashable, int]]) -> None:
        """Compute these (target, level) items in this order, replacing any earlier request."""
        with self._cond:
            self._levels = list(items)
            self._cond.notify_all()

    def touch(self) -> None:
        """An interactive preview is starting: stay out of its way for `idle_s`."""
        with self._cond:
            self._last_touch = time.monotonic()

    def pending(self) -> int:
        """Levels still queued (0 once everything asked for is cached)."""
        with self._cond:
            return len(self._levels) + int(self._busy)

    def wait_done(self, timeout: float) -> bool:
        """Block until nothing is queued or computing (benchmarks, tests)."""
        end = time.monotonic() + timeout
        with self._cond:
            while self._levels or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.05))
        return True

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._levels = []
            self._cond.notify_all()
        self._thread.join(timeout=5)

    def _next(self) -> tuple[Hashable, int] | None:
        """Wait for a level to compute and for idle time; None when closed."""
        with self._cond:
            while not self._closed:
                if not self._levels:
                    self._cond.wait()
                    continue
                quiet = time.monotonic() - self._last_touch
                if quiet < self._idle_s:
                    self._cond.wait(self._idle_s - quiet)
                    continue
                self._busy = True
                return self._levels.pop(0)
            return None

    def _run(self) -> None:
        while (item := self._next()) is not None:
            try:
                self._compute(*item)
            except BaseException as exc:  # noqa: BLE001 - reported, and the thread lives on
                self._report(exc)
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()
