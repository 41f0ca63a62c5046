"""The F/T sensor on a serial line (``drivers/bota_serial.py``) as a HAL device.

Each read takes whatever bytes are waiting (never blocks), feeds the frame parser and
publishes the newest good frame, as old as the sensor's own µs stamp says (mapped onto the
host clock by the least delay seen, :mod:`drivers.source_time`); the status bits of every
frame of the read count, not only the newest's. An unplugged device
(EIO, the port gone) is a ``BusError``; a frame whose status says invalid measurements is
``CorruptData``; CRC failures and resynchronisations are counted by the parser and cost
only frames (the sample then ages, and the age limit catches a line that stays bad).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from control.config import Table
from drivers import bota_serial
from drivers.source_time import LeastDelayClock

from .errors import BusError, CorruptData, DeviceFault, DeviceTimeout
from .interfaces import Clock, ForceTorqueSensor, WrenchSample

# serial F/T protocols by the name in ``[hardware] ft_protocol``: one module each (the
# interface is in drivers/bota_serial.py's docstring)
FT_PROTOCOLS = {bota_serial.NAME: bota_serial}


class SerialForceTorqueSensor(ForceTorqueSensor):
    def __init__(self, port: Any, clock: Clock, max_age_s: float,
                 setup_commands: Sequence[bytes] = (), protocol: Any = bota_serial,
                 max_force_n: float = 1000.0, max_torque_nm: float = 100.0) -> None:
        super().__init__(max_age_s, max_force_n, max_torque_nm)
        self.port = port
        self.clock = clock
        self.protocol = protocol
        self.parser = protocol.FrameParser()
        self.setup_commands = list(setup_commands)
        self._sequence = -1
        self._time = LeastDelayClock()          # the sensor's µs clock → host time
        self._source_s = 0.0                    # the sensor's clock, unwrapped (s)
        self._last_stamp_us = -1

    def diagnostics(self) -> dict[str, object]:
        p = self.parser
        return {"frames": p.frames, "crc_errors": p.crc_errors, "skipped_bytes": p.skipped}

    def _on_configure(self) -> None:
        """Read the sensor's identity (where its protocol has one: the Bota boot text after
        a software reset), then send each setup command and wait, through the injected
        clock, for the sensor's answer to it: a sensor that is not there, or refuses a
        setting, stops the start."""
        proto = self.protocol
        try:
            reset = getattr(proto, "RESET_COMMAND", None)
            if reset is not None:
                # (what came before — frames, an earlier boot text — must not pass for the
                # answer; bota_driver's sendCommand clears the input the same way)
                self.port.reset_input_buffer()
                self.port.write(reset)
                self.identity = self._wait_for(proto.parse_identity, proto.IDENTITY_TIMEOUT_S,
                                               f"identity (name, S/N, FW version) after "
                                               f"{reset.decode()!r}")
            for command in self.setup_commands:
                self._command(command)
        except OSError as exc:
            raise BusError(self.role, f"cannot configure the sensor: {exc}") from None

    def _wait_for(self, parse: Any, timeout_s: float, what: str) -> Any:
        """What ``parse(bytes received so far)`` finds, waiting through the clock; a
        ``DeviceTimeout`` naming ``what`` if nothing within ``timeout_s``."""
        received = bytearray()
        found: list[Any] = []

        def answered() -> bool:
            waiting = self.port.in_waiting
            if waiting:
                received.extend(self.port.read(waiting))
                result = parse(bytes(received))
                if result is not None:
                    found.append(result)
            return bool(found)
        if not self.clock.wait_until(answered, timeout_s):
            raise DeviceTimeout(self.role, f"no {what} within {timeout_s:.1f} s: "
                                           "is the sensor connected and powered?")
        return found[0]

    def _command(self, command: bytes) -> None:
        proto = self.protocol
        # bare, as the vendor's clients send it: no terminator
        self.port.write(command)
        letter = proto.ack_letter(command)
        status, code = self._wait_for(lambda data: proto.find_ack(data, letter),
                                      proto.ACK_TIMEOUT_S, f"answer to {command.decode()!r}")
        if status != 0:
            raise DeviceFault(self.role, f"the sensor refused {command.decode()!r} "
                                         f"(status {status}, code {code})")

    def _read(self, sample: WrenchSample) -> None:
        try:
            waiting = self.port.in_waiting
            data = self.port.read(waiting) if waiting else b""
        except OSError as exc:                 # EIO: unplugged; the port vanished
            raise BusError(self.role, f"serial port failed: {exc}") from None
        parser = self.parser
        if data and parser.feed(data):
            self._sequence += 1
            # as old as the sensor's own µs stamp says (the least delay seen from it to our
            # reading), not as our reading: a late read does not make a frame fresh
            stamp = parser.timestamp_us
            step = (stamp - self._last_stamp_us) & 0xFFFFFFFF if self._last_stamp_us >= 0 else 0
            if step < 0x80000000:                   # forward (a stamp going back stays put)
                self._source_s += step * 1e-6
                self._last_stamp_us = stamp
                self._time.observe(self._source_s, self.clock.now())
            # every frame's status bits, not only the newest frame's of this read
            problem = self.protocol.status_problem(parser.status_seen)
            parser.status_seen = 0
            if problem is not None:
                raise CorruptData(self.role, problem)
        w = self.parser.wrench
        f, t = sample.raw_force_n, sample.raw_torque_nm
        f[0], f[1], f[2] = w[0], w[1], w[2]
        t[0], t[1], t[2] = w[3], w[4], w[5]
        sample.status = self.parser.status
        sample.timestamp_s = self._time.host_time(self._source_s)
        sample.sequence = self._sequence
        sample.source_stamp = self.parser.timestamp_us      # the sensor's own µs clock

    def _on_shutdown(self) -> None:
        try:
            self.port.close()
        except OSError:
            pass


@dataclass(frozen=True)
class DeviceOptions:
    """The ``[hardware]`` options every hardware backend shares."""

    serial_port: str
    serial_baud: int
    ft_protocol: str
    ft_sinc: int
    wheel_counts_per_rev: int
    pivot_counts_per_rev: int
    encoder_max_age_s: float
    ft_max_age_s: float
    ft_max_force_n: float           # the sensor model's rated range (a bound on any push)
    ft_max_torque_nm: float
    max_current_a: float
    safe_current_a: float


def _sinc_and_age(t: Table, protocol: str) -> tuple[int, float]:
    """``ft_sinc`` and ``ft_max_age_s``, the age checked against the rate the filter gives:
    an age limit under two sample periods would call every other frame stale."""
    sinc = t.integer("ft_sinc", bota_serial.LOOP_SINC, low=32, high=4096)
    period = FT_PROTOCOLS[protocol].sample_period_s(sinc)
    age = t.number("ft_max_age_s", 0.02, positive=True, high=0.1)
    if age < 2.0 * period:
        raise t.error("ft_max_age_s", age, f"must be ≥ 2 sample periods of ft_sinc = {sinc} "
                                           f"({2.0 * period * 1e3:.1f} ms)")
    return sinc, age


def read_device_options(t: Table, rated_current_a: float) -> DeviceOptions:
    """Read the shared options from a :class:`control.config.Table` (errors name the
    field)."""
    serial_port = t.string("serial_port", "/dev/ttyUSB0")
    protocol = t.string("ft_protocol", bota_serial.NAME, choices=sorted(FT_PROTOCOLS))
    baud = t.integer("serial_baud", 460_800)
    if baud not in FT_PROTOCOLS[protocol].BAUD_CODES:
        raise t.error("serial_baud", baud,
                      f"must be one of {sorted(FT_PROTOCOLS[protocol].BAUD_CODES)}")
    max_current = t.number("max_current_a", rated_current_a, positive=True)
    sinc, ft_age = _sinc_and_age(t, protocol)
    return DeviceOptions(
        serial_port=serial_port, serial_baud=baud, ft_protocol=protocol,
        ft_sinc=sinc,
        wheel_counts_per_rev=t.integer("wheel_counts_per_rev", 10000, low=4),
        pivot_counts_per_rev=t.integer("pivot_counts_per_rev", 10000, low=4),
        encoder_max_age_s=t.number("encoder_max_age_s", 0.02, positive=True, high=0.1),
        ft_max_age_s=ft_age,
        # at most 1000 N and 100 N·m (issue #23: 1e308 switched the over-range check off):
        # no push a person gives a handle comes near, and the sensor's datasheet range,
        # which is lower, is what belongs here
        ft_max_force_n=t.number("ft_max_force_n", 1000.0, positive=True, high=1000.0),
        ft_max_torque_nm=t.number("ft_max_torque_nm", 100.0, positive=True, high=100.0),
        max_current_a=max_current,
        # the hold must hold the robot: at least half the amplifiers' top current
        safe_current_a=t.number("safe_current_a", max_current, low=0.5 * max_current,
                                high=max_current),
    )


def low_latency(port: Any) -> bool:
    """Ask the driver for low latency (an FTDI adapter otherwise holds bytes up to its 16 ms
    latency timer); True if it took. Drivers without the setting (a pty) keep theirs."""
    try:
        port.set_low_latency_mode(True)
    except (AttributeError, OSError, ValueError):
        return False
    return True


def exclusive_tty(port: Any) -> bool:
    """TIOCEXCL on the open tty: the kernel refuses every further open of it (EBUSY) but
    root's. pyserial's ``exclusive=True`` is an advisory ``flock``, which ``echo C >
    /dev/ttyUSB0`` ignores. True if it took."""
    import fcntl
    import termios
    try:
        fcntl.ioctl(port.fileno(), termios.TIOCEXCL)
    except (AttributeError, OSError, ValueError):
        return False
    return True


def serial_ft_sensor(o: DeviceOptions, clock: Clock, port: Any = None
                     ) -> SerialForceTorqueSensor:
    """The F/T sensor on ``o.serial_port`` (or an already open ``port``); a port that cannot
    be opened is a ``BusError`` naming it."""
    if port is None:
        import serial
        try:
            # exclusive: no other process may talk to the sensor (one `C` stops its stream)
            port = serial.Serial(o.serial_port, baudrate=o.serial_baud, timeout=0,
                                 exclusive=True)
        except (serial.SerialException, OSError) as exc:
            raise BusError("hardware", f"cannot open {o.serial_port} (exclusively): "
                                       f"{exc}") from None
        low_latency(port)
        exclusive_tty(port)
    protocol = FT_PROTOCOLS[o.ft_protocol]
    return SerialForceTorqueSensor(port, clock, o.ft_max_age_s,
                                   protocol.setup_commands(sinc=o.ft_sinc, baud=o.serial_baud),
                                   protocol, o.ft_max_force_n, o.ft_max_torque_nm)
