"""The F/T sensor on a serial line (``drivers/bota_serial.py``) as a HAL device.

Each read takes whatever bytes are waiting (never blocks), feeds the frame parser and
publishes the newest good frame, stamped with the clock at arrival. An unplugged device
(EIO, the port gone) is a ``BusError``; a frame whose status says invalid measurements is
``CorruptData``; CRC failures and resynchronisations are counted by the parser and cost
only frames (the sample then ages, and the age limit catches a line that stays bad).
"""

from __future__ import annotations

from drivers import bota_serial

from .errors import BusError, CorruptData
from .interfaces import Clock, ForceTorqueSensor, WrenchSample


class SerialForceTorqueSensor(ForceTorqueSensor):
    def __init__(self, port, clock: Clock, max_age_s: float, setup_commands=()) -> None:
        super().__init__(max_age_s)
        self.port = port
        self.clock = clock
        self.parser = bota_serial.FrameParser()
        self.setup_commands = list(setup_commands)
        self._sequence = -1
        self._arrival = float("-inf")

    def _on_configure(self) -> None:
        try:
            for command in self.setup_commands:
                self.port.write(command + b"\n")
        except OSError as exc:
            raise BusError(self.role, f"cannot configure the sensor: {exc}") from None

    def _read(self, sample: WrenchSample) -> None:
        try:
            waiting = self.port.in_waiting
            data = self.port.read(waiting) if waiting else b""
        except OSError as exc:                 # EIO: unplugged; the port vanished
            raise BusError(self.role, f"serial port failed: {exc}") from None
        if data and self.parser.feed(data):
            self._sequence += 1
            self._arrival = self.clock.now()
            if self.parser.status & bota_serial.STATUS_INVALID:
                raise CorruptData(self.role, f"sensor reports invalid measurements "
                                             f"(status 0x{self.parser.status:04x})")
        w = self.parser.wrench
        sample.force_n[0], sample.force_n[1], sample.force_n[2] = w[0], w[1], w[2]
        sample.torque_nm[0], sample.torque_nm[1], sample.torque_nm[2] = w[3], w[4], w[5]
        sample.status = self.parser.status
        sample.timestamp_s = self._arrival
        sample.sequence = self._sequence

    def _on_shutdown(self) -> None:
        try:
            self.port.close()
        except OSError:
            pass
