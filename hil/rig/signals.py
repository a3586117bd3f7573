"""Stopping a long run cleanly: SIGINT and SIGTERM as an event the run polls."""
from __future__ import annotations

import signal
import threading
import time
from typing import Any

__all__ = ["StopSignals", "wait_polling"]


class StopSignals:
    """Turns SIGINT and SIGTERM into an event while active (main thread only; else no-op).

    The handler runs in the main thread and sets the event, which takes the event's lock: the main
    thread must therefore never block in ``event.wait()`` (a signal landing while ``wait`` holds
    that lock deadlocks the handler; seen as a recorder that never stopped after SIGSTOP, SIGCONT,
    SIGTERM). Poll ``is_set()`` (:func:`wait_polling`)."""

    def __init__(self, event: threading.Event) -> None:
        self.event = event
        self.received: str | None = None
        self._old: dict[int, Any] = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        self.received = signal.Signals(signum).name
        self.event.set()

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def wait_polling(stop: threading.Event, timeout: float, slice_s: float = 0.02) -> bool:
    """``stop.wait(timeout)`` without taking the event's lock, for an event a signal handler
    sets (:class:`StopSignals`): sleeps in slices and polls ``is_set()``. True once it is set."""
    end = time.monotonic() + timeout
    while not stop.is_set():
        left = end - time.monotonic()
        if left <= 0.0:
            return False
        time.sleep(min(left, slice_s))
    return True
