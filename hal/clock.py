"""The real clock: CLOCK_MONOTONIC, sleeping to absolute deadlines.

``sleep_until`` uses ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` through ctypes, so a
loop that sleeps to ``next += period`` never drifts (a relative sleep would add each cycle's
wake-up latency to the next deadline). CPython's own ``time.sleep`` is relative. Where the
call is unavailable it falls back to ``time.sleep(deadline − now)``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import time
from typing import Any

from .interfaces import Clock

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
EINTR = 4


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


def _load_nanosleep() -> Any:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.clock_nanosleep
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
    fn.restype = ctypes.c_int
    return fn


class MonotonicClock(Clock):
    """Seconds of CLOCK_MONOTONIC; absolute-deadline sleeps."""

    def __init__(self) -> None:
        self._nanosleep = _load_nanosleep()
        self._ts = _Timespec()                      # preallocated: no objects per sleep
        self._ts_ref = ctypes.byref(self._ts)
        self.absolute = self._nanosleep is not None

    def now(self) -> float:
        return time.monotonic()

    def bus_time_offset_s(self) -> float:
        # socketcan stamps received frames with CLOCK_REALTIME (SO_TIMESTAMPNS), python-can's
        # virtual bus with time.time(): both in the wall clock's base, read afresh each
        # cycle. A wall-clock step moves it; the I/O node's driver then re-learns its time
        # mapping (drivers/io_node_can.py, BASE_STEP_S / RELEARN_S).
        return time.monotonic() - time.time()

    def sleep_until(self, deadline_s: float) -> None:
        if self._nanosleep is None:
            remaining = deadline_s - time.monotonic()
            if remaining > 0.0:
                time.sleep(remaining)
            return
        ns = int(deadline_s * 1e9)
        self._ts.tv_sec = ns // 1_000_000_000
        self._ts.tv_nsec = ns % 1_000_000_000
        # EINTR (a signal) returns early; sleep again to the same absolute deadline
        while self._nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, self._ts_ref, None) == EINTR:
            pass
