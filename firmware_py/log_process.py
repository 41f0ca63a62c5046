"""The run's log and live stream in a process of their own.

Why a process: the firmware is one Python interpreter, and every thread in it takes turns
on one lock (the GIL). Encoding MCAP and serving the live stream cost the writer some
hundreds of µs of interpreter time per second of data; in the loop's process each of
those moments is one in which a waking loop must first get the lock back (measured by
``make bench``, benchmarks/bench_live.py: the lateness p99 grew by about 150 µs with the
encoding on a thread). So the firmware's side stays what the old raw log was — a thread
that moves the ring's bytes on, now into a socket instead of a file — and this process,
with an interpreter of its own, at normal priority and nice 10, does the rest.

Parent (:class:`LogForwarder`, the firmware's ``writer``) → child, one packet each on a
``SOCK_SEQPACKET`` socket pair:

* ``C`` + JSON: the configuration (first, once);
* ``R`` + ``count:u32`` + rows: cycle records, straight from the ring;
* ``T`` + JSON ``[t, old, new, reason]``: a state transition;
* ``N`` + JSON ``[t, level, text]``: a warning, an overrun, a traceback;
* ``S`` + JSON: the firmware's status, once a second, for the live stream;
* ``Q`` + JSON: the run's summary: finish the file and exit.

Child → parent: ``K`` + JSON counters (folder, written, lost_on_disk, errors, last_error,
segments, live) after each drain, and a last one before it exits.

If the child dies, the firmware notes it (a warning), counts the records it could not hand
over as lost, and starts a new child (a new run folder) after ``RESPAWN_S``; the loop never
waits for any of it.
"""

from __future__ import annotations

import json
import os
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from .telemetry import TelemetryRing

ROWS_PER_PACKET = 64
RESPAWN_S = 5.0
HANG_S = 3.0              # a child that confirms nothing this long while fed is hung: killed
START_S = 1.0             # the longest wait for its first report, before the loop runs
START_LIMIT_S = 15.0      # a child that has not reported this long after its start: hung
FINISH_S = 3.5            # the wait for its last report, after the loop stopped
SOCKET_BUFFER = 4 << 20
_COUNT = struct.Struct("<I")


def _spawn(sock: socket.socket) -> int:
    """Start ``python -P -m firmware_py.log_process`` with ``sock`` as fd 3 (dup2'd by
    posix_spawn: no other descriptor of ours goes with it), under SCHED_OTHER (the firmware
    may already be SCHED_FIFO, which a child would inherit), nice 10, and on the CPUs the
    loop is not pinned to. ``-P``: not the working directory (on the robot the firmware's
    writable state folder) first on the module path."""
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH")
                                else "")
    # the calling thread's signal mask is not the child's business (setsigmask)
    kwargs: dict[str, Any] = {"file_actions": [(os.POSIX_SPAWN_DUP2, sock.fileno(), 3)],
                              "setsigmask": ()}
    if sys.platform.startswith("linux"):
        kwargs["scheduler"] = (os.SCHED_OTHER, os.sched_param(0))
    pid = os.posix_spawn(sys.executable,
                         [sys.executable, "-P", "-m", "firmware_py.log_process"], env, **kwargs)
    try:
        os.setpriority(os.PRIO_PROCESS, pid, 10)
    except OSError:
        pass
    try:
        # not the loop's core when the loop is pinned (realtime cpu_affinity)
        from .realtime import ORIGINAL_AFFINITY
        every = ORIGINAL_AFFINITY or set(range(os.cpu_count() or 1))
        others = every - os.sched_getaffinity(0)
        os.sched_setaffinity(pid, others or every)
    except (OSError, AttributeError):
        pass
    return pid


class LogForwarder:
    """The firmware's side: drains its :class:`TelemetryRing` into the log process, with
    the transitions and notes; has the counters a :class:`~firmware_py.telemetry.
    TelemetryWriter` has.

    Counting: ``written`` is what the log processes confirmed on disk; ``lost_on_disk``
    what they reported lost, what could not be handed over, and — for a child that died
    or hung — everything it was given and never confirmed (some of it may be in its
    file: it is counted lost, not guessed written). At a clean stop written + lost =
    the records taken from the ring.

    ``clock`` (monotonic, s) is the supervision's: the respawn delay and the hang limits
    are measured on it, so a test can drive them by hand. The bounded waits for a child
    (its first report, its last within ``finish_s``, its reaping) and the status's
    once-a-second are on the host's monotonic clock."""

    def __init__(self, ring: TelemetryRing, config: dict[str, Any],
                 transitions: list | None = None, status=None, period_s: float = 0.05,
                 events=None, respawn_s: float | None = None, hang_s: float | None = None,
                 finish_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.ring = ring
        # (the module's bounds, read now: a test suite on a loaded machine sets them wide)
        self.respawn_s = RESPAWN_S if respawn_s is None else respawn_s
        self.hang_s = HANG_S if hang_s is None else hang_s
        self.finish_s = FINISH_S if finish_s is None else finish_s
        self.clock = clock
        # each packet's head, b"R" + its row count, made once
        self._row_heads = [b"R" + _COUNT.pack(n) for n in range(ROWS_PER_PACKET + 1)]
        self.config = config
        self.period_s = period_s
        self.status = status if config.get("live") else None
        self.events = events            # the firmware's event queue, for our warnings
        self._transitions = transitions if transitions is not None else []
        self._seen = 0
        self._notes: list[tuple[float, int, str]] = []
        self._notes_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="log-forwarder", daemon=True)
        self._sock: socket.socket | None = None
        self._pid: int | None = None
        self._died_at = -1e300
        self._summary: dict | None = None
        self._finishing = False
        self._summary_sent = False      # after it the child reads nothing more
        self.children = 0
        self.lost_in_transfer = 0       # records never handed over (no child, a full socket)
        self.counters: dict[str, Any] = {}
        self._sent = 0                  # records handed to the current child
        self._taken = 0                 # of those, the ones it says it has taken
        self._progress_at = -1e300      # when that last grew (or it started)
        self._child_errors = 0
        self._previous_written = 0      # what earlier children confirmed
        self._previous_lost = 0
        self._previous_errors = 0
        self._errors = 0                # the forwarder's own (a child dead or hung)
        self._last_error: str | None = None
        self.last_status = -1e300

    # -------------------------------------------------------------- counters
    @property
    def folder(self) -> Any:
        from pathlib import Path
        f = self.counters.get("folder")
        return Path(f) if f else Path(self.config["files"]["folder"])

    @property
    def written(self) -> int:
        return self._previous_written + int(self.counters.get("written", 0))

    @property
    def lost_on_disk(self) -> int:
        return (self._previous_lost + int(self.counters.get("lost_on_disk", 0))
                + self.lost_in_transfer)

    @property
    def errors(self) -> int:
        return self._previous_errors + int(self.counters.get("errors", 0)) + self._errors

    @property
    def last_error(self) -> str | None:
        return self._last_error or self.counters.get("last_error")

    @property
    def segments(self) -> int:
        return int(self.counters.get("segments", 0))

    @property
    def live(self) -> Any:
        live = self.counters.get("live")
        return None if live is None else _Diagnostics(live)

    # ------------------------------------------------------------- lifecycle
    def note(self, t_s: float, level: int, text: str) -> None:
        with self._notes_lock:
            self._notes.append((t_s, level, text))

    def start(self, timeout_s: float = START_S) -> None:
        """Start the child and wait (before the loop runs, at most ``timeout_s``) for its
        first report: its run folder, or why it has none."""
        self._launch()
        end = time.monotonic() + timeout_s
        while self._sock is not None and not self.counters and time.monotonic() < end:
            self._read_counters(0.05)
        # a child slower than that to start (a cold card) is not waited for: its report
        # comes to the forwarder, and one that never reports is killed as hung
        self._thread.start()

    def _launch(self) -> None:
        parent, child = socket.socketpair(socket.AF_UNIX,
                                          socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
        try:
            for s in (parent, child):
                s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SOCKET_BUFFER)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_BUFFER)
            self._pid = _spawn(child)
        except OSError as exc:
            parent.close()
            self._died_at = self.clock()
            self._count_error(f"cannot start the log process: {exc}")
            return
        finally:
            child.close()
        parent.setblocking(False)      # every send: taken now, or dropped and counted
        self._sock = parent
        self.children += 1
        self.counters = {}
        self._sent = 0
        self._taken = 0
        self._child_errors = 0
        self._progress_at = self.clock()
        # the child finishes its file within our bound, with a second to report it
        self._send(b"C" + json.dumps({**self.config,
                                      "finish_s": max(0.5, self.finish_s - 1.0)}).encode())

    def stop(self, timeout_s: float | None = None, summary: dict | None = None) -> None:
        """Hand the child the run's summary and wait for it to finish the log (at most
        ``finish_s``, then it is killed); the forwarder's thread is waited for at most
        ``timeout_s`` (default ``finish_s`` + 2 s)."""
        self._summary = summary
        self._stop.set()
        self._thread.join(self.finish_s + 2.0 if timeout_s is None else timeout_s)

    # ------------------------------------------------------------------ run
    def _run(self) -> None:
        from .realtime import demote_current_thread
        demote_current_thread()
        while not self._stop.is_set():
            self._cycle()
            self._stop.wait(self.period_s)
        self._cycle()
        if self._sock is not None:
            self._finishing = True
            end = time.monotonic() + self.finish_s
            summary = b"Q" + json.dumps(self._summary or {}, default=str).encode()
            # the summary is what makes the child finish: a full socket (a child behind on
            # a small buffer) must not drop it, so it is offered again while the child
            # drains, within the same bound as the finish
            while (not self._send(summary) and self._sock is not None and time.monotonic() < end):
                if self._read_counters(0.01) == "closed":
                    break
            self._summary_sent = True
            while self._sock is not None and time.monotonic() < end:
                if self._read_counters(0.2) == "closed":
                    break
                # (anything the loop recorded after the summary: counted lost, the
                # child takes no more)
                self._forward()
            if self._sock is not None:
                self._failed(f"the log process did not finish within {self.finish_s:g} s",
                             kill=True)
            self._reap()

    def _cycle(self) -> None:
        try:
            if (self._sock is None and not self._stop.is_set()
                    and self.clock() - self._died_at >= self.respawn_s):
                self._launch()
            self._forward()
            self._read_counters(0.0)
            now = self.clock()
            # before its first report a child may still be starting (a cold card): a longer
            # limit, counted from its start
            limit = self.hang_s if self.counters else START_LIMIT_S
            if (self._sock is not None and self._sent > self._taken
                    and now - self._progress_at >= limit):
                self._failed(f"the log process confirmed nothing for {self.hang_s:g} s "
                             f"(hung): killed; a new one in {self.respawn_s:g} s", kill=True)
        except Exception as exc:  # noqa: BLE001 - the forwarder never dies
            self._failed(f"log forwarder: {type(exc).__name__}: {exc}", kill=True)

    def _forward(self) -> None:
        ring = self.ring
        # transitions and notes are kept until the child takes them (a full socket now is
        # tried again next cycle: a FAULT's transition is never dropped)
        while self._seen < len(self._transitions):
            if not self._send(b"T" + json.dumps(list(self._transitions[self._seen])).encode()):
                break
            self._seen += 1
        with self._notes_lock:
            notes, self._notes = self._notes, []
        for k, n in enumerate(notes):
            if not self._send(b"N" + json.dumps(list(n)).encode()):
                with self._notes_lock:
                    self._notes[:0] = notes[k:]
                break
        now = time.monotonic()
        if self.status is not None and now - self.last_status >= 1.0:
            self.last_status = now
            try:
                status = json.dumps(self.status(), default=str).encode()
            except Exception:  # noqa: BLE001 - a status that cannot be made is skipped
                status = b""
            if status:
                self._send(b"S" + status)
        while True:
            view, records = ring.pending(ROWS_PER_PACKET)
            if view is None or not records:
                return
            try:
                # straight from the ring's memory (gathered by the kernel): no copy of the
                # rows in this process, which shares its interpreter with the loop
                sent = self._send(self._row_heads[records], view)
            finally:
                view.release()
                ring.release(records)
            if sent:
                if self._sent == self._taken:
                    self._progress_at = self.clock()    # (the clock starts when fed)
                self._sent += records
            else:
                self.lost_in_transfer += records

    def _send(self, *parts: bytes | bytearray | memoryview) -> bool:
        """One packet of ``parts``, gathered by the kernel; never waits: a full socket drops
        it (False). After the summary nothing goes: the child reads no more, and a packet
        left unread in its socket when it closes resets the connection, which would lose its
        last report (a status due while it finishes, on a busy machine)."""
        if self._sock is None or self._summary_sent:
            return False
        try:
            self._sock.sendmsg(parts, (), socket.MSG_NOSIGNAL | socket.MSG_DONTWAIT)
            return True
        except BlockingIOError:
            return False
        except OSError as exc:
            self._failed(f"the log process is gone ({exc}); a new one in "
                         f"{self.respawn_s:g} s")
            return False

    def _read_counters(self, timeout_s: float) -> str | None:
        sock = self._sock
        if sock is None:
            return "closed"
        try:
            if timeout_s > 0:
                sock.settimeout(timeout_s)
            else:
                sock.setblocking(False)
            while True:
                try:
                    packet = sock.recv(1 << 16)
                except (BlockingIOError, TimeoutError):
                    return None
                except OSError as exc:
                    self._failed(f"the log process is gone ({exc}); a new one in "
                                 f"{self.respawn_s:g} s")
                    return "closed"
                if not packet:
                    if self._finishing and self.counters.get("done"):
                        self._close_socket()
                    elif self._finishing:
                        self._failed("the log process ended before its last report")
                    else:
                        self._failed(f"the log process ended; a new one in "
                                     f"{self.respawn_s:g} s")
                    return "closed"
                if packet[:1] == b"K":
                    try:
                        self.counters = json.loads(packet[1:])
                    except ValueError:
                        continue
                    taken = int(self.counters.get("received", 0))
                    if taken > self._taken:
                        self._taken = taken
                        self._progress_at = self.clock()
                    errors = int(self.counters.get("errors", 0))
                    if errors > self._child_errors:
                        # the child's own trouble (a full disk): said once per new error
                        self._child_errors = errors
                        if self.events is not None:
                            self.events.put(("warning", "telemetry: "
                                             f"{self.counters.get('last_error')}"))
                if timeout_s > 0:
                    return None
        finally:
            if self._sock is not None:
                self._sock.setblocking(False)

    # --------------------------------------------------------------- failure
    def _count_error(self, why: str) -> None:
        self._errors += 1
        self._last_error = why
        if self.events is not None:
            self.events.put(("warning", f"telemetry: {why}"))

    def _failed(self, why: str, kill: bool = False) -> None:
        """The child is dead, hung or unusable: what it was given and did not confirm is
        lost; it is killed if asked; a new one comes after ``respawn_s``."""
        if self._sock is None and self._pid is None:
            return
        written = int(self.counters.get("written", 0))
        self._previous_written += written
        self._previous_lost += max(0, self._sent - written)
        self._previous_errors += int(self.counters.get("errors", 0))
        self.counters = {k: v for k, v in self.counters.items()
                         if k in ("folder", "segments", "live")}
        self._sent = self._taken = 0
        if kill and self._pid is not None:
            try:
                os.kill(self._pid, 9)
            except OSError:
                pass
        self._close_socket()
        self._reap()
        self._died_at = self.clock()
        self._count_error(why)

    def _close_socket(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def _reap(self, timeout_s: float = 1.0) -> None:
        """Collect the child (bounded: it is sent SIGKILL if it has not exited)."""
        if self._pid is None:
            return
        end = time.monotonic() + timeout_s
        killed = False
        while True:
            try:
                pid, _ = os.waitpid(self._pid, os.WNOHANG)
            except ChildProcessError:
                break
            if pid:
                break
            if time.monotonic() >= end:
                if killed:
                    break                      # (a zombie at worst; reaped at exit)
                try:
                    os.kill(self._pid, 9)
                except OSError:
                    pass
                killed = True
                end = time.monotonic() + timeout_s
            time.sleep(0.01)
        self._pid = None


class _Diagnostics:
    """The child's live-stream counters, read as the LiveServer's attributes are."""

    def __init__(self, d: dict[str, Any]) -> None:
        self._d = d
        self.__dict__.update(d)

    def diagnostics(self) -> dict[str, Any]:
        return dict(self._d)


# ---------------------------------------------------------------------- the child
def child_main(fd: int = 3) -> int:
    import signal

    # The firmware ends this process (the summary, or its socket closing), never a signal:
    # Ctrl-C reaches the whole process group and systemd's stop the whole unit, and either
    # would cut the file short before the firmware's last records and its summary.
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    from .live import LiveServer
    from .run_log import RunLog
    from .telemetry import TelemetryWriter

    sock = socket.socket(fileno=fd)
    packet = sock.recv(1 << 20)
    if packet[:1] != b"C":
        return 2
    cfg = json.loads(packet[1:])
    log_args = cfg["run_log"]
    for names in ("state_names", "mode_names"):            # (JSON keys are strings)
        log_args[names] = {int(k): v for k, v in log_args[names].items()}
    ring = TelemetryRing(log_args["columns"], cfg["capacity"])
    run_log = RunLog(**log_args)
    live = LiveServer(**cfg["live"]) if cfg.get("live") else None
    files = cfg["files"]
    transitions: list = []
    status: dict[str, Any] = {}
    writer = TelemetryWriter(ring, files["folder"], run_log,
                             segment_bytes=int(files["segment_bytes"]),
                             retention_bytes=int(files["retention_bytes"]),
                             transitions=transitions, live=live,
                             status=(lambda: status) if live is not None else None,
                             status_periodic=False)

    received = [0]
    full_reported = [False]

    def counters(done: bool = False) -> bytes:
        return b"K" + json.dumps({"done": done,
            "folder": str(writer.folder), "received": received[0], "written": writer.written,
            "lost_on_disk": writer.lost_on_disk + ring.dropped, "errors": writer.errors,
            "last_error": writer.last_error, "segments": writer.segments,
            "live": live.diagnostics() if live is not None else None}).encode()
    writer.start()
    sock.send(counters())
    summary: dict = {}
    while True:
        try:
            packet = sock.recv(1 << 20)
        except OSError:
            break
        if not packet:
            break                           # the firmware is gone: finish the file
        kind = packet[:1]
        if kind == b"R":
            (count,) = _COUNT.unpack_from(packet, 1)
            received[0] += count
            rows = memoryview(packet)[5:]
            size = 8 * ring.width
            base = ring.slot()
            k = 0
            while k < count and base >= 0:
                # the row's bytes into the ring's own memory, no object per row
                ring.bytes[8 * base:8 * base + size] = rows[k * size:(k + 1) * size]
                ring.commit()
                k += 1
                if k < count:
                    base = ring.slot()
            if k < count:
                ring.dropped += count - k - 1      # (slot() counted the first)
                if not full_reported[0]:
                    # its writer takes nothing (a disk stuck in a write): said once, so the
                    # firmware warns; the records are counted lost
                    full_reported[0] = True
                    writer.errors += 1
                    writer.last_error = ("the log process's ring is full (the disk is slow "
                                         "or stuck): records dropped")
        elif kind == b"T":
            transitions.append(tuple(json.loads(packet[1:])))
        elif kind == b"N":
            t, level, text = json.loads(packet[1:])
            writer.note(float(t), int(level), str(text))
        elif kind == b"S":
            status.clear()
            status.update(json.loads(packet[1:]))
            writer.status_due = True
        elif kind == b"Q":
            summary = json.loads(packet[1:])
            break
        try:
            sock.send(counters(), socket.MSG_DONTWAIT)
        except OSError:
            pass
    writer.stop(timeout_s=float(cfg.get("finish_s", FINISH_S - 1.0)), summary=summary)
    try:
        sock.setblocking(True)
        sock.send(counters(done=True))
    except OSError:
        pass
    sock.close()
    return 0


if __name__ == "__main__":
    sys.exit(child_main())
