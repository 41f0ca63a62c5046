"""Stand-ins for wire devices in tests that use a backend's real drivers without the
simulated robot: the F/T sensor's answers on a pty's master side."""

from __future__ import annotations

import os
import select
import threading

from drivers import bota_serial as b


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
                noise = 1e-3 * ((self.frames * 7919) % 13 - 6)
                values = [v + noise for v in self.wrench]
                stamp_us = int((now - start) * 1e6)
                try:
                    os.write(self.fd, b.pack_frame(0, values, stamp_us, 25.0))
                except OSError:
                    return
                self.frames += 1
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
                if self.answer:
                    letter = chr(line[0])
                    os.write(self.fd, b.identity_text(*self.identity) if letter == "I"
                             else b.ack_line(letter, 1 if letter == self.refuse else 0))
