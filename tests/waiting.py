"""Waiting for an event, not for a time: the one way tests wait on the wall clock.

A test that sleeps a fixed time and then asserts is a bet on how busy the machine is. These
helpers poll a condition until it holds, with a timeout generous enough for a machine
loaded on every core (the verdict never depends on how fast it came, only on whether it
came). Their polling sleeps are not counted against the suite's wall-clock sleep budget
(``conftest.py``: a test's own ``time.sleep`` calls add up to at most 0.2 s).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")

# long enough for a 2-core machine with a CPU-bound process on each core; a test that passes
# waits only as long as its event takes
TIMEOUT_S = 30.0


class WaitTimeout(AssertionError):
    """The awaited condition did not hold within the timeout (a test failure, not an error)."""


def wait_for(condition: Callable[[], T], timeout_s: float = TIMEOUT_S, interval_s: float = 0.002,
             what: str = "the condition") -> T:
    """Poll ``condition()`` until it returns something true; return that. Raises
    :class:`WaitTimeout` naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise WaitTimeout(f"{what} did not happen within {timeout_s} s")
        time.sleep(interval_s)


class ManualClock:
    """A monotonic clock (s, called as ``clock()``) that moves only when the test says
    (``advance``): supervision on it (a respawn delay, a hang limit, a STALE verdict) gives
    the verdict of the time the test says has passed, never that of how busy the machine
    is."""

    def __init__(self, start_s: float = 1000.0) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s

    def advance(self, seconds: float) -> None:
        self.now_s += seconds
