"""Backend ``sysfs``: the encoders on Linux quadrature counters (e.g. the BeagleBone's
eQEPs) and the brake amplifiers' setpoints as PWM duty cycles, through
``drivers/linux_sysfs.py``; the F/T sensor on a serial port. For a single-board computer
wired to the encoders and amplifiers directly, without the CAN I/O node.

Options (``[hardware]``)::

    sysfs_root_counter = "/sys/bus/counter/devices"   sysfs_root_pwm = "/sys/class/pwm"
    wheel_counters = ["counter0", "counter1"]   pivot_counters = ["counter2", "counter3"]
    pwm_chip = 0   pwm_channels = [0, 1]   pwm_period_ns = 50000
    serial_port = "/dev/ttyUSB0"   serial_baud = 460800   ft_sinc = 51
    wheel_counts_per_rev, pivot_counts_per_rev, encoder_max_age_s, ft_max_age_s,
    max_current_a, safe_current_a

Counters are unsigned 32-bit (the HAL unwraps); the amplifier turns duty into current
linearly, full duty = ``max_current_a``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from control import RobotParameters
from control.config import Table
from drivers.linux_sysfs import (
    SysfsCounter,
    SysfsError,
    SysfsGpioInput,
    SysfsIioChannel,
    SysfsPwm,
)

from .clock import MonotonicClock
from .errors import BusError, CorruptData, HalError
from .interfaces import (
    AmplifierLimits,
    AmplifierStatus,
    BrakeAmplifiers,
    Clock,
    EncoderBank,
    EncoderSample,
    GripSample,
    GripSwitch,
    Imu,
    ImuSample,
    ResetButton,
    ResetSample,
    RobotIO,
)
from .serial_devices import DeviceOptions, read_device_options, serial_ft_sensor


def _hal_error(role: str, exc: SysfsError) -> HalError:
    return CorruptData(role, str(exc)) if exc.kind == "corrupt" else BusError(role, str(exc))


class SysfsEncoderBank(EncoderBank):
    def __init__(self, wheels: Sequence[SysfsCounter], pivots: Sequence[SysfsCounter],
                 clock: Clock,
                 wheel_cpr: int, pivot_cpr: int, max_age_s: float) -> None:
        super().__init__(len(wheels), wheel_cpr, pivot_cpr, 32, max_age_s)
        self.wheels, self.pivots, self.clock = list(wheels), list(pivots), clock

    def _on_configure(self) -> None:
        try:
            for c in self.wheels + self.pivots:
                c.setup()
        except SysfsError as exc:
            raise _hal_error(self.role, exc) from None

    def _read(self, sample: EncoderSample) -> None:
        try:
            for i, c in enumerate(self.wheels):
                sample.wheel_counts[i] = c.read()
            for i, c in enumerate(self.pivots):
                sample.pivot_counts[i] = c.read()
        except SysfsError as exc:
            raise _hal_error(self.role, exc) from None
        sample.timestamp_s = self.clock.now()      # read now: the counters are live
        sample.sequence += 1

    def _on_shutdown(self) -> None:
        for c in self.wheels + self.pivots:
            c.close()


class SysfsBrakeAmplifiers(BrakeAmplifiers):
    """Current setpoints as PWM duty (duty = current / max_current_a). No readback: the
    status repeats the setpoints and reports no faults."""

    def __init__(self, pwms: Sequence[SysfsPwm], limits: AmplifierLimits, clock: Clock) -> None:
        super().__init__(len(pwms), limits, readback=False)   # no current sensing here
        self.pwms, self.clock = list(pwms), clock
        self._ready = False

    def _on_configure(self) -> None:
        try:
            for p in self.pwms:
                p.setup()
        except SysfsError as exc:
            raise _hal_error(self.role, exc) from None
        self._ready = True
        super()._on_configure()

    def _write(self, currents_a: Sequence[float]) -> None:
        if not self._ready:
            return
        top = self.limits.max_current_a
        try:
            for p, c in zip(self.pwms, currents_a, strict=True):
                p.set_fraction(c / top)
        except SysfsError as exc:
            raise _hal_error(self.role, exc) from None

    def _read(self, status: AmplifierStatus) -> None:
        for i in range(self.brake_count):
            status.current_a[i] = self.setpoint_a[i]
            status.fault_bits[i] = 0
        status.timestamp_s = self.clock.now()


class SysfsGripSwitch(GripSwitch):
    """The handle's grip switch on two GPIO inputs (channel A normally open, B normally
    closed), read each cycle; the sample is as fresh as the read."""

    def __init__(self, a: SysfsGpioInput, b: SysfsGpioInput, clock: Clock,
                 max_age_s: float) -> None:
        super().__init__(max_age_s)
        self.a, self.b, self.clock = a, b, clock

    def _read(self, sample: GripSample) -> None:
        try:
            sample.channel_a = self.a.read()
            sample.channel_b = self.b.read()
        except SysfsError as exc:
            raise _hal_error(self.role, exc) from None
        sample.timestamp_s = self.clock.now()

    def _on_shutdown(self) -> None:
        self.a.close()
        self.b.close()


class SysfsImu(Imu):
    """The IMU through Linux IIO (``in_anglvel_z``, ``in_accel_x``, ``in_accel_y`` of one
    device, its axes mounted on the body's), read each cycle: the sample is as fresh as
    the read, and each read is a new sample (the frozen-value check sees a dead part)."""

    def __init__(self, device_dir: str, clock: Clock, max_age_s: float) -> None:
        super().__init__(max_age_s)
        self.channels = (SysfsIioChannel(device_dir, "anglvel_z"),
                         SysfsIioChannel(device_dir, "accel_x"),
                         SysfsIioChannel(device_dir, "accel_y"))
        self.clock = clock
        self._sequence = -1

    def _on_configure(self) -> None:
        # the scales and offsets are read here: a missing or bad file fails the setup
        try:
            for c in self.channels:
                c.open()
        except SysfsError as exc:
            raise _hal_error(self.role, exc) from None

    def _read(self, sample: ImuSample) -> None:
        g, ax, ay = self.channels
        try:
            sample.gyro_z_rad_s = g.read()
            sample.accel_m_s2[0] = ax.read()
            sample.accel_m_s2[1] = ay.read()
        except SysfsError as exc:
            raise _hal_error(self.role, exc) from None
        self._sequence += 1
        sample.sequence = self._sequence
        sample.timestamp_s = self.clock.now()

    def _on_shutdown(self) -> None:
        for c in self.channels:
            c.close()


class SysfsResetButton(ResetButton):
    """The reset button on a GPIO input (1 = held down), read when asked."""

    def __init__(self, line: SysfsGpioInput, clock: Clock, max_age_s: float) -> None:
        super().__init__(max_age_s)
        self.line, self.clock = line, clock

    def _read(self, sample: ResetSample) -> None:
        try:
            sample.pressed = self.line.read()
        except SysfsError as exc:
            raise _hal_error(self.role, exc) from None
        sample.timestamp_s = self.clock.now()

    def _on_shutdown(self) -> None:
        self.line.close()


@dataclass(frozen=True)
class SysfsOptions:
    """The ``sysfs`` backend's ``[hardware]`` options."""

    sysfs_root_counter: str
    sysfs_root_pwm: str
    wheel_counters: tuple[str, ...]
    pivot_counters: tuple[str, ...]
    pwm_chip: int
    pwm_channels: tuple[int, ...]
    pwm_period_ns: int
    devices: DeviceOptions
    sysfs_root_gpio: str = "/sys/class/gpio"
    grip_gpios: tuple[int, ...] = ()           # channel A's line, channel B's
    reset_gpio: int | None = None              # the reset button's line
    imu_iio_device: str = ""                   # the IMU's IIO device directory


def _non_empty(t: Table, key: str) -> str:
    value = t.string(key)
    if not value.strip():
        raise t.error(key, value, "must name the device (the robot file says there is one)")
    return value


def parse_options(params: RobotParameters, options: Mapping[str, Any]) -> SysfsOptions:
    """The ``sysfs`` backend's validator (:mod:`hal.registry`): the whole ``[hardware]``
    table checked, no device opened; errors are :class:`ConfigError` naming the field."""
    t = Table(options, "hardware", source="hardware")
    n = params.caster_count
    out = SysfsOptions(
        sysfs_root_counter=t.string("sysfs_root_counter", "/sys/bus/counter/devices"),
        sysfs_root_pwm=t.string("sysfs_root_pwm", "/sys/class/pwm"),
        wheel_counters=t.string_list("wheel_counters", n, [f"counter{i}" for i in range(n)]),
        pivot_counters=t.string_list("pivot_counters", n, [f"counter{n + i}" for i in range(n)]),
        pwm_chip=t.integer("pwm_chip", 0, low=0),
        pwm_channels=t.int_list("pwm_channels", n, list(range(n)), low=0),
        pwm_period_ns=t.integer("pwm_period_ns", 50_000, low=1000, high=100_000_000),
        devices=read_device_options(t, params.brake_rated_current_a),
        sysfs_root_gpio=t.string("sysfs_root_gpio", "/sys/class/gpio"),
        # the grip switch's two GPIO lines, channel A then B (the robot file says whether
        # there is one: then they must be named, there is no default wiring)
        grip_gpios=(tuple(t.int_list("grip_gpios", 2, low=0)) if params.grip_switch
                    else ()),
        reset_gpio=t.integer("reset_gpio", low=0) if params.reset_button else None,
        # the IMU's IIO device (e.g. /sys/bus/iio/devices/iio:device0): named when the
        # robot file says there is one
        imu_iio_device=_non_empty(t, "imu_iio_device") if params.imu else "",
    )
    t.done()
    return out


def create(params: RobotParameters, options: Mapping[str, Any], port: Any = None,
           clock: Clock | None = None) -> RobotIO:
    """The ``sysfs`` backend's factory (:data:`hal.registry.BACKENDS`); ``port``: an open
    serial port for the F/T sensor, ``clock``: the time source, the host's monotonic clock
    unless given (both for tests: a pty's sensor in time the test drives)."""
    c = parse_options(params, options)
    o = c.devices
    clock = MonotonicClock() if clock is None else clock
    root = c.sysfs_root_counter
    return RobotIO(
        backend="sysfs", clock=clock,
        encoders=SysfsEncoderBank([SysfsCounter(d, 0, root) for d in c.wheel_counters],
                                  [SysfsCounter(d, 0, root) for d in c.pivot_counters],
                                  clock, o.wheel_counts_per_rev, o.pivot_counts_per_rev,
                                  o.encoder_max_age_s),
        ft_sensor=serial_ft_sensor(o, clock, port),
        brakes=SysfsBrakeAmplifiers([SysfsPwm(c.pwm_chip, ch, c.pwm_period_ns, c.sysfs_root_pwm)
                                     for ch in c.pwm_channels],
                                    AmplifierLimits(o.max_current_a, o.safe_current_a), clock),
        grip=(SysfsGripSwitch(SysfsGpioInput(c.grip_gpios[0], c.sysfs_root_gpio),
                              SysfsGpioInput(c.grip_gpios[1], c.sysfs_root_gpio), clock,
                              o.encoder_max_age_s) if c.grip_gpios else None),
        reset_button=(SysfsResetButton(SysfsGpioInput(c.reset_gpio, c.sysfs_root_gpio), clock,
                                       o.encoder_max_age_s) if c.reset_gpio is not None
                      else None),
        imu=(SysfsImu(c.imu_iio_device, clock, o.encoder_max_age_s) if c.imu_iio_device
             else None))
