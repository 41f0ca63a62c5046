"""systemd's notify protocol without a dependency: datagrams to ``$NOTIFY_SOCKET``.

``READY=1`` after self-test, ``STATUS=…`` with state and timing, ``WATCHDOG=1`` while the
loop is healthy, ``STOPPING=1`` on shutdown. Without ``NOTIFY_SOCKET`` (not under systemd)
every call does nothing. ``$WATCHDOG_USEC`` (set by ``WatchdogSec=``) gives the ping
interval; pings go out at least every half of it, and only if the loop has advanced since
the last ping — a stalled loop stops them and systemd restarts the service.
"""

from __future__ import annotations

import os
import socket
import threading


class Notifier:
    def __init__(self, environ=None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET")
        self.sock: socket.socket | None = None
        self.address: str | None = None
        if address:
            if address.startswith("@"):
                address = "\0" + address[1:]         # abstract namespace
            self.address = address
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self.sock.setblocking(False)
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        self.watchdog_s = None
        if usec and (not pid or pid == str(os.getpid())):
            try:
                self.watchdog_s = int(usec) / 1e6
            except ValueError:
                self.watchdog_s = None
        self.sent = 0
        self.failures = 0

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    def send(self, *fields: str) -> bool:
        """Send ``KEY=VALUE`` fields in one datagram; never blocks, never raises."""
        if self.sock is None:
            return False
        try:
            self.sock.sendto("\n".join(fields).encode(), self.address or "")
            self.sent += 1
            return True
        except OSError:
            self.failures += 1
            return False

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None


class WatchdogPinger:
    """A non-real-time thread that pings systemd while ``healthy()`` says the loop is alive
    (its cycle counter moved since the last ping) and sends ``STATUS=`` each second.

    ``wait(timeout_s) -> bool`` waits one interval and says whether to stop; by default the
    stop event's timed wait (the wall clock). A test passes a clock of its own and runs
    :meth:`serve` on its thread, stepping the pinger in time it controls."""

    def __init__(self, notifier: Notifier, heartbeat, healthy, status, wait=None) -> None:
        self.notifier = notifier
        self.heartbeat = heartbeat     # () -> int, the loop's cycle counter
        self.healthy = healthy         # () -> bool
        self.status = status           # () -> str
        interval = notifier.watchdog_s / 2.0 if notifier.watchdog_s else 1.0
        self.interval_s = min(interval, 1.0)
        self._stop = threading.Event()
        self._wait = self._stop.wait if wait is None else wait
        self._thread = threading.Thread(target=self._run, name="systemd-notify", daemon=True)
        self.pings = 0

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)

    def _run(self) -> None:
        from firmware_py.realtime import demote_current_thread
        demote_current_thread()
        self.serve()

    def serve(self) -> None:
        """The pinger's loop on the calling thread, until ``wait`` says stop: each
        ``interval_s`` a ``WATCHDOG=1`` if the counter moved since the previous interval
        and ``healthy()``; ``STATUS=`` in the first interval and each second after."""
        last = self.heartbeat()
        since_status = 1e9
        while not self._wait(self.interval_s):
            beat = self.heartbeat()
            fields = []
            if self.notifier.watchdog_s and beat != last and self.healthy():
                fields.append("WATCHDOG=1")
                self.pings += 1
            last = beat
            since_status += self.interval_s
            if since_status >= 1.0:
                try:
                    fields.append("STATUS=" + self.status())
                except Exception as exc:  # noqa: BLE001 - a status bug must not stop pings
                    fields.append(f"STATUS=status unavailable ({type(exc).__name__})")
                since_status = 0.0
            if fields:
                self.notifier.send(*fields)
