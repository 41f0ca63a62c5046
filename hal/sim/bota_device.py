"""A simulated Bota serial F/T sensor on the master side of a pty pair, backed by the
physics sim: each new simulated sample goes out as a binary frame (its own rate, mounting
yaw, bias and noise come from the sim's F/T model). Fault knobs (time windows):
``garbage`` (random bytes between frames), ``unplug`` (the device disappears: the master
closes and the host's reads fail with EIO), ``mute`` (it does not answer commands)."""

from __future__ import annotations

import os
import time
from typing import Any

from drivers import bota_serial


class SimBotaDevice:
    NAME = "BFT-SENS-SER-M8"              # what it says after a reset (sim values)
    SERIAL_NUMBER = 4242
    FIRMWARE_VERSION = "1.2.0-sim"

    # the longest wall-clock wait for the kernel's pty hand-off of a frame, in a run on
    # simulated time: microseconds when idle, but a worker starved on a loaded machine may
    # take seconds, and a frame not yet handed off reads as a stale sensor (a FAULT that
    # the simulated world did not have). Only a broken pty reaches this bound.
    HANDOFF_TIMEOUT_S = 30.0

    def __init__(self, world: Any, master_fd: int,
                 faults: dict[str, tuple[tuple[float, float], ...]] | None = None,
                 host_port: Any = None) -> None:
        self.world = world
        self.fd = master_fd
        os.set_blocking(master_fd, False)       # a host that stops reading must not stall us
        # In simulated time the world runs far ahead of the kernel, which hands pty data to
        # the reader asynchronously: wait (real time, bounded) until the host side can see
        # each frame, so a frame is never "late" in simulated time. None: do not wait.
        self.host_port = host_port
        self.faults = faults or {}
        self._last_frame = b""
        self._sent_sequence = world.ft_sequence - 1   # the current sample goes out first
        self.unplugged = False
        self.written = 0
        self.streaming = True          # until the host's ``C``; again after ``R``
        self.commands: list[bytes] = []
        self._command = b""

    def _active(self, name: str, t: float) -> bool:
        return any(start <= t < end for start, end in self.faults.get(name, ()))

    def receive(self, now_s: float) -> None:
        """Host → sensor: each complete command (bare, no terminator: the sensor knows a
        command from its form, :func:`drivers.bota_serial.complete_command`) is answered as
        the sensor does (``r,0,<letter>,0``); ``C`` stops the stream until ``R``; ``I`` (a
        software reset) prints the boot text with the sensor's identity and streams again.
        The settings themselves are the sim's."""
        if self.unplugged or self._active("mute", now_s):
            return
        try:
            data = os.read(self.fd, 4096)
        except (BlockingIOError, OSError):
            return
        self._command += data
        while self._command:
            found = bota_serial.complete_command(self._command)
            if found is None:
                break                              # the rest of a command is still coming
            line, self._command = found
            if not line:
                continue                           # noise dropped up to the next letter
            letter = chr(line[0])
            self.commands.append(line)
            reply = bota_serial.ack_line(letter)
            if letter == "C":
                self.streaming = False
            elif letter == "R":
                self.streaming = True
            elif letter == "I":
                self.streaming = True
                reply = bota_serial.identity_text(self.NAME, self.SERIAL_NUMBER,
                                                  self.FIRMWARE_VERSION)
            elif letter == "f":
                # the filter sets the rate: the simulated sensor samples at what it gives
                try:
                    sinc = int(line.split(b",")[1])
                    self.world.ft_period_s = bota_serial.sample_period_s(sinc)
                except (IndexError, ValueError):
                    pass
            try:
                os.write(self.fd, reply)
            except OSError:
                pass

    def publish(self, now_s: float) -> None:
        if self.unplugged:
            return
        if self._active("unplug", now_s):
            self.unplugged = True
            os.close(self.fd)
            return
        w = self.world
        if not self.streaming:
            return
        if w.ft_sequence == self._sent_sequence:
            return                                  # no new sample since the last frame
        self._sent_sequence = w.ft_sequence
        if self._active("frozen", now_s) and self._last_frame:
            frame = self._last_frame                # the same bytes again: values and stamp
        else:
            v = list(w.ft_values)
            status = bota_serial.STATUS_INVALID if v[0] != v[0] else 0
            if self._active("over_range", now_s):
                v = [x * 1e6 for x in v]            # far beyond any rated range, status 0
            if self._active("raw", now_s):
                status |= bota_serial.STATUS_RAW
            if self._active("too_long", now_s):
                status |= bota_serial.STATUS_TOO_LONG
            frame = bota_serial.pack_frame(status, v, int(w.ft_time_s * 1e6), 30.0)
            self._last_frame = frame
        if self._active("garbage", now_s):
            frame = bytes(w.rng.randrange(256) for _ in range(11)) + frame
        try:
            before = self.host_port.in_waiting if self.host_port is not None else 0
            self.written += os.write(self.fd, frame)
        except OSError:
            return                                  # host not reading: the pty is full
        if self.host_port is not None and before == 0:     # (a host not reading: no wait)
            # the kernel's hand-off takes microseconds when idle, but its worker may wait for
            # a core on a loaded machine: wait for the event (yielding the core to it), with
            # a bound that only a broken pty reaches
            deadline = time.monotonic() + self.HANDOFF_TIMEOUT_S
            while self.host_port.in_waiting < before + len(frame) and time.monotonic() < deadline:
                os.sched_yield()
