"""Telemetry that never blocks the loop: a preallocated ring filled each cycle, drained to
disk by a non-real-time thread.

The ring is a flat ``array('d')`` (no numpy objects per cycle). The loop is the only
producer and the writer thread the only consumer; ``head`` and ``tail`` are record counters
that only their owner advances (an int store is atomic under the GIL). When the ring is full
— the disk is slow or gone — the loop drops the record and counts it; it never waits. Disk
errors (a full disk, a removed drive) are caught in the writer, the records lost are
counted, and writing resumes when it can.

A run's log is a folder of MCAP segments (:class:`TelemetryWriter`, channels in
:mod:`firmware_py.log_channels`); :func:`read_log` loads its cycle records for
``casterbrake plot``.
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import queue
import struct
import threading
import time
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .run_log import RunLog

# ------------------------------------------------------------------------------ schema


@dataclass(frozen=True)
class Column:
    """One telemetry column: its ``name``, ``unit`` ("" for codes and counts) and its
    ``getter``, a Python expression over the recorder's arguments (``fw`` the firmware,
    ``r`` the controller's report, ``wake``, ``late_us``, ``compute_us``, and for the
    simulator ``truth`` with ``tp``/``pp``/``pw``, its true pose, P and the person's
    wrench). Per-caster columns use ``{i}`` in name and getter."""

    name: str
    unit: str
    getter: str


# What the firmware logs every cycle (``casterbrake run``, ``casterbrake sim``, ``plot``).
FIRMWARE_COLUMNS = (
    Column("t_s", "s", "wake"),                  # the cycle's wake time (goes on in FAULT)
    Column("state", "", "fw.state"),             # firmware State code
    Column("mode", "", "fw.mode"),               # Mode code (FAULT while the firmware holds)
    Column("x_m", "m", "r.pose[0]"),
    Column("y_m", "m", "r.pose[1]"),
    Column("heading_rad", "rad", "r.pose[2]"),
    Column("p_x_m", "m", "r.point_p[0]"),
    Column("p_y_m", "m", "r.point_p[1]"),
    Column("vx_m_s", "m/s", "r.twist[0]"),
    Column("vy_m_s", "m/s", "r.twist[1]"),
    Column("wz_rad_s", "rad/s", "r.twist[2]"),
    Column("human_force_n", "N", "r.human_force_n"),
    Column("human_moment_nm", "N·m", "r.human_moment_nm"),
    Column("desired_force_n", "N", "r.desired_force_n"),
    Column("desired_moment_nm", "N·m", "r.desired_moment_nm"),
    Column("achieved_force_n", "N", "r.achieved_force_n"),
    Column("achieved_moment_nm", "N·m", "r.achieved_moment_nm"),
    Column("flags", "", "r.flags"),
    Column("clearance_m", "m", "r.clearance_m"),
    Column("lateral_error_m", "m", "r.lateral_error_m"),
    # the kinematic cross-check's filtered residual (firmware.md#the-kinematic-cross-check)
    Column("kinematic_residual_m_s", "m/s", "r.kinematic_residual_m_s"),
    # the motion cross-checks' residuals (firmware_py/motion_check.py): yaw rate, velocity,
    # the F/T force (beyond what the push allows; ≤ 0 within), the encoders' speed scale
    Column("motion_rate_residual_rad_s", "rad/s", "r.motion_rate_residual_rad_s"),
    Column("motion_velocity_residual_m_s", "m/s", "r.motion_velocity_residual_m_s"),
    Column("motion_force_residual_n", "N", "r.motion_force_residual_n"),
    Column("motion_scale", "", "r.motion_scale"),
    # the load estimate (control.estimation): robot + load, and the force along x
    Column("mass_estimate_kg", "kg", "r.mass_kg"),
    Column("disturbance_n", "N", "r.disturbance_n"),
    # the handle's grip switch as the firmware read it: 1 gripped, 0 released, −1 none
    Column("grip_closed", "", "(-1.0 if fw.io.grip is None else fw.io.grip.sample.closed)"),
    Column("lateness_us", "us", "late_us"),
    Column("compute_us", "us", "compute_us"),
)
FIRMWARE_CASTER_COLUMNS = (
    Column("pivot_rad_{i}", "rad", "r.pivot_angle_rad[{i}]"),
    Column("wheel_rate_rad_s_{i}", "rad/s", "r.wheel_rate_rad_s[{i}]"),
    Column("brake_torque_nm_{i}", "N·m", "r.brake_torque_nm[{i}]"),
    Column("current_a_{i}", "A", "fw.command_a[{i}]"),     # what was written, ramp included
    Column("motion_sign_{i}", "", "r.motion_signs[{i}]"),
)


def expand(columns: Sequence[Column], caster_columns: Sequence[Column], n: int) -> list[Column]:
    """The schema's columns for ``n`` casters: the scalars, then each per-caster column for
    caster 0 … n−1."""
    out = list(columns)
    for c in caster_columns:
        for i in range(n):
            out.append(Column(c.name.format(i=i), c.unit, c.getter.format(i=i)))
    return out


def firmware_columns(n: int) -> list[Column]:
    return expand(FIRMWARE_COLUMNS, FIRMWARE_CASTER_COLUMNS, n)


# The simulator's ground truth beside the firmware's columns (``casterbrake sim``).
SIM_TRUTH_PRELUDE = ("tp = truth.true_pose()", "pp = truth.true_point_p()",
                     "pw = truth.person_wrench")
SIM_TRUTH_COLUMNS = (
    Column("true_x_m", "m", "tp[0]"),
    Column("true_y_m", "m", "tp[1]"),
    Column("true_heading_rad", "rad", "tp[2]"),
    Column("true_p_x_m", "m", "pp[0]"),
    Column("true_p_y_m", "m", "pp[1]"),
    Column("true_speed_m_s", "m/s", "truth.speed_m_s"),
    Column("true_turn_rate_rad_s", "rad/s", "truth.turn_rate_rad_s"),
    Column("true_distance_m", "m", "truth.distance_m"),
    Column("true_person_force_n", "N", "pw[0]"),
    Column("true_person_moment_nm", "N·m", "pw[2]"),
    Column("true_brake_force_n", "N", "truth.brake_force_n"),
    Column("true_brake_moment_nm", "N·m", "truth.brake_moment_nm"),
    Column("true_gravity_force_n", "N", "truth.gravity_force_n"),
    Column("true_full_brake_force_n", "N", "truth.full_brake_force_n"),
    Column("true_clearance_m", "m", "truth.clearance_now_m"),
    Column("true_lateral_error_m", "m", "lateral_error(pp)"),
)
SIM_TRUTH_CASTER_COLUMNS = (
    Column("true_pivot_rad_{i}", "rad", "truth.true_pivot_rad({i})"),
    Column("true_wheel_rate_rad_s_{i}", "rad/s", "truth.true_wheel_rate_rad_s({i})"),
    Column("true_brake_torque_nm_{i}", "N·m", "truth.true_brake_torque_nm({i})"),
)

RECORDER_ARGS = ("b", "k", "fw", "r", "wake", "late_us", "compute_us", "truth")


def compile_recorder(columns: Sequence[Column]) -> Callable[..., None]:
    """One function that writes a row of ``columns`` into a flat float64 buffer at index
    ``k``: ``record(b, k, fw, r, wake, late_us, compute_us, truth)``. Compiled once from the
    getters (as :func:`collections.namedtuple` does) into a single ``struct.pack_into``
    call, so a row costs one call and no objects, not a store per column."""
    lines = [f"def record({', '.join(RECORDER_ARGS)}):",
             "    _pack(b, 8 * k, " + ", ".join(c.getter for c in columns) + ")"]
    namespace: dict[str, Any] = {
        "_pack": struct.Struct(f"<{len(columns)}d").pack_into}   # the log is <f8
    exec(compile("\n".join(lines), "<telemetry recorder>", "exec"), namespace)  # noqa: S102
    return namespace["record"]  # type: ignore[no-any-return]


def compile_row(columns: Sequence[Column], prelude: Sequence[str] = (),
                env: dict[str, Any] | None = None) -> Callable[..., tuple[float, ...]]:
    """As :func:`compile_recorder`, but the function returns the row as one tuple
    (``row(fw, r, wake, late_us, compute_us, truth)``), after the ``prelude`` lines (e.g.
    ``tp = truth.true_pose()``), with ``env`` as its globals: for the simulator's recorder,
    which keeps every row in memory and is not the robot's allocation-free path."""
    args = RECORDER_ARGS[2:]
    lines = [f"def row({', '.join(args)}):"]
    lines += [f"    {p}" for p in prelude]
    lines.append("    return (" + ", ".join(c.getter for c in columns) + ",)")
    namespace: dict[str, Any] = dict(env or {})
    exec(compile("\n".join(lines), "<telemetry row>", "exec"), namespace)  # noqa: S102
    return namespace["row"]  # type: ignore[no-any-return]


class TelemetryRing:
    __slots__ = ("columns", "width", "capacity", "buffer", "head", "tail", "dropped", "bytes")

    def __init__(self, columns: Sequence[Column | str], capacity: int) -> None:
        self.columns = [c if isinstance(c, Column) else Column(c, "", "") for c in columns]
        self.width = len(self.columns)
        self.capacity = capacity
        self.buffer = array("d", bytes(8 * self.width * capacity))
        self.head = 0          # records committed by the loop
        self.tail = 0          # records taken by the writer
        self.dropped = 0       # records the loop could not store (ring full)
        self.bytes = memoryview(self.buffer).cast("B")       # the writer's zero-copy view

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
        return self.bytes[start * size:(start + count) * size], count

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


def _exclusive(path: Path) -> Any:
    """A new file, opened for writing: never an existing one, never through a link."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC,
                 0o644)
    return os.fdopen(fd, "wb")


SEGMENT = "casterbrake-{:04d}.mcap"
SEGMENT_GLOB = "casterbrake-*.mcap"
LOCK_NAME = ".writing"     # flock'd by the run's writer while it runs


def segments(folder: Path) -> list[Path]:
    """A run's segments in order (by number: -10000 comes after -9999)."""
    def number(p: Path) -> int:
        digits = p.stem.rsplit("-", 1)[-1]
        return int(digits) if digits.isdigit() else -1
    return sorted(folder.glob(SEGMENT_GLOB), key=lambda p: (number(p), p.name))
RETRY_OPEN_S = 5.0        # after a disk error, a new segment is tried this often


#: the longest the firmware's stop waits for the writer thread to close its segment
STOP_TIMEOUT_S = 5.0


class TelemetryWriter:
    """Drains a :class:`TelemetryRing` into a run's MCAP log from its own thread.

    Each run writes a folder of its own under ``folder`` (``<UTC time>-<pid>``, made
    anew: a run never appends to another's) holding MCAP segments ``casterbrake-0000.mcap``,
    ``-0001`` … of about ``segment_bytes`` each; every segment is a whole MCAP file (its
    own schemas, channels, summary) that opens alone in Foxglove. The messages are
    :class:`~firmware_py.run_log.RunLog`'s: every row on ``/cycle``, the pose, the state,
    and as events the firmware's transitions (read from its list) and the warnings passed
    to :meth:`note`. A chunk goes to disk every ``flush_s``: a run cut short (power, kill
    -9) loses at most that much, and its segment still reads record by record.

    When the runs under ``folder`` hold more than ``retention_bytes``, the oldest go (whole
    runs first, then the current run's oldest segments; never the segment being written).
    Every file is created with ``O_CREAT | O_EXCL | O_NOFOLLOW``: nothing is written
    through a link or over a file.

    A disk that fails — a folder that cannot be made, a full disk, a drive gone — is
    counted (``errors``, ``lost_on_disk``) and its last error kept; the robot runs on.

    ``live`` (a :class:`firmware_py.live.LiveServer`, or None) gets the same rows, events
    and a status once a second; it never blocks (a slow or dead reader loses messages, the
    log none)."""

    def __init__(self, ring: TelemetryRing, folder: str | Path, run_log: RunLog,
                 period_s: float = 0.05, opener=None, segment_bytes: int = 64 << 20,
                 retention_bytes: int = 1 << 30, transitions: list | None = None,
                 live=None, flush_s: float = 1.0, status=None,
                 status_periodic: bool = True) -> None:
        self.ring = ring
        self.root = Path(folder)
        self.folder = self.root           # the run's own folder, once start() made it
        self.period_s = period_s
        self.log = run_log
        self.segment_bytes = segment_bytes
        self.retention_bytes = retention_bytes
        self.flush_s = flush_s
        self.written = 0            # records on disk (in a chunk handed to the file)
        self.lost_on_disk = 0       # records taken from the ring but not written (I/O error)
        self.errors = 0
        self.last_error: str | None = None
        self.segments = 0
        self.live = live
        self.status = status        # () -> dict for the live stream's status, or None
        # a status once a second from ``status`` (the firmware's own, live); the log process
        # sends one only when the firmware sent it (``status_due``): a cached status sent
        # again would look like a live robot when the firmware is frozen
        self.status_periodic = status_periodic
        self._opener = opener or _exclusive
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="telemetry-writer", daemon=True)
        self._file: Any = None
        self._ready = False
        self._transitions = transitions if transitions is not None else []
        self._seen_transitions = 0
        self._notes: queue.SimpleQueue[tuple[float, int, str]] = queue.SimpleQueue()
        self._last_flush = time.monotonic()
        self._last_status = -math.inf
        self._unflushed = 0          # records in the open chunk
        self._last_open = -math.inf
        self.status_due = False      # a new status to send now (the log process sets it)
        self._lock: int | None = None

    def note(self, t_s: float, level: int, text: str) -> None:
        """An event for the log (any thread): a warning, an overrun, a traceback."""
        self._notes.put((t_s, level, text))

    def start(self) -> None:
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
            for k in range(100):
                run = self.root / (f"{stamp}-{os.getpid()}" + (f"-{k}" if k else ""))
                try:
                    run.mkdir()
                    break
                except FileExistsError:
                    continue
            else:
                raise FileExistsError(f"no new run folder under {self.root}")
            self.folder = run
            # held while this run writes: the retention of another run never deletes it
            self._lock = os.open(run / LOCK_NAME, os.O_WRONLY | os.O_CREAT | os.O_EXCL
                                 | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
            try:
                fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                if exc.errno not in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL):
                    raise
                # a file system without locks (NFS, CIFS): the run is logged all the same;
                # the retention then keeps such folders (it cannot tell them finished)
                self.last_error = f"no lock on {run / LOCK_NAME}: {exc.strerror}"
            self._ready = True
        except OSError as exc:
            self._failed(exc)
        if self._ready:
            try:
                self._open_segment()
            except OSError as exc:
                self._failed(exc)
        if self.live is not None:
            self.live.start()
        self._thread.start()

    def stop(self, timeout_s: float | None = None, summary: dict | None = None) -> None:
        """Drain what is left, close the segment (its summary and footer) and stop (call
        after the loop has stopped); the thread is waited for at most ``timeout_s``
        (default :data:`STOP_TIMEOUT_S`)."""
        self._summary = summary
        self._stop.set()
        self._thread.join(STOP_TIMEOUT_S if timeout_s is None else timeout_s)

    def _failed(self, exc: OSError) -> None:
        self.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"

    def _run(self) -> None:
        from firmware_py.realtime import demote_current_thread
        demote_current_thread()
        while not self._stop.is_set():
            self._drain()
            self._stop.wait(self.period_s)
        self._drain()
        self._close(finish=True)
        if self.live is not None:
            self.live.close()
        if self._lock is not None:
            os.close(self._lock)              # (the lock goes with it)
            self._lock = None

    def _close(self, finish: bool) -> None:
        if self._file is None:
            return
        try:
            if finish:
                summary = getattr(self, "_summary", None)
                self.log.close({k: str(v) for k, v in summary.items()} if summary else None)
                self.written += self._unflushed
                self._unflushed = 0
            self._file.close()
        except OSError as exc:
            self._failed(exc)
            self.lost_on_disk += self._unflushed
            self._unflushed = 0
        self.log.mcap = None
        self._file = None

    def _open_segment(self) -> None:
        self._close(finish=True)
        self._last_open = time.monotonic()
        f = self._opener(self.folder / SEGMENT.format(self.segments))
        self.segments += 1
        try:
            self.log.open(f)
        except BaseException:
            self.log.mcap = None
            try:
                f.close()
            except OSError:
                pass
            raise
        self._file = f
        self._retain()

    def _retain(self) -> None:
        """Delete the oldest runs, then the oldest segments of this one, beyond the limit.
        Only run folders (not links) of finished runs — their writer's process gone — and
        only their regular files; anything else is left and counted."""
        try:
            runs = sorted((p for p in self.root.iterdir() if p.is_dir() and not p.is_symlink()
                           and any(p.glob(SEGMENT_GLOB))),
                          key=lambda p: p.stat().st_mtime)
            sizes = {p: sum(f.stat().st_size for f in p.glob(SEGMENT_GLOB)
                            if f.is_file() and not f.is_symlink()) for p in runs}
            total = sum(sizes.values())
            for run in runs:
                if total <= self.retention_bytes:
                    return
                if run == self.folder or _live(run):
                    continue
                for f in run.iterdir():
                    if f.is_file() and not f.is_symlink() and (
                            f.suffix == ".mcap" or f.name == LOCK_NAME):
                        f.unlink()
                    else:
                        self.errors += 1       # not ours to delete: left, counted
                try:
                    run.rmdir()
                except OSError:
                    pass
                total -= sizes[run]
            current = SEGMENT.format(self.segments - 1)
            for f in segments(self.folder):
                if total <= self.retention_bytes or f.name == current:
                    return
                total -= f.stat().st_size
                f.unlink()
        except OSError as exc:
            self._failed(exc)

    def _events(self) -> None:
        log = self.log
        transitions = self._transitions
        while self._seen_transitions < len(transitions):
            t, old, new, reason = transitions[self._seen_transitions]
            self._seen_transitions += 1
            log.add_transition(t, old, new, reason)
            if self.live is not None:
                self.live.event(t, 4 if new == "FAULT" else 2, f"{old} -> {new}: {reason}",
                                transition=(old, new, reason))
        while True:
            try:
                t, level, text = self._notes.get_nowait()
            except queue.Empty:
                return
            log.add_event(t, level, text)
            if self.live is not None:
                self.live.event(t, level, text)

    def _drain(self) -> None:
        try:
            self._drain_once()
        except Exception as exc:  # noqa: BLE001 - the writer thread never dies of its log
            self.errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._close(finish=False)

    def _drain_once(self) -> None:
        ring = self.ring
        try:
            if (self._ready and self._file is None
                    and time.monotonic() - self._last_open >= RETRY_OPEN_S):
                self._open_segment()             # after a disk error: try again, now and then
            self._events()
        except OSError as exc:
            self._failed(exc)
            self._close(finish=False)
        while True:
            # straight from the ring's memory, no copy (the slots stay taken until release)
            view, records = ring.pending(256)
            if view is None or not records:
                break
            if self.live is not None:
                self.live.rows(view, records)
            added = False
            try:
                mcap = self.log.mcap
                if self._file is None or mcap is None:
                    self.lost_on_disk += records
                    continue
                self.log.add_rows(view, records)
                self._unflushed += records
                added = True
                if mcap.position >= self.segment_bytes:
                    self._open_segment()
            except OSError as exc:          # disk full, drive gone: count, carry on
                self.lost_on_disk += self._unflushed + (0 if added else records)
                self._unflushed = 0
                self._failed(exc)
                self._close(finish=False)
            finally:
                view.release()
                ring.release(records)
        now = time.monotonic()
        if self.log.mcap is not None and now - self._last_flush >= self.flush_s:
            self._last_flush = now
            try:
                self.log.mcap.flush_chunk()
                self._file.flush()
                # on the disk, not in the page cache: a power loss then loses at most the
                # open chunk (this thread or process is off the loop)
                fileno = getattr(self._file, "fileno", None)
                if fileno is not None:
                    os.fdatasync(fileno())
                self.written += self._unflushed
                self._unflushed = 0
            except OSError as exc:
                self._failed(exc)
                self.lost_on_disk += self._unflushed
                self._unflushed = 0
                self._close(finish=False)
        if self.live is not None:
            joined = self.live.poll()
            if self.status is not None and self.live.readers and (
                    joined or self.status_due
                    or (self.status_periodic and now - self._last_status >= 1.0)):
                # once a second, at once for a reader that just came, and when told
                status = self.status()
                if status:
                    self._last_status = now
                    self.status_due = False
                    self.live.status(status)


def _live(run: Path) -> bool:
    """Is the run's writer still writing? (It holds an flock on its ``.writing`` file: no
    guess from a process id, which another process, or a reboot, may have taken.)"""
    try:
        fd = os.open(run / LOCK_NAME, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)
    except FileNotFoundError:
        return False
    except OSError:
        return True                          # not ours to judge: kept
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return True
    finally:
        os.close(fd)
    return False


def run_folder(folder: str | Path) -> Path:
    """A run's own folder: ``folder`` itself if it holds segments, else its newest run."""
    folder = Path(folder)
    if any(folder.glob(SEGMENT_GLOB)):
        return folder
    runs = sorted(p for p in folder.iterdir() if p.is_dir() and any(p.glob(SEGMENT_GLOB)))
    if not runs:
        raise FileNotFoundError(f"no telemetry run in {folder}")
    return runs[-1]


def read_log(folder: str | Path):
    """(columns, data as a float64 array of shape (records, columns), meta) of a run's log:
    ``folder`` an MCAP file, a run folder (every segment in order) or the telemetry folder
    (its newest run). Reads with the ``mcap`` library (the ``tools`` extra)."""
    import numpy as np

    from .run_log import read_cycles
    path = Path(folder)
    if path.is_file():
        found = [path]
        folder = path.parent
    else:
        folder = run_folder(path)
        found = segments(folder)
    columns: list[str] | None = None
    parts = []
    meta: dict[str, Any] = {"skipped": []}
    for f in found:
        if f.is_symlink() or not f.is_file():
            raise ValueError(f"{f}: not a regular file")
        try:
            names, units, data, run_meta = read_cycles(str(f))
        except ValueError as exc:
            if len(found) == 1:
                raise
            # a segment a crash left empty, cut in its header: the others still count
            meta["skipped"].append(str(exc))
            continue
        if columns is not None and names != columns:
            raise ValueError(f"{f}: other columns than the run's first segment")
        columns = names
        meta.setdefault("units", units)
        meta.update(run_meta)
        parts.append(data)
    if columns is None:
        raise ValueError(f"no readable telemetry segment in {folder}: "
                         + "; ".join(meta["skipped"]))
    meta["folder"] = str(folder)
    meta["segments"] = [str(f) for f in found]
    return columns, np.concatenate(parts), meta
