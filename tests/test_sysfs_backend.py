"""Backend ``sysfs`` against a fake sysfs tree and a pty: counters read and unwrapped by
the HAL, currents written as PWM duty, missing files named."""

from __future__ import annotations

import os

import pytest
import serial

from control import paper_robot
from hal.errors import BusError, CorruptData
from hal.sysfs_devices import create
from wire_devices import FrameStepClock, SensorResponder


def _tree(root):
    for k in range(4):
        folder = root / "counter" / f"counter{k}" / "count0"
        folder.mkdir(parents=True)
        (folder / "function_available").write_text("quadrature x4\n")
        for name in ("function", "ceiling", "enable"):
            (folder / name).write_text("")
        (folder / "count").write_text(str(100 * k))
    chip = root / "pwm" / "pwmchip0"
    chip.mkdir(parents=True)
    (chip / "npwm").write_text("2")
    (chip / "export").write_text("")
    for ch in range(2):
        (chip / f"pwm{ch}").mkdir()
        for name in ("period", "duty_cycle", "enable", "polarity"):
            (chip / f"pwm{ch}" / name).write_text("")
    # the grip switch on GPIO 20 (A, closed: gripped) and 21 (B, open)
    # and the reset button on 22 (not pressed)
    for line, level in ((20, "1"), (21, "0"), (22, "0")):
        (root / "gpio" / f"gpio{line}").mkdir(parents=True)
        (root / "gpio" / f"gpio{line}" / "value").write_text(level + "\n")
    # the IMU on IIO: at rest (scales as an ICM-42688's driver gives them)
    iio = root / "iio" / "iio:device0"
    iio.mkdir(parents=True)
    for name, text in (("in_anglvel_z_raw", "3"), ("in_anglvel_scale", "0.000266316"),
                       ("in_accel_x_raw", "-12"), ("in_accel_y_raw", "7"),
                       ("in_accel_scale", "0.004788403")):
        (iio / name).write_text(text + "\n")
    return root


def _io(root, **extra):
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)
    sensor = SensorResponder(master)            # the F/T sensor answering its setup
    sensor.start()
    # in test time: the setup's answer timeouts count the sensor's answers, not the machine's
    # speed (the sensor's thread may wait for a core on a loaded machine)
    io = create(paper_robot(), {"sysfs_root_counter": str(root / "counter"),
                                "sysfs_root_pwm": str(root / "pwm"),
                                "sysfs_root_gpio": str(root / "gpio"), "grip_gpios": [20, 21],
                                "reset_gpio": 22,
                                "imu_iio_device": str(root / "iio" / "iio:device0"),
                                "max_current_a": 0.5,
                                "safe_current_a": 0.4, **extra}, port=port,
                clock=FrameStepClock(sensor, port))

    def stop_sensor():
        sensor.stop.set()
        sensor.join()
    # after the backend's own closers (they pop last-first)
    io.closers.insert(0, stop_sensor)
    return io, master, slave


def test_counts_and_duty(tmp_path):
    root = _tree(tmp_path)
    io, master, slave = _io(root)
    try:
        io.configure()
        io.activate()
        io.encoders.read(io.clock.now())
        s = io.encoders.sample                   # the raw counts the counters gave
        assert s.wheel_counts == [0, 100] and s.pivot_counts == [200, 300]
        assert io.encoders.counter_modulus == 1 << 32
        # configure held the safe current: 0.4 of 0.5 A full duty
        duty = (root / "pwm" / "pwmchip0" / "pwm0" / "duty_cycle").read_text()
        assert duty.startswith("40000")
        io.brakes.write([0.25, 0.0])
        assert (root / "pwm" / "pwmchip0" / "pwm0" / "duty_cycle").read_text().startswith("25000")
        function = root / "counter" / "counter0" / "count0" / "function"
        assert function.read_text() == "quadrature x4"
    finally:
        io.shutdown()
        os.close(master)
        os.close(slave)


def test_the_grip_switch_on_two_gpio_lines(tmp_path):
    """A closed and B open is gripped; the lines read anew each cycle (the hand lets go);
    both alike beyond the discrepancy time is a DeviceFault; a level that is not 0/1 is
    CorruptData naming the file."""
    from hal.errors import DeviceFault
    root = _tree(tmp_path)
    io, master, slave = _io(root)
    a, b = (root / "gpio" / "gpio20" / "value"), (root / "gpio" / "gpio21" / "value")
    try:
        io.configure()
        io.activate()
        grip = io.grip
        assert grip is not None and io.state.grip is grip.sample
        now = {"t": 1.0}

        class Clock:                    # the time the test says (the read stamps it)
            def now(self):
                return now["t"]
        grip.clock = Clock()
        assert grip.read(1.0).closed
        a.write_text("0\n")
        b.write_text("1\n")
        assert not grip.read(1.0).closed                       # let go
        b.write_text("0\n")                                   # both open: a wire cut
        now["t"] = 1.001
        assert not grip.read(1.001).closed                     # released at once
        now["t"] = 1.061
        with pytest.raises(DeviceFault, match="channels agree"):
            grip.read(1.061)
        b.write_text("x\n")
        with pytest.raises(CorruptData, match="gpio21/value"):
            grip.read(1.07)
    finally:
        io.shutdown()
        os.close(master)
        os.close(slave)


def test_missing_counter_is_a_bus_error_naming_the_file(tmp_path):
    root = _tree(tmp_path)
    (root / "counter" / "counter3" / "count0" / "count").unlink()
    io, master, slave = _io(root)
    try:
        with pytest.raises(BusError, match="counter3/count0/count"):
            io.configure()
    finally:
        io.shutdown()
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("damage, error, needle", [
    (lambda root: (root / "pwm" / "pwmchip0" / "npwm").write_text("garbage"),
     CorruptData, "npwm.*not a channel count: 'garbage'"),
    (lambda root: (root / "pwm" / "pwmchip0" / "pwm1" / "enable").unlink(),
     BusError, "pwm1/enable"),
    ("deny", BusError, "permission"),
])
def test_pwm_faults_are_hal_errors_naming_the_file(tmp_path, monkeypatch, damage, error, needle):
    root = _tree(tmp_path)
    if damage == "deny":                 # no udev rule giving us the PWM files
        real_open = os.open

        def denied(path, flags, *args):
            if "pwmchip0" in str(path) and flags & os.O_WRONLY:
                raise PermissionError(13, "Permission denied")
            return real_open(path, flags, *args)
        monkeypatch.setattr(os, "open", denied)
    else:
        damage(root)
    io, master, slave = _io(root)
    try:
        with pytest.raises(error, match=needle):
            io.configure()
    finally:
        monkeypatch.undo()
        io.shutdown()
        os.close(master)
        os.close(slave)


def test_the_imu_on_iio(tmp_path):
    """The IMU through Linux IIO: raw × scale in SI, a new sample each read, the values
    bit-identical for Imu.FROZEN_SAMPLES reads a DeviceFault, a missing file a BusError
    naming it."""
    from hal.errors import DeviceFault
    from hal.interfaces import Imu
    root = _tree(tmp_path)
    io, master, slave = _io(root)
    try:
        io.configure()
        io.activate()
        imu = io.imu
        assert imu is not None
        iio = root / "iio" / "iio:device0"
        s = imu.read(io.clock.now())
        assert s.gyro_z_rad_s == pytest.approx(3 * 0.000266316)
        assert s.accel_m_s2 == [pytest.approx(-12 * 0.004788403), pytest.approx(7 * 0.004788403)]
        first = s.sequence
        with pytest.raises(DeviceFault, match="bit-identical"):
            for _ in range(Imu.FROZEN_SAMPLES + 1):
                imu.read(io.clock.now())
        assert imu.sample.sequence > first
        (iio / "in_accel_y_raw").unlink()
        imu2 = type(imu)(str(iio), io.clock, 0.02)
        with pytest.raises(BusError, match="in_accel_y_raw"):
            imu2.configure()                   # (the files are opened at the setup)
        (iio / "in_accel_y_raw").write_text("7\n")
        (iio / "in_accel_offset").write_text("-2\n")   # the IIO ABI: (raw + offset) × scale
        imu3 = type(imu)(str(iio), io.clock, 0.02)
        imu3.configure()
        imu3.activate()
        assert imu3.read(io.clock.now()).accel_m_s2[1] == pytest.approx(5 * 0.004788403)
    finally:
        io.shutdown()
        os.close(master)
        os.close(slave)
