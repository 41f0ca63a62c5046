"""Backend ``can`` (the hardware): built on python-can's virtual bus and a pty here; it
configures the node's watchdog and the sensor, and names bad options and missing devices.
The handshake runs on a clock the test steps (the devices answer on its steps); with the
devices on threads of their own, on the wall clock, it is a ``realtime`` test."""

from __future__ import annotations

import os
import threading
import time

import can
import pytest
import serial

import hal.hardware
from control import paper_robot
from control.config import ConfigError
from drivers import bota_serial as b
from drivers import io_node_protocol as p
from hal.errors import BusError, HalError
from hal.hardware import create
from hal.interfaces import Clock
from hal.registry import create_io
from waiting import wait_for
from wire_devices import SensorResponder


class NodeResponder(threading.Thread):
    """The node's side of the configuration handshake: records every frame, answers
    NODE_CONFIG with its ACK. On its own thread (``start``) it answers in its own time as
    a real node would; without, :meth:`serve` answers what has come when a test's clock
    steps."""

    def __init__(self, bus, answer=True):
        super().__init__(daemon=True)
        self.bus, self.answer, self.frames = bus, answer, []
        self.stop = threading.Event()

    def run(self):
        while not self.stop.is_set():
            m = self.bus.recv(timeout=0.01)
            if m is not None:
                self._take(m)

    def serve(self) -> None:
        """Take every frame on the bus now (the virtual bus delivers at once)."""
        while (m := self.bus.recv(timeout=0.0)) is not None:
            self._take(m)

    def _take(self, m) -> None:
        self.frames.append(m)
        if m.arbitration_id == p.NODE_CONFIG_ID and self.answer:
            wd, safe, _, ok = p.unpack_config(m.data)
            ack = bytearray(8)
            p.pack_config_ack(ack, wd, safe, 0 if ok else 1)
            self.bus.send(can.Message(arbitration_id=p.NODE_CONFIG_ACK_ID,
                                      is_extended_id=False, data=ack))


class SteppedSensor(SensorResponder):
    """The same sensor (its answers, its identity, its record of commands), answering on
    the steps of a test's clock instead of on its own thread; counts the bytes it took and
    sent, so the clock can tell what is still in the pty."""

    def __init__(self, fd, **kwargs):
        super().__init__(fd, **kwargs)
        os.set_blocking(fd, False)
        self.pending = b""
        self.taken = self.sent = 0

    def serve(self) -> None:
        """Read what has come through the pty; answer each complete command."""
        while True:
            try:
                chunk = os.read(self.fd, 4096)
            except BlockingIOError:
                break
            if not chunk:
                break
            self.taken += len(chunk)
            self.pending += chunk
        while self.pending:
            found = b.complete_command(self.pending)
            if found is None:
                break
            line, self.pending = found
            if not line:
                continue
            self.lines.append(line)
            if self.answer:
                letter = chr(line[0])
                reply = (b.identity_text(*self.identity) if letter == "I"
                         else b.ack_line(letter, 1 if letter == self.refuse else 0))
                os.write(self.fd, reply)
                self.sent += len(reply)


class CountedPort:
    """The host's end of the pty (a pyserial port), counting the bytes written and taken
    (input flushed away counts as taken: the host chose not to read it)."""

    def __init__(self, port) -> None:
        self.port = port
        self.written = self.taken = 0

    @property
    def in_waiting(self) -> int:
        return self.port.in_waiting

    def read(self, size: int) -> bytes:
        data = self.port.read(size)
        self.taken += len(data)
        return data

    def write(self, data: bytes) -> int | None:
        self.written += len(data)
        return self.port.write(data)

    def reset_input_buffer(self) -> None:
        self.taken += self.port.in_waiting
        self.port.reset_input_buffer()

    def close(self) -> None:
        self.port.close()


class WireClock(Clock):
    """The backend's clock for the handshake, stepped by the test: time moves on only once
    the devices have taken all that was sent to them and their answers have reached the
    host (the virtual CAN bus delivers at once; the kernel moves a pty's bytes in its own
    time, which is waited for). A device answers within one step or never, however busy
    the machine is, and a timeout is counted in this clock's seconds."""

    def __init__(self, node: NodeResponder, sensor: SteppedSensor, port: CountedPort) -> None:
        self.node, self.sensor, self.port = node, sensor, port
        self.now_s = 0.0

    def now(self) -> float:
        return self.now_s

    # a handshake that never gave up would step this clock for ever: fail instead
    LIMIT_S = 60.0

    def sleep_until(self, deadline_s: float) -> None:
        assert deadline_s <= self.LIMIT_S, "configure waited a minute of clock time"
        wait_for(self._settled, what="the pty to deliver what was sent")
        self.now_s = max(self.now_s, deadline_s)

    def _settled(self) -> bool:
        self.node.serve()
        self.sensor.serve()
        return (self.sensor.taken == self.port.written
                and self.port.taken + self.port.in_waiting == self.sensor.sent)


HANDSHAKES = [
    # node answers, sensor, the error's text, how long configure waits before it (s)
    (True, dict(), None, 0.0),
    (False, dict(), "brakes: no NODE_CONFIG_ACK .* within 100 ms", 0.1),
    (True, dict(answer=False), "ft_sensor: no identity .* after 'I' within 2.0 s", 2.0),
    (True, dict(refuse="f"), "ft_sensor: the sensor refused 'f,51,0,0,1' \\(status 1", 0.0),
]


def _check_configured(io, frames, responder) -> None:
    config = [m for m in frames if m.arbitration_id == p.NODE_CONFIG_ID]
    # (and the node's counters reset: the HAL watches its sequence gaps from then on)
    assert config and p.unpack_config(config[0].data) == (25, pytest.approx(0.3), 1, True)
    setpoints = [m for m in frames if m.arbitration_id == p.BRAKE_SETPOINT_ID]
    assert setpoints and p.unpack_setpoint(setpoints[-1].data)[:2] == (pytest.approx(0.3),) * 2
    # the identity first (a software reset), then the setup, each bare, each once
    assert responder.lines[:2] == [b"I", b"C"] and responder.lines[-1] == b"R"
    assert len(responder.lines) == 5               # each sent once, after the last's answer
    assert io.ft_sensor.identity == ("BFT-SENS-SER-M8", "1234", "1.1.0")


@pytest.mark.parametrize("node_answers, sensor, needle, waits_s", HANDSHAKES)
def test_configure_sends_node_config_and_sensor_setup(node_answers, sensor, needle, waits_s,
                                                      monkeypatch):
    """On a clock the test steps (each device answers within a step, or never): NODE_CONFIG
    and its ACK, the sensor's identity and setup; a device that does not answer stops the
    start after its own timeout and no later, one that refuses at once."""
    channel = f"hw-test-1-stepped-{node_answers}-{sorted(sensor.items())}"
    bus = can.Bus(interface="virtual", channel=channel)
    node = NodeResponder(can.Bus(interface="virtual", channel=channel), node_answers)
    master, slave = os.openpty()
    port = CountedPort(serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0))
    responder = SteppedSensor(master, **sensor)
    clock = WireClock(node, responder, port)
    monkeypatch.setattr(hal.hardware, "MonotonicClock", lambda: clock)
    try:
        io = create(paper_robot(), {"node_watchdog_ms": 25, "safe_current_a": 0.3}, bus=bus,
                    port=port)
        assert io.backend == "can" and io.encoders.counter_modulus == 1 << 16
        assert io.clock is clock
        if needle:         # a device that does not answer or refuses: the robot does not start
            with pytest.raises(HalError, match=needle):
                io.configure()
            # its timeout, and not more than the other device's few steps on top
            assert waits_s <= clock.now_s <= waits_s + 0.01
            return
        io.configure()
        assert clock.now_s <= 0.01                  # each answer within a step
        node.serve()                                # what configure sent after its last step
        _check_configured(io, node.frames, responder)
    finally:
        port.close()
        os.close(master)
        os.close(slave)
        bus.shutdown()
        node.bus.shutdown()


@pytest.mark.realtime
@pytest.mark.parametrize("node_answers, sensor, needle, waits_s", HANDSHAKES)
def test_configure_with_devices_answering_on_their_own_threads(node_answers, sensor, needle,
                                                               waits_s):
    """The same on the real clock, the node and the sensor each answering on a thread of
    its own as real devices would: the node's ACK must come within 100 ms of wall time, and
    a device that does not answer stops the start within 3 s of wall time."""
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
        # the safe setpoint configure sends last, once the node's thread has taken it
        wait_for(lambda: any(m.arbitration_id == p.BRAKE_SETPOINT_ID for m in node.frames),
                 what="the node taking a BRAKE_SETPOINT")
        _check_configured(io, list(node.frames), responder)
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
