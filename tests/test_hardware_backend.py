"""Backend ``can`` (the hardware): built on python-can's virtual bus and a pty here; it
configures the node's watchdog and the sensor, and names bad options and missing devices."""

from __future__ import annotations

import os

import can
import pytest
import serial

from control import paper_robot
from drivers import io_node_protocol as p
from hal.errors import BusError, ConfigurationError
from hal.hardware import create
from hal.registry import create_io


def test_configure_sends_node_config_and_sensor_setup():
    bus = can.Bus(interface="virtual", channel="hw-test-1")
    node = can.Bus(interface="virtual", channel="hw-test-1")
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)
    try:
        io = create(paper_robot(), {"node_watchdog_ms": 25, "safe_current_a": 0.3}, bus=bus,
                    port=port)
        assert io.backend == "can" and io.encoders.counter_modulus == 1 << 24
        io.configure()
        msgs = []
        while (m := node.recv(timeout=0.1)) is not None:
            msgs.append(m)
        config = [m for m in msgs if m.arbitration_id == p.NODE_CONFIG_ID]
        assert config and p.unpack_config(config[0].data) == (25, pytest.approx(0.3), 0, True)
        setpoints = [m for m in msgs if m.arbitration_id == p.BRAKE_SETPOINT_ID]
        assert setpoints and p.unpack_setpoint(setpoints[-1].data)[:2] == (pytest.approx(0.3),) * 2
        written = os.read(master, 4096)
        assert written.startswith(b"C\n") and b"R\n" in written
    finally:
        port.close()
        os.close(master)
        os.close(slave)
        bus.shutdown()
        node.shutdown()


def test_missing_devices_and_bad_options():
    with pytest.raises(BusError, match="cannot open"):
        create_io("can", paper_robot(), {"can_interface": "virtual", "can_channel": "hw-test-2",
                                          "serial_port": "/dev/does-not-exist"})
    with pytest.raises(ConfigurationError) as info:
        create_io("can", paper_robot(), {"serial_baud": 12345})
    assert info.value.field == "hardware.serial_baud"
    with pytest.raises(ConfigurationError) as info:
        create_io("can", paper_robot(), {"can_chanel": "can0"})
    assert info.value.field == "hardware.can_chanel"
