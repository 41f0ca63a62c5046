"""The firmware's live stream: telemetry rows, events and a status, on a local AF_UNIX
socket, for ``casterbrake bridge`` (which serves them to Foxglove and to the fleet over
Zenoh) — so the real-time unit itself never opens a network socket.

The firmware listens; readers connect (``SOCK_SEQPACKET``: each packet one message, in
order, its boundaries kept). Everything happens on the telemetry writer's thread, never on
the loop's, and nothing waits for a reader: every send is non-blocking, a packet that does
not fit in a reader's socket buffer is dropped and counted for that reader, a reader that
hung up or errs is closed. A reader's death, slowness or absence therefore changes nothing
for the loop or the MCAP log; a reader that (re)connects gets the hello and the stream from
then on.

Packets (first byte the kind):

* ``H`` + JSON: the hello, first on every connection: ``protocol``, ``robot_id``,
  ``columns``, ``units``, ``rate_hz``, ``epoch_offset_ns`` (wall clock minus the firmware's
  clock), ``pid``.
* ``R`` + ``count:u32`` + ``count`` rows of ``len(columns)`` little-endian float64: cycle
  records, exactly as in the telemetry ring and on the MCAP ``/cycle`` channel.
* ``E`` + JSON: an event: ``t_s``, ``level`` (foxglove.LogLevel), ``text``, and for a state
  transition ``transition`` = [old, new, reason].
* ``S`` + JSON: the status, once a second (:meth:`firmware_py.firmware.Firmware.live_status`).
"""

from __future__ import annotations

import json
import os
import socket
import stat
import struct
from dataclasses import dataclass, field
from typing import Any

PROTOCOL = 1
HELLO, ROWS, EVENT, STATUS = b"H", b"R", b"E", b"S"
MAX_ROWS_PER_PACKET = 64
MAX_READERS = 4
SEND_BUFFER_BYTES = 1 << 20
_FLAGS = socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL
_COUNT = struct.Struct("<I")


@dataclass
class Reader:
    sock: socket.socket
    sent: int = 0
    dropped: int = 0           # packets that found the reader's buffer full
    extra: dict[str, Any] = field(default_factory=dict)


class LiveServer:
    """The firmware's end of the live stream (see the module's doc). Never raises: a
    socket that cannot be made is kept in ``last_error`` and the stream is off."""

    def __init__(self, path: str, *, robot_id: str, columns: list[str], units: list[str],
                 epoch_offset_ns: int, rate_hz: float) -> None:
        self.path = path
        self.width = len(columns)
        self.row_bytes = 8 * self.width
        self._hello = HELLO + json.dumps({
            "protocol": PROTOCOL, "robot_id": robot_id, "columns": columns, "units": units,
            "rate_hz": rate_hz, "epoch_offset_ns": epoch_offset_ns,
            "pid": os.getpid()}).encode()
        self.listener: socket.socket | None = None
        self.readers: list[Reader] = []
        self.accepted = 0
        self.refused = 0
        self.dropped = 0           # packets lost to full reader buffers, all readers
        self.sent = 0
        self.errors = 0
        self.last_error: str | None = None

    # --------------------------------------------------------------- lifecycle
    def start(self) -> None:
        try:
            self._remove_stale()
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
            try:
                sock.bind(self.path)
                # the bridge runs as another user in the casterbrake group (the unit's
                # UMask=0077 would leave it the firmware's alone)
                os.chmod(self.path, 0o660)
                sock.listen(MAX_READERS)
                sock.setblocking(False)
            except OSError:
                sock.close()
                raise
            self.listener = sock
        except OSError as exc:
            self._error(exc)

    def _remove_stale(self) -> None:
        """A socket file left by a process that is gone is removed; one that answers is
        another firmware's (refused); anything that is not a socket is never touched."""
        try:
            st = os.lstat(self.path)
        except FileNotFoundError:
            return
        if not stat.S_ISSOCK(st.st_mode):
            raise FileExistsError(f"{self.path} exists and is not a socket: not removed")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            probe.connect(self.path)
        except ConnectionRefusedError:
            os.unlink(self.path)
            return
        except OSError as exc:
            raise OSError(f"{self.path}: {exc}") from None
        finally:
            probe.close()
        raise FileExistsError(f"{self.path}: another process serves a live stream there")

    def close(self) -> None:
        for r in self.readers:
            r.sock.close()
        self.readers.clear()
        if self.listener is not None:
            self.listener.close()
            self.listener = None
            try:
                os.unlink(self.path)
            except OSError:
                pass

    def _error(self, exc: BaseException) -> None:
        self.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"

    # ---------------------------------------------------------------- readers
    def poll(self) -> int:
        """Take the readers that connected since the last call (non-blocking); how many."""
        joined = 0
        if self.listener is None:
            return 0
        while True:
            try:
                sock, _ = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return joined
            except OSError as exc:
                self._error(exc)
                return joined
            if len(self.readers) >= MAX_READERS:
                self.refused += 1
                sock.close()
                continue
            try:
                sock.setblocking(False)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            except OSError as exc:
                self._error(exc)
            reader = Reader(sock)
            self.readers.append(reader)
            self.accepted += 1
            joined += 1
            self._send(reader, self._hello)

    def _send(self, reader: Reader, packet: bytes | bytearray) -> None:
        try:
            reader.sock.send(packet, _FLAGS)
            reader.sent += 1
            self.sent += 1
        except BlockingIOError:
            reader.dropped += 1
            self.dropped += 1
        except OSError:                    # hung up, reset: that reader is gone
            reader.sock.close()
            if reader in self.readers:
                self.readers.remove(reader)

    def _broadcast(self, packet: bytes | bytearray) -> None:
        for reader in list(self.readers):
            self._send(reader, packet)

    # --------------------------------------------------------------- messages
    def rows(self, view: memoryview, count: int) -> None:
        if not self.readers:
            return
        try:
            size = self.row_bytes
            for start in range(0, count, MAX_ROWS_PER_PACKET):
                n = min(MAX_ROWS_PER_PACKET, count - start)
                packet = bytearray(ROWS)
                packet += _COUNT.pack(n)
                packet += view[start * size:(start + n) * size]
                self._broadcast(packet)
        except Exception as exc:  # noqa: BLE001 - the stream never breaks the log
            self._error(exc)

    def event(self, t_s: float, level: int, text: str,
              transition: tuple[str, str, str] | None = None) -> None:
        if not self.readers:
            return
        try:
            self._broadcast(EVENT + json.dumps(
                {"t_s": t_s, "level": level, "text": text,
                 "transition": list(transition) if transition else None}).encode())
        except Exception as exc:  # noqa: BLE001
            self._error(exc)

    def status(self, status: dict[str, Any]) -> None:
        if not self.readers:
            return
        try:
            self._broadcast(STATUS + json.dumps(status, default=str).encode())
        except Exception as exc:  # noqa: BLE001
            self._error(exc)

    def diagnostics(self) -> dict[str, Any]:
        return {"path": self.path, "listening": self.listener is not None,
                "readers": len(self.readers), "accepted": self.accepted,
                "refused": self.refused, "sent": self.sent, "dropped": self.dropped,
                "errors": self.errors, "last_error": self.last_error}


def parse_packet(packet: bytes, width: int) -> tuple[bytes, Any]:
    """A reader's side: (kind, content) of one packet — JSON for H/E/S, (count, rows bytes)
    for R. A malformed packet raises ValueError naming what is wrong."""
    if not packet:
        raise ValueError("empty packet")
    kind = packet[:1]
    if kind == ROWS:
        if len(packet) < 5:
            raise ValueError(f"rows packet of {len(packet)} bytes")
        (count,) = _COUNT.unpack_from(packet, 1)
        if len(packet) != 5 + count * 8 * width:
            raise ValueError(f"rows packet of {len(packet)} bytes for {count} rows of "
                             f"{width} columns")
        return kind, (count, packet[5:])
    if kind in (HELLO, EVENT, STATUS):
        try:
            return kind, json.loads(packet[1:])
        except (ValueError, RecursionError) as exc:
            raise ValueError(f"{kind.decode()} packet: not JSON ({exc})") from None
    raise ValueError(f"unknown packet kind {kind!r}")
