"""Backend ``can``: the robot's hardware. Encoders and brake amplifiers on the CAN I/O node
(python-can, socketcan by default), the F/T sensor on a serial port (Bota protocol).

Options (the ``[hardware]``-style table the firmware config passes as backend options)::

    can_interface = "socketcan"   can_channel = "can0"   can_bitrate = 1000000
    serial_port = "/dev/ttyUSB0"  serial_baud = 460800   ft_sinc = 51   ft_protocol = "bota"
    wheel_counts_per_rev = 10000  pivot_counts_per_rev = 10000
    encoder_max_age_s = 0.02      ft_max_age_s = 0.02
    max_current_a = 0.5           safe_current_a = 0.5   node_watchdog_ms = 20

``configure`` sends NODE_CONFIG (watchdog timeout and safe current: the node then holds the
brakes by itself if the host stops) and refuses to go on unless NODE_CONFIG_ACK echoes both
within 100 ms; then the sensor's setup commands.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from control import RobotParameters
from control.config import ConfigError, Table

from .clock import MonotonicClock
from .errors import BusError
from .interfaces import AmplifierLimits, RobotIO
from .serial_devices import DeviceOptions, read_device_options, serial_ft_sensor

#: the IMU's frames come every 4 ms (IMU_MOTION at 250 Hz): five lost in a row is stale
IMU_MAX_AGE_S = 0.02


@dataclass(frozen=True)
class CanOptions:
    """The ``can`` backend's ``[hardware]`` options."""

    can_interface: str
    can_channel: str
    can_bitrate: int
    node_watchdog_ms: int
    devices: DeviceOptions


def parse_options(params: RobotParameters, options: Mapping[str, Any]) -> CanOptions:
    """The ``can`` backend's validator (:mod:`hal.registry`): the whole ``[hardware]`` table
    checked, nothing opened; errors are :class:`ConfigError` naming ``hardware.<key>``."""
    if params.caster_count != 2:
        raise ConfigError("robot.caster_pivots_m", params.caster_count,
                          "the I/O node protocol carries 2 casters", source="hardware")
    t = Table(options, "hardware", source="hardware")
    interface = t.string("can_interface", "socketcan")
    channel = t.string("can_channel", "can0")
    bitrate = t.integer("can_bitrate", 1_000_000, low=10_000, high=1_000_000)
    devices = read_device_options(t, params.brake_rated_current_a)
    watchdog_ms = t.integer("node_watchdog_ms", 20, low=1, high=1000)
    t.done()
    return CanOptions(interface, channel, bitrate, watchdog_ms, devices)


def create(params: RobotParameters, options: Mapping[str, Any], bus: Any = None,
           port: Any = None) -> RobotIO:
    """The ``can`` backend's factory (:data:`hal.registry.BACKENDS`). ``bus``/``port`` may
    be passed in (tests: python-can's virtual bus and a pty)."""
    # imported here: validating a [hardware] table needs no CAN support on the machine
    from drivers.io_node_can import IoNodeClient

    from .can_devices import (
        CanBrakeAmplifiers,
        CanEncoderBank,
        CanGripSwitch,
        CanImu,
        CanResetButton,
        IoNodeTransport,
    )
    c = parse_options(params, options)
    o = c.devices
    closers = []
    if bus is None:
        import can
        try:
            bus = can.Bus(interface=c.can_interface, channel=c.can_channel, bitrate=c.can_bitrate)
        except (can.CanError, OSError, ValueError) as exc:
            raise BusError("hardware", f"cannot open CAN {c.can_interface}:{c.can_channel}: "
                                       f"{exc}") from None
        closers.append(bus.shutdown)
    clock = MonotonicClock()
    ft_sensor = serial_ft_sensor(o, clock, port)
    client = IoNodeClient(bus)
    return RobotIO(
        backend="can", clock=clock,
        encoders=CanEncoderBank(client, clock, o.wheel_counts_per_rev, o.pivot_counts_per_rev,
                                o.encoder_max_age_s),
        ft_sensor=ft_sensor,
        brakes=CanBrakeAmplifiers(client, AmplifierLimits(o.max_current_a, o.safe_current_a),
                                  node_config=(c.node_watchdog_ms, clock),
                                  status_max_age_s=o.encoder_max_age_s),
        grip=CanGripSwitch(client, o.encoder_max_age_s) if params.grip_switch else None,
        reset_button=(CanResetButton(client, o.encoder_max_age_s) if params.reset_button
                      else None),
        imu=CanImu(client, IMU_MAX_AGE_S) if params.imu else None,
        closers=closers, transports=[IoNodeTransport(client, clock)])
