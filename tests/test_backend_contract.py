"""One contract, every backend (as python-can runs one suite over its interfaces): ``sim``,
``can-sim`` (the CAN and serial drivers against simulated devices) and ``sysfs`` on a fake
sysfs tree with an F/T sensor on a pty (in test time; on the wall clock in make
test-realtime).

What every backend must do: the lifecycle with its physical meaning (configured = the
brakes hold the safe current), ``read`` refused before activation, one ``read`` handing out
SI with the calibration applied, setpoints clamped and non-finite ones refused with the
hold, and the firmware running on it from BOOT to STOPPED without a fault."""

from __future__ import annotations

import itertools
import math
import os
import select

import pytest
import serial

from control import paper_robot
from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware, State
from hal.errors import CorruptData, LifecycleError
from hal.interfaces import LifecycleState, RobotIO
from hal.registry import create_io
from test_sysfs_backend import _tree
from wire_devices import FrameStepClock, SensorResponder

# sysfs: the real drivers on a fake tree and a pty sensor, in time the test drives (the
# sensor sends each cycle's frame when slept to: FrameStepClock); sysfs-wall: the same on the
# host's clock with the sensor streaming at 1 kHz on its own thread (make test-realtime: on
# a loaded machine its thread may come late, and the firmware rightly faults a stale sample)
BACKENDS = ("sim", "can-sim", "sysfs", pytest.param("sysfs-wall", marks=pytest.mark.realtime))


class Rig:
    """A backend with what it needs to produce fresh samples: ``advance()`` lets about a
    millisecond of the device's time pass (simulated time, test time or real time)."""

    def __init__(self, name: str, tmp_path) -> None:
        self.name = name
        self.closers = []
        params = paper_robot()
        if name.startswith("sysfs"):
            root = _tree(tmp_path)
            master, slave = os.openpty()
            port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)
            self.port = port
            wall = name == "sysfs-wall"
            sensor = SensorResponder(master, stream_hz=1000.0 if wall else 0.0,
                                     wrench=(3.0, -1.0, 0.5, 0, 0, 0.2))
            sensor.start()
            from hal.sysfs_devices import create
            self.io: RobotIO = create(params, {
                "sysfs_root_counter": str(root / "counter"), "sysfs_root_pwm": str(root / "pwm"),
                "sysfs_root_gpio": str(root / "gpio"), "grip_gpios": [20, 21],
                "reset_gpio": 22, "imu_iio_device": str(root / "iio" / "iio:device0"),
                "max_current_a": 0.5, "safe_current_a": 0.4}, port=port,
                clock=None if wall else FrameStepClock(sensor, port))

            def stop():
                sensor.stop.set()
                sensor.join()
                os.close(master)
                os.close(slave)
            self.closers.append(stop)
            self.options = {"sysfs_root_counter": str(root / "counter"),
                            "sysfs_root_pwm": str(root / "pwm"),
                            "sysfs_root_gpio": str(root / "gpio"), "grip_gpios": [20, 21],
                            "reset_gpio": 22,
                            "imu_iio_device": str(root / "iio" / "iio:device0")}
            self.iio = root / "iio" / "iio:device0"
            # the part's noise in the yaw rate's low bits, read by read (a file in a fake
            # tree repeats itself, which the IMU's frozen check rightly refuses)
            gyro = self.io.imu.channels[0]
            real, count = gyro.read, itertools.count()
            gyro.read = lambda: real() + 1e-4 * (next(count) % 3)
        else:
            self.io = create_io(name, params, {"realtime": False,
                                               "amplifiers": {"safe_current_a": 0.4}})

    def advance(self) -> None:
        clock = self.io.clock
        if self.name == "sysfs-wall":
            # real time: wait (select, no sleep) for the sensor's next frame on the line
            select.select([self.port.fileno()], [], [], 60.0)
        else:
            clock.sleep_until(clock.now() + 0.001)

    def close(self) -> None:
        self.io.shutdown()
        for c in self.closers:
            c()


@pytest.fixture(params=BACKENDS)
def rig(request, tmp_path):
    r = Rig(request.param, tmp_path)
    yield r
    r.close()


def test_lifecycle_has_its_physical_meaning(rig):
    io = rig.io
    for d in io.devices:
        assert d.state is LifecycleState.UNCONFIGURED
    with pytest.raises(LifecycleError):
        io.read(io.clock.now())
    io.configure()
    for d in io.devices:
        assert d.state is LifecycleState.INACTIVE
    # configured: the brakes hold the safe current before anything is controlled
    assert io.brakes.setpoint_a == [0.4, 0.4]
    with pytest.raises(LifecycleError):
        io.read(io.clock.now())
    io.activate()
    assert all(d.state is LifecycleState.ACTIVE for d in io.devices)
    io.deactivate()
    assert all(d.state is LifecycleState.INACTIVE for d in io.devices)
    assert io.brakes.setpoint_a == [0.4, 0.4]


def test_one_read_hands_out_si_with_the_calibration_applied(rig):
    io = rig.io
    io.configure()
    io.activate()
    rig.advance()
    state = io.read(io.clock.now())
    assert state is io.state and state.joints is io.encoders.joints
    j = state.joints
    assert j.new and j.wheel_angle_rad == [0.0, 0.0]          # activation is the reference
    assert all(-math.pi <= a <= math.pi for a in j.pivot_angle_rad)
    assert all(math.isfinite(v) for v in state.wrench.force_n + state.wrench.torque_nm)
    before_pivot = list(j.pivot_angle_rad)
    raw_force = list(state.wrench.raw_force_n)
    sequence = j.sequence
    # the calibration, applied once in the shared read
    io.encoders.set_calibration(pivot_zero_counts=[100, -200])
    io.encoders.deactivate()
    io.encoders.activate()
    io.ft_sensor.set_calibration(bias=(1.0, 2.0, 0.0, 0.0, 0.0, 0.1), mount_yaw_rad=0.0)
    rig.advance()
    state = io.read(io.clock.now())
    k = io.encoders.pivot_rad_per_count
    moved = [math.remainder(a - b, 2 * math.pi)
             for a, b in zip(state.joints.pivot_angle_rad, before_pivot, strict=True)]
    # (the simulated casters may swing a little in a millisecond; sysfs counters stand still)
    assert moved[0] == pytest.approx(-100 * k, abs=2e-3)
    assert moved[1] == pytest.approx(200 * k, abs=2e-3)
    w = state.wrench
    assert w.force_n[0] == pytest.approx(w.raw_force_n[0] - 1.0)
    assert w.force_n[1] == pytest.approx(w.raw_force_n[1] - 2.0)
    assert w.torque_nm[2] == pytest.approx(w.raw_torque_nm[2] - 0.1)
    assert len(raw_force) == 3
    assert state.joints.sequence >= sequence                # never backwards


def test_setpoints_are_clamped_and_non_finite_ones_hold(rig):
    io = rig.io
    io.configure()
    io.activate()
    top = io.brakes.limits.max_current_a
    io.write([-1.0, 99.0])
    assert io.brakes.setpoint_a == [0.0, top]
    with pytest.raises(CorruptData):
        io.write([math.nan, 0.1])
    assert io.brakes.setpoint_a == [0.4, 0.4]


def test_the_firmware_runs_on_it(rig, tmp_path):
    backend = "sysfs" if rig.name.startswith("sysfs") else rig.name
    # (the restart interlock's file in the test's folder: a drives-hardware backend's
    # default is the machine's /var/lib/casterbrake, where one failed run would leave a
    # FAULT for every later run to start in)
    document = {"firmware": {"scenario": "path", "state_file": str(tmp_path / "state.json"),
                             "lock_file": str(tmp_path / "lock")},
                "scenario": {"backend": backend},
                "sim": {"realtime": False}, "telemetry": {"enabled": False},
                "calibration": {"required": False}}
    if rig.name.startswith("sysfs"):
        document["hardware"] = {**rig.options, "max_current_a": 0.5, "safe_current_a": 0.4}
    config = parse_firmware(document, "test")
    fw = Firmware(config, rig.io)
    assert fw.run(duration_s=0.2) is State.STOPPED
    assert fw.fault_reason is None, fw.fault_reason
    assert [t[2] for t in fw.transitions] == ["SELFTEST", "READY", "RUNNING", "STOPPED"]
    assert fw.command_a == [fw.safe_current_a] * 2
