"""Start-up real-time setup. Each step is optional (configured), and each one that the system
refuses is reported, not fatal: the firmware runs without them, only with more jitter.

Steps: SCHED_FIFO at a priority, CPU affinity, ``mlockall(MCL_CURRENT | MCL_FUTURE)``,
timer slack of 1 ns (``prctl(PR_SET_TIMERSLACK)``), and ``gc.freeze()`` + ``gc.disable()`` so
the cyclic garbage collector never runs inside the loop.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
from dataclasses import dataclass, field

from control.config import spec

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29


@dataclass(frozen=True)
class RealtimeConfig:
    """``[realtime]``: which start-up steps to take (each one refused is reported)."""

    sched_fifo: bool = True
    priority: int = field(default=80, metadata=spec(low=1, high=99))       # SCHED_FIFO's
    cpu_affinity: tuple[int, ...] = field(default=(), metadata=spec(low=0, unit="CPU numbers"))
    mlockall: bool = True
    timer_slack_ns: int = field(default=1, metadata=spec(low=0, unit="ns"))
    gc_freeze: bool = True


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def apply(config: RealtimeConfig) -> list[tuple[str, bool, str]]:
    """Apply the configured steps; returns ``(step, applied, detail)`` for each one tried."""
    report: list[tuple[str, bool, str]] = []

    def attempt(name, fn):
        try:
            detail = fn()
            report.append((name, True, detail or "ok"))
        except (OSError, AttributeError, ValueError) as exc:
            report.append((name, False, f"refused: {exc}"))

    if config.sched_fifo:
        def fifo():
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(config.priority))
            return f"priority {config.priority}"
        attempt("SCHED_FIFO", fifo)
    if config.cpu_affinity:
        def affinity():
            os.sched_setaffinity(0, set(config.cpu_affinity))
            return f"cpus {sorted(os.sched_getaffinity(0))}"
        attempt("cpu_affinity", affinity)
    if config.mlockall:
        def lock():
            libc = _libc()
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                err = ctypes.get_errno()
                raise OSError(err, os.strerror(err))
            return "current and future pages"
        attempt("mlockall", lock)
    if config.timer_slack_ns:
        def slack():
            libc = _libc()
            if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(config.timer_slack_ns), 0, 0, 0) != 0:
                err = ctypes.get_errno()
                raise OSError(err, os.strerror(err))
            return f"{config.timer_slack_ns} ns"
        attempt("timer_slack", slack)
    def switch():
        # the loop waits at most this long for the GIL held by a helper thread
        sys.setswitchinterval(0.0002)
        return "GIL switch interval 200 us"
    attempt("gil_switch_interval", switch)
    if config.gc_freeze:
        def freeze():
            gc.collect()
            gc.freeze()
            gc.disable()
            return "collector off for the run"
        attempt("gc_freeze", freeze)
    return report


def _affinity() -> set[int] | None:
    try:
        return set(os.sched_getaffinity(0))
    except (OSError, AttributeError):
        return None


# the CPUs this process may use before apply() pins anything (an operator's taskset, a
# cgroup's cpuset): what the log process is given, less the loop's
ORIGINAL_AFFINITY = _affinity()


def demote_current_thread() -> None:
    """Run the calling (helper) thread under SCHED_OTHER. Threads inherit the loop's
    SCHED_FIFO; a busy helper at the same priority would take the GIL from the loop."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (OSError, AttributeError):
        pass


def undo_gc() -> None:
    """Re-enable the garbage collector after the loop (tests run many firmwares)."""
    gc.unfreeze()
    gc.enable()
