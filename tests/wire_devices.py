"""Stand-ins for wire devices in tests that use a backend's real drivers without the
simulated robot: the F/T sensor's answers on a pty's master side."""

from __future__ import annotations

import os
import select
import threading

from drivers import bota_serial as b
from hal.interfaces import Clock
from waiting import wait_for


class SensorResponder(threading.Thread):
    """The sensor's side of the setup on the pty's master: answers each command (bare, as
    the sensor takes them) with ``r,<status>,<letter>,0`` (``refuse``: that letter gets
    status 1) and a reset ``I`` with its boot text and ``identity``; records them."""

    def __init__(self, fd, answer=True, refuse=None, stream_hz=0.0, wrench=(0.0,) * 6,
                 identity=("BFT-SENS-SER-M8", 1234, "1.1.0")):
        super().__init__(daemon=True)
        self.identity = identity
        self.fd, self.answer, self.refuse, self.lines = fd, answer, refuse, []
        self.stream_hz, self.wrench, self.frames = stream_hz, wrench, 0
        self.stop = threading.Event()
        self.streaming = False         # run mode: after the host's R, until its next C
        self._write_lock = threading.Lock()

    def _frame(self, stamp_us: int) -> bytes:
        # a measurement frame, with a little noise as every real reading has (a sensor
        # sending bit-identical values is a frozen one), stamped with the sensor's own clock
        noise = 1e-3 * ((self.frames * 7919) % 13 - 6)
        self.frames += 1
        return b.pack_frame(0, [v + noise for v in self.wrench], stamp_us, 25.0)

    def _write(self, data: bytes) -> None:
        with self._write_lock:            # (the test's thread and this one both write)
            os.write(self.fd, data)

    def send_frame(self, stamp_us: int) -> None:
        """One measurement frame now, from the caller's thread, stamped ``stamp_us`` (a test
        clock drives the sensor: :class:`FrameStepClock`)."""
        self._write(self._frame(stamp_us))

    def run(self):
        import time
        pending = b""
        period = 1.0 / self.stream_hz if self.stream_hz else 0.01
        next_frame = start = time.monotonic()
        while not self.stop.is_set():
            ready, _, _ = select.select([self.fd], [], [], min(period, 0.01))
            now = time.monotonic()
            if self.stream_hz and now >= next_frame:
                # a measurement frame, with a little noise as every real reading has (a
                # sensor sending bit-identical values is a frozen one), stamped with the
                # time it is sent, as the sensor's own clock would: a thread that runs late
                # skips samples rather than falling behind real time
                try:
                    self._write(self._frame(int((now - start) * 1e6)))
                except OSError:
                    return
                next_frame += period * max(1, int((now - next_frame) / period) + 1)
            if not ready:
                continue
            try:
                pending += os.read(self.fd, 4096)
            except OSError:
                return
            while pending:
                found = b.complete_command(pending)
                if found is None:
                    break
                line, pending = found
                if not line:
                    continue
                self.lines.append(line)
                letter = chr(line[0])
                if letter in "CR":
                    self.streaming = letter == "R"
                if self.answer:
                    self._write(b.identity_text(*self.identity) if letter == "I"
                                else b.ack_line(letter, 1 if letter == self.refuse else 0))


class FrameStepClock(Clock):
    """Test time for a backend whose F/T sensor is a :class:`SensorResponder` on a pty: the
    backend's real drivers, in time the test drives. ``sleep_until(deadline)`` has the
    sensor, once it streams, send the frame of that instant and waits (an event: bytes on
    the host's side, 60 s at most) until the host can read it; while the host sets the
    sensor up, it waits for the sensor's next answer instead (a minute of silence passes
    every set-up timeout at once: a DeviceTimeout, not a hang). Then the time is the
    deadline. So the verdict never depends on when the responder's thread got a core."""

    def __init__(self, sensor: SensorResponder, port) -> None:
        self.sensor, self.port, self.t = sensor, port, 0.0

    def now(self) -> float:
        return self.t

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s <= self.t:
            return
        if self.sensor.streaming:
            before = self.port.in_waiting
            self.sensor.send_frame(int(deadline_s * 1e6))
            wait_for(lambda: self.port.in_waiting > before, timeout_s=60.0,
                           what="the sensor's frame on the host's side of the pty")
        elif not select.select([self.port], [], [], 60.0)[0]:
            deadline_s = float("inf")
        self.t = deadline_s
