"""The idle-time prefetcher: order, replacement, deference to interactive previews, errors."""
from __future__ import annotations

import threading
import time

from server.prefetch import PreviewPrefetcher


def test_levels_run_in_order_and_a_newer_request_replaces_the_rest() -> None:
    done, errors, gate = [], [], threading.Event()

    def compute(target, n):
        if (target, n) == ("a", 1):
            gate.wait(5)  # hold the first level until the second request is in
        done.append((target, n))

    p = PreviewPrefetcher(compute, errors.append, idle_s=0.0)
    try:
        p.request([("a", 1), ("a", 2), ("a", 3)])
        time.sleep(0.05)
        p.request([("b", 5), ("b", 4)])
        gate.set()
        assert p.wait_done(5)
        assert done == [("a", 1), ("b", 5), ("b", 4)] and not errors
    finally:
        p.close()


def test_it_waits_for_idle_time_after_an_interactive_preview() -> None:
    started = []
    p = PreviewPrefetcher(lambda t, n: started.append(time.monotonic()), lambda e: None, idle_s=0.3)
    try:
        p.touch()
        touched = time.monotonic()
        p.request([("a", 1)])
        assert p.wait_done(5)
        assert started[0] - touched >= 0.29
    finally:
        p.close()


def test_a_failing_level_is_reported_and_the_thread_goes_on() -> None:
    done, errors = [], []

    def compute(target, n):
        if n == 1:
            raise KeyError("demo deleted")
        done.append(n)

    p = PreviewPrefetcher(compute, errors.append, idle_s=0.0)
    try:
        p.request([("a", 1), ("a", 2)])
        assert p.wait_done(5)
        assert done == [2] and len(errors) == 1 and "demo deleted" in str(errors[0])
        assert p.pending() == 0
    finally:
        p.close()
