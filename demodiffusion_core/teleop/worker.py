"""One job at a time in a background thread: what lets the teleop loop keep its rate
while a slow stage (per-view hand estimation, the assist's refinement) runs beside it.

`BackgroundJob.submit(fn)` starts `fn` in the worker thread unless the previous job is
still running (then it returns False: a stage that falls behind skips inputs instead
of queueing them); `wait(timeout)` waits for the running job up to `timeout` seconds
and says whether the worker is idle. An exception raised by a job is raised again by
the next `submit` or `wait`, in the caller's thread (the loop's error handling then
ends the session). The thread starts on the first submit; `close` ends it.
"""
from __future__ import annotations

import threading
import time
from typing import Callable


class BackgroundJob:
    """See the module docstring.

    Args:
        name: the worker thread's name.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._cv = threading.Condition()
        self._job: Callable[[], None] | None = None
        self._busy = False
        self._closed = False
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None

    @property
    def busy(self) -> bool:
        with self._cv:
            return self._busy

    def submit(self, job: Callable[[], None]) -> bool:
        """Run `job` in the worker now; False (nothing started) while one is running."""
        with self._cv:
            self._raise()
            if self._closed:
                raise RuntimeError(f"{self.name}: the worker was closed")
            if self._busy:
                return False
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
                self._thread.start()
            self._job, self._busy = job, True
            self._cv.notify_all()
            return True

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the running job, at most `timeout` seconds (None: until it ends);
        True when the worker is idle."""
        end = None if timeout is None else time.monotonic() + max(0.0, timeout)
        with self._cv:
            while self._busy:
                remaining = None if end is None else end - time.monotonic()
                if remaining is not None and remaining <= 0:
                    break
                self._cv.wait(remaining)
            self._raise()
            return not self._busy

    def close(self, timeout: float = 2.0) -> None:
        """End the worker thread (after its running job, waiting at most `timeout` s)."""
        with self._cv:
            self._closed = True
            self._cv.notify_all()
            thread = self._thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout)

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise error

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._closed:
                    self._cv.wait()
                if self._job is None:
                    return
                job, self._job = self._job, None
            error = None
            try:
                job()
            except BaseException as exc:  # noqa: BLE001 - raised again in the caller's thread
                error = exc
            with self._cv:
                self._busy, self._error = False, error
                self._cv.notify_all()
