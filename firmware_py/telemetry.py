"""Telemetry that never blocks the loop: a preallocated ring filled each cycle, drained to
disk by a non-real-time thread.

The ring is a flat ``array('d')`` (no numpy objects per cycle). The loop is the only
producer and the writer thread the only consumer; ``head`` and ``tail`` are record counters
that only their owner advances (an int store is atomic under the GIL). When the ring is full
— the disk is slow or gone — the loop drops the record and counts it; it never waits. Disk
errors (a full disk, a removed drive) are caught in the writer, the records lost are
counted, and writing resumes when it can.

A log is a folder: ``columns.json`` (names, rate, start time) and ``telemetry.f64`` (rows of
little-endian float64). :func:`read_log` loads it for ``casterbrake plot``.
"""

from __future__ import annotations

import json
import threading
import time
from array import array
from pathlib import Path
from typing import Sequence


class TelemetryRing:
    __slots__ = ("columns", "width", "capacity", "buffer", "head", "tail", "dropped", "_bytes")

    def __init__(self, columns: Sequence[str], capacity: int) -> None:
        self.columns = list(columns)
        self.width = len(self.columns)
        self.capacity = capacity
        self.buffer = array("d", bytes(8 * self.width * capacity))
        self.head = 0          # records committed by the loop
        self.tail = 0          # records taken by the writer
        self.dropped = 0       # records the loop could not store (ring full)
        self._bytes = memoryview(self.buffer).cast("B")      # the writer's zero-copy view

    def slot(self) -> int:
        """Index of the first value of the next record, or −1 if the ring is full (the
        record is dropped and counted). Loop side; call :meth:`commit` after filling."""
        if self.head - self.tail >= self.capacity:
            self.dropped += 1
            return -1
        return (self.head % self.capacity) * self.width

    def commit(self) -> None:
        self.head += 1

    def pending(self, limit: int) -> tuple[memoryview | None, int]:
        """Writer side, zero-copy: a view of up to ``limit`` committed records (stopping at
        the ring's end) and their count; :meth:`release` frees them once written. The loop
        cannot overwrite them meanwhile: their slots stay taken until ``tail`` moves."""
        count = min(self.head - self.tail, limit)
        if count <= 0:
            return None, 0
        start = self.tail % self.capacity
        count = min(count, self.capacity - start)
        size = 8 * self.width
        return self._bytes[start * size:(start + count) * size], count

    def release(self, count: int) -> None:
        self.tail += count

    def take(self, limit: int) -> bytes:
        """Copy out up to ``limit`` committed records (writer side) and free their slots."""
        available = self.head - self.tail
        count = min(available, limit)
        if count <= 0:
            return b""
        start = self.tail % self.capacity
        first = min(count, self.capacity - start)
        w = self.width
        chunk = self.buffer[start * w:(start + first) * w].tobytes()
        if first < count:
            chunk += self.buffer[0:(count - first) * w].tobytes()
        self.tail += count
        return chunk


class TelemetryWriter:
    """Drains a :class:`TelemetryRing` into a log folder from its own thread."""

    def __init__(self, ring: TelemetryRing, folder: str | Path, rate_hz: float,
                 period_s: float = 0.05, opener=None) -> None:
        self.ring = ring
        self.folder = Path(folder)
        self.period_s = period_s
        self.rate_hz = rate_hz
        self.written = 0            # records on disk
        self.lost_on_disk = 0       # records taken from the ring but not written (I/O error)
        self.errors = 0
        self.last_error: str | None = None
        self._opener = opener or (lambda path: open(path, "ab"))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="telemetry-writer", daemon=True)
        self._file = None

    def start(self) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / "columns.json").write_text(json.dumps(
            {"columns": self.ring.columns, "rate_hz": self.rate_hz, "started": time.time()}))
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Drain what is left and close (call after the loop has stopped)."""
        self._stop.set()
        self._thread.join(timeout_s)

    def _run(self) -> None:
        from firmware_py.realtime import demote_current_thread
        demote_current_thread()
        while not self._stop.is_set():
            self._drain()
            self._stop.wait(self.period_s)
        self._drain()
        if self._file is not None:
            try:
                self._file.close()
            except OSError:
                pass

    def _drain(self) -> None:
        ring = self.ring
        while True:
            # straight from the ring's memory, no copy (the slots stay taken until release)
            view, records = ring.pending(256)
            if not records:
                return
            try:
                if self._file is None:
                    self._file = self._opener(self.folder / "telemetry.f64")
                self._file.write(view)
                self._file.flush()
                self.written += records
                view.release()
                ring.release(records)
            except OSError as exc:          # disk full, drive gone: count, carry on
                view.release()
                ring.release(records)
                self.errors += 1
                self.lost_on_disk += records
                self.last_error = f"{type(exc).__name__}: {exc}"
                try:
                    if self._file is not None:
                        self._file.close()
                except OSError:
                    pass
                self._file = None


def read_log(folder: str | Path):
    """(columns, data as a float64 array of shape (records, columns), meta) of a log folder."""
    import numpy as np
    folder = Path(folder)
    meta = json.loads((folder / "columns.json").read_text())
    columns = meta["columns"]
    raw = np.fromfile(folder / "telemetry.f64", dtype="<f8")
    rows = raw.size // len(columns)
    return columns, raw[: rows * len(columns)].reshape(rows, len(columns)), meta
