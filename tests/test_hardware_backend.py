"""Backend ``can`` (the hardware): built on python-can's virtual bus and a pty here; it
configures the node's watchdog and the sensor, and names bad options and missing devices."""

from __future__ import annotations

import os
import threading
import time

import can
import pytest
import serial

from control import paper_robot
from control.config import ConfigError
from drivers import io_node_protocol as p
from hal.errors import BusError, HalError
from hal.hardware import create
from hal.registry import create_io
from wire_devices import SensorResponder


class NodeResponder(threading.Thread):
    """The node's side of the configuration handshake, on its own thread as a real node
    would answer in its own time: records every frame, answers NODE_CONFIG with its ACK."""

    def __init__(self, bus, answer=True):
        super().__init__(daemon=True)
        self.bus, self.answer, self.frames = bus, answer, []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            m = self.bus.recv(timeout=0.01)
            if m is None:
                continue
            self.frames.append(m)
            if m.arbitration_id == p.NODE_CONFIG_ID and self.answer:
                wd, safe, _, ok = p.unpack_config(m.data)
                ack = bytearray(8)
                p.pack_config_ack(ack, wd, safe, 0 if ok else 1)
                self.bus.send(can.Message(arbitration_id=p.NODE_CONFIG_ACK_ID,
                                          is_extended_id=False, data=ack))


@pytest.mark.parametrize("node_answers, sensor, needle", [
    (True, dict(), None),
    (False, dict(), "brakes: no NODE_CONFIG_ACK .* within 100 ms"),
    (True, dict(answer=False), "ft_sensor: no identity .* after 'I' within 2.0 s"),
    (True, dict(refuse="f"), "ft_sensor: the sensor refused 'f,51,0,0,1' \\(status 1"),
])
def test_configure_sends_node_config_and_sensor_setup(node_answers, sensor, needle):
    channel = f"hw-test-1-{node_answers}-{sorted(sensor.items())}"
    bus = can.Bus(interface="virtual", channel=channel)
    node = NodeResponder(can.Bus(interface="virtual", channel=channel), node_answers)
    node.start()
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)
    responder = SensorResponder(master, **sensor)
    responder.start()
    try:
        io = create(paper_robot(), {"node_watchdog_ms": 25, "safe_current_a": 0.3}, bus=bus,
                    port=port)
        assert io.backend == "can" and io.encoders.counter_modulus == 1 << 16
        if needle:         # a device that does not answer or refuses: the robot does not start
            t0 = time.monotonic()
            with pytest.raises(HalError, match=needle):
                io.configure()
            assert time.monotonic() - t0 < 3.0
            return
        io.configure()
        time.sleep(0.05)
        msgs = list(node.frames)
        config = [m for m in msgs if m.arbitration_id == p.NODE_CONFIG_ID]
        # (and the node's counters reset: the HAL watches its sequence gaps from then on)
        assert config and p.unpack_config(config[0].data) == (25, pytest.approx(0.3), 1, True)
        setpoints = [m for m in msgs if m.arbitration_id == p.BRAKE_SETPOINT_ID]
        assert setpoints and p.unpack_setpoint(setpoints[-1].data)[:2] == (pytest.approx(0.3),) * 2
        # the identity first (a software reset), then the setup, each bare, each once
        assert responder.lines[:2] == [b"I", b"C"] and responder.lines[-1] == b"R"
        assert len(responder.lines) == 5               # each sent once, after the last's answer
        assert io.ft_sensor.identity == ("BFT-SENS-SER-M8", "1234", "1.1.0")
    finally:
        responder.stop.set()
        responder.join()
        node.stop.set()
        node.join()
        port.close()
        os.close(master)
        os.close(slave)
        bus.shutdown()
        node.bus.shutdown()


def test_missing_devices_and_bad_options():
    with pytest.raises(BusError, match="cannot open /dev/does-not-exist"):
        create_io("can", paper_robot(), {"can_interface": "virtual", "can_channel": "hw-test-2",
                                          "serial_port": "/dev/does-not-exist"})
    # no CAN interface at all (this machine has no can0, and no socketcan module)
    with pytest.raises(BusError, match="cannot open CAN socketcan:can-missing"):
        create_io("can", paper_robot(), {"can_channel": "can-missing"})
    with pytest.raises(ConfigError) as info:
        create_io("can", paper_robot(), {"ft_protocol": "robotiq"})
    assert info.value.field == "hardware.ft_protocol"
    with pytest.raises(ConfigError) as info:
        create_io("can", paper_robot(), {"serial_baud": 12345})
    assert info.value.field == "hardware.serial_baud"
    with pytest.raises(ConfigError) as info:
        create_io("can", paper_robot(), {"can_chanel": "can0"})
    assert info.value.field == "hardware.can_chanel"
