"""One abstract interface per device role, with a lifecycle and a strict read/write split.

Modelled on ros2_control's hardware components and python-can's bus: the public methods
here do the shared checks (lifecycle state, sample age, value ranges) and a backend
overrides only the small ``_on_*`` / ``_read`` / ``_write`` methods. The controller talks to
these classes only, so it cannot tell the simulator from hardware.

Lifecycle (every device)::

    UNCONFIGURED --configure--> INACTIVE --activate--> ACTIVE
         ^                        ^  |                   |
         |                        |  +----<--deactivate--+
         +---------- ERROR <------+---- on_error (from any state)
    shutdown: any state -> FINALIZED

Physical meaning of the states:

* ``UNCONFIGURED`` — nothing open. The brakes are whatever the amplifier does on its own
  (the I/O node's watchdog applies its safe current).
* ``INACTIVE`` — communication up, the device answers; sensors may stream but nothing uses
  their samples; the brake amplifiers hold the configured safe current.
* ``ACTIVE`` — controlled: samples are consumed, brake setpoints are accepted.
* ``ERROR`` — a fault was reported; the brake amplifiers were told to hold (if they still
  can). Leaving it takes ``configure`` again.
* ``FINALIZED`` — closed for good.

Samples are mutable, preallocated objects that a ``read`` fills in place: the 1 kHz cycle
allocates nothing. Times are seconds on the injected :class:`Clock`.
"""

from __future__ import annotations

import enum
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from control.calibration import sensor_to_body
from control.config import ConfigError

from .errors import CorruptData, DeviceFault, HalError, LifecycleError, StaleSample

_TWO_PI = 2.0 * math.pi


class LifecycleState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    ERROR = "error"
    FINALIZED = "finalized"


class Device(ABC):  # noqa: B024 - abstract as a base: every role adds its abstract I/O
    """Lifecycle shared by every device role. ``role`` names the device in errors."""

    role = "device"

    def __init__(self) -> None:
        self._state = LifecycleState.UNCONFIGURED
        self.last_error: HalError | None = None

    @property
    def state(self) -> LifecycleState:
        return self._state

    def configure(self) -> None:
        """Open communication and check the device answers (→ INACTIVE)."""
        self._require(LifecycleState.UNCONFIGURED, LifecycleState.ERROR, LifecycleState.INACTIVE)
        self._on_configure()
        self._state = LifecycleState.INACTIVE

    def activate(self) -> None:
        """Start using the device (→ ACTIVE)."""
        self._require(LifecycleState.INACTIVE)
        self._on_activate()
        self._state = LifecycleState.ACTIVE

    def deactivate(self) -> None:
        """Stop using the device; brakes hold the safe current (→ INACTIVE)."""
        self._require(LifecycleState.ACTIVE)
        self._on_deactivate()
        self._state = LifecycleState.INACTIVE

    def on_error(self, error: HalError) -> None:
        """Record a fault and put the device in its safe condition (→ ERROR). Never raises."""
        self.last_error = error
        try:
            self._on_error(error)
        except Exception:  # noqa: BLE001 - the safe path must not throw
            pass
        self._state = LifecycleState.ERROR

    def diagnostics(self) -> dict[str, object]:
        """Wire and driver counters for the run summary (frames, CRC errors, sequence gaps,
        bus state, ...). Not for the hot path: it builds a dict."""
        return {}

    def shutdown(self) -> None:
        """Close the device (→ FINALIZED). Safe to call twice."""
        if self._state is not LifecycleState.FINALIZED:
            try:
                self._on_shutdown()
            finally:
                self._state = LifecycleState.FINALIZED

    # -- backend hooks: optional, so they do nothing unless a backend overrides them
    def _on_configure(self) -> None:
        return None

    def _on_activate(self) -> None:
        return None

    def _on_deactivate(self) -> None:
        return None

    def _on_error(self, error: HalError) -> None:
        return None

    def _on_shutdown(self) -> None:
        return None

    def _require(self, *states: LifecycleState) -> None:
        if self._state not in states:
            raise LifecycleError(
                self.role, f"not allowed in state {self._state.value} "
                f"(needs {' or '.join(s.value for s in states)})")


# ----------------------------------------------------------------------------- samples


class EncoderSample:
    """Raw counts of every caster's wheel and pivot encoder, latched at ``timestamp_s``, as a
    backend delivers them. Only the encoder bank's shared :meth:`EncoderBank.read` looks at
    these; everything above the HAL reads :class:`CasterJointState`.

    Counts are unsigned and wrap at ``EncoderBank.counter_modulus``; ``sequence`` increases
    with every new sample from the device (a repeated one is not new). ``timestamp_s`` is
    when the device latched the counts, in the host clock (for the age); ``source_time_s``
    the same instant on the device's own clock, if it has one (NaN if not): rates and
    plausibility limits are measured on it, so host jitter cannot fake a jump.
    """

    __slots__ = ("wheel_counts", "pivot_counts", "timestamp_s", "source_time_s", "sequence")

    def __init__(self, caster_count: int) -> None:
        self.wheel_counts = [0] * caster_count
        self.pivot_counts = [0] * caster_count
        self.timestamp_s = -math.inf
        self.source_time_s = math.nan
        self.sequence = -1


class CasterJointState:
    """Every caster's joints in SI, with the calibration applied (what consumers read).

    * ``wheel_angle_rad`` — each wheel's angle since the bank was activated (counter wrap
      undone, direction applied), positive rolling forward;
    * ``wheel_increment_rad`` — its change since the previous *new* sample (0 when the
      sample is not new);
    * ``pivot_angle_rad`` — each pivot's angle from its calibrated zero, in (−π, π];
    * ``pivot_uncorrected_rad`` — the raw pivot counter (unwrapped since activation) times
      radians per count, before the zero and the direction: calibration finds the zero, a
      raw counter value, in it (it assumes direction +1, which the encoders step checks);
    * ``timestamp_s`` / ``dt_s`` — when the sample was latched, and the time since the
      previous new one (0 when not new); ``new`` — the source advanced its sequence;
    * ``sequence`` — the source's sample counter.
    """

    __slots__ = ("wheel_angle_rad", "wheel_increment_rad", "pivot_angle_rad",
                 "pivot_uncorrected_rad", "timestamp_s", "dt_s", "new", "sequence")

    def __init__(self, caster_count: int) -> None:
        self.wheel_angle_rad = [0.0] * caster_count
        self.wheel_increment_rad = [0.0] * caster_count
        self.pivot_angle_rad = [0.0] * caster_count
        self.pivot_uncorrected_rad = [0.0] * caster_count
        self.timestamp_s = -math.inf
        self.dt_s = 0.0
        self.new = False
        self.sequence = -1


class WrenchSample:
    """One 6-axis F/T sample. ``force_n`` (Fx, Fy, Fz) and ``torque_nm`` (Tx, Ty, Tz) are in
    the robot's body frame at the sensor, with the calibrated bias removed and the sensor's
    mounting yaw undone; ``raw_force_n`` / ``raw_torque_nm`` are what the sensor sent, in its
    own frame (calibration measures the bias from them). ``status`` is the device's bits
    (0 = all good)."""

    __slots__ = ("force_n", "torque_nm", "raw_force_n", "raw_torque_nm", "timestamp_s",
                 "status", "sequence", "source_stamp", "new")

    def __init__(self) -> None:
        self.force_n = [0.0, 0.0, 0.0]
        self.torque_nm = [0.0, 0.0, 0.0]
        self.raw_force_n = [0.0, 0.0, 0.0]
        self.raw_torque_nm = [0.0, 0.0, 0.0]
        self.timestamp_s = -math.inf
        self.status = 0
        self.sequence = -1
        # the sensor's own sample clock (a counter that must advance), -1 if it has none
        self.source_stamp = -1
        self.new = False


class GripSample:
    """The handle's enabling grip switch: two complementary contacts, ``channel_a``
    (normally open: closed while the hand grips) and ``channel_b`` (normally closed: open
    while it grips), as the I/O node read them at ``timestamp_s``. ``closed`` is the
    device's verdict: gripped only while A is closed and B open; any other reading counts as
    released (the safe side)."""

    __slots__ = ("channel_a", "channel_b", "closed", "timestamp_s")

    def __init__(self) -> None:
        self.channel_a = False
        self.channel_b = True
        self.closed = False
        self.timestamp_s = -math.inf


class ResetSample:
    """The reset button: ``pressed`` as the I/O node read it at ``timestamp_s``."""

    __slots__ = ("pressed", "timestamp_s")

    def __init__(self) -> None:
        self.pressed = False
        self.timestamp_s = -math.inf


class ImuSample:
    """One sample of the I/O node's 6-axis IMU, in the robot's body frame (the floor's
    plane) at the IMU: ``gyro_z_rad_s`` the yaw rate, ``accel_m_s2`` (x, y) the specific
    force (acceleration minus gravity: at rest on a slope it reads g·sin θ uphill), as the
    node latched it at ``timestamp_s``; ``sequence`` advances with every new sample."""

    __slots__ = ("gyro_z_rad_s", "accel_m_s2", "timestamp_s", "sequence", "new")

    def __init__(self) -> None:
        self.gyro_z_rad_s = 0.0
        self.accel_m_s2 = [0.0, 0.0]
        self.timestamp_s = -math.inf
        self.sequence = -1
        self.new = False


class AmplifierStatus:
    """Brake amplifier readback: measured coil current per brake and fault bits per brake."""

    __slots__ = ("current_a", "fault_bits", "timestamp_s")

    def __init__(self, brake_count: int) -> None:
        self.current_a = [0.0] * brake_count
        self.fault_bits = [0] * brake_count
        self.timestamp_s = -math.inf


class RobotState:
    """Everything one cycle read, in SI: the firmware's ``read`` fills it, the active
    controller's ``update`` reads it. One instance per robot, refilled in place."""

    __slots__ = ("time_s", "joints", "wrench", "amplifiers", "grip", "imu")

    def __init__(self, joints: CasterJointState, wrench: WrenchSample,
                 amplifiers: AmplifierStatus, grip: GripSample | None = None,
                 imu: ImuSample | None = None) -> None:
        self.time_s = -math.inf
        self.joints = joints
        self.wrench = wrench
        self.amplifiers = amplifiers
        # the grip switch's sample; None on a robot without one (its robot file says so)
        self.grip = grip
        # the IMU's sample; None on a robot without one (its robot file says so)
        self.imu = imu


# ------------------------------------------------------------------------------- roles


class Clock(ABC):
    """The injected time source. On hardware a monotonic clock; in simulation the simulator
    drives it, and :meth:`sleep_until` advances the simulated world instead of sleeping."""

    @abstractmethod
    def now(self) -> float:
        """Seconds, monotonic."""

    @abstractmethod
    def sleep_until(self, deadline_s: float) -> None:
        """Return at (or just after) ``deadline_s``; returns at once if it has passed."""

    def bus_time_offset_s(self) -> float:
        """What to add to a bus message's receive timestamp to get this clock's time. Zero
        where the bus stamps in this clock's base (the simulator's devices stamp simulated
        time); the real clock converts the kernel's CLOCK_REALTIME stamps."""
        return 0.0

    def wait_until(self, ready: Callable[[], bool], timeout_s: float, step_s: float = 0.001
                   ) -> bool:
        """Start-up handshakes, not the loop: call ``ready()`` each ``step_s`` until it
        returns true (→ True) or ``timeout_s`` has passed (→ False). In simulation the
        steps advance the world, so a simulated device answers in simulated time."""
        start = now = self.now()
        while not ready():
            if now - start >= timeout_s:
                return False
            self.sleep_until(now + step_s)
            now = self.now()
        return True


class EncoderBank(Device):
    """Quadrature encoders on every caster's wheel shaft and pivot shaft.

    A backend delivers raw counts (:class:`EncoderSample`); the shared :meth:`read` turns
    them into :class:`CasterJointState` once, for every consumer: counter wrap undone,
    each encoder's direction and pivot zero applied (:meth:`set_calibration`), counts
    converted to radians, and the plausibility of the wheel increments checked (no wheel
    turns faster than ``max_wheel_rate_rad_s``; more is a glitch or a lost frame).
    """

    role = "encoders"

    def __init__(self, caster_count: int, wheel_counts_per_rev: int, pivot_counts_per_rev: int,
                 counter_bits: int, max_age_s: float) -> None:
        super().__init__()
        for name, value in (("wheel_counts_per_rev", wheel_counts_per_rev),
                            ("pivot_counts_per_rev", pivot_counts_per_rev),
                            ("counter_bits", counter_bits)):
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ConfigError(name, value, "must be a positive integer", source=self.role)
        if not (8 <= counter_bits <= 64):
            raise ConfigError("counter_bits", counter_bits, "must be 8…64", source=self.role)
        _check_age(self.role, max_age_s)
        self.caster_count = caster_count
        self.wheel_counts_per_rev = wheel_counts_per_rev
        self.pivot_counts_per_rev = pivot_counts_per_rev
        self.counter_modulus = 1 << counter_bits
        self.max_age_s = max_age_s
        self.sample = EncoderSample(caster_count)
        self.joints = CasterJointState(caster_count)
        self.wheel_rad_per_count = 2.0 * math.pi / wheel_counts_per_rev
        self.pivot_rad_per_count = 2.0 * math.pi / pivot_counts_per_rev
        self.max_wheel_rate_rad_s = math.inf
        self.max_pivot_rate_rad_s = math.inf
        self._pivot_zero = [0] * caster_count
        self._zero_folded = [0] * caster_count     # the zero in ±half the counter's range
        self._wheel_sign = [1] * caster_count
        self._pivot_sign = [1] * caster_count
        self._last_wheel = [0] * caster_count
        self._last_pivot = [0] * caster_count
        self._pivot_total = [0] * caster_count      # unwrapped pivot counts since activation
        self._last_source_s = math.nan
        self._started = False

    def set_calibration(self, pivot_zero_counts: Sequence[int] | None = None,
                        wheel_direction: Sequence[int] | None = None,
                        pivot_direction: Sequence[int] | None = None) -> None:
        """Apply the robot's calibration: each pivot's zero as a raw counter value, and each
        encoder's direction (+1, or −1 for one wired backwards). Takes effect at once."""
        n = self.caster_count
        for name, values, allowed in (("pivot_zero_counts", pivot_zero_counts, None),
                                      ("wheel_direction", wheel_direction, (1, -1)),
                                      ("pivot_direction", pivot_direction, (1, -1))):
            if values is None:
                continue
            if len(values) != n or any(isinstance(v, bool) or not isinstance(v, int)
                                       or (allowed is not None and v not in allowed)
                                       for v in values):
                raise ConfigError(name, list(values), f"must be {n} integers" + (
                                             "" if allowed is None else ", each 1 or -1"),
                                  source=self.role)
        if pivot_zero_counts is not None:
            m = self.counter_modulus
            for v in pivot_zero_counts:
                if not -m < v < m:          # (a raw counter value, or its signed reading)
                    raise ConfigError("pivot_zero_counts", list(pivot_zero_counts),
                                      f"each must be within the counter, |counts| < {m}",
                                      source=self.role)
            self._pivot_zero[:] = [z % m for z in pivot_zero_counts]
            self._zero_folded[:] = [z - m if z >= m >> 1 else z for z in self._pivot_zero]
        if wheel_direction is not None:
            self._wheel_sign[:] = wheel_direction
        if pivot_direction is not None:
            self._pivot_sign[:] = pivot_direction

    def set_max_wheel_rate(self, rate_rad_s: float) -> None:
        """Plausibility limit for :meth:`read` (rad/s; ``inf`` turns the check off)."""
        if not rate_rad_s > 0.0:
            raise ConfigError("max_wheel_rate_rad_s", rate_rad_s, "must be > 0", source=self.role)
        self.max_wheel_rate_rad_s = rate_rad_s

    def set_max_pivot_rate(self, rate_rad_s: float) -> None:
        """Plausibility limit of the pivot angles' change for :meth:`read` (rad/s)."""
        if not rate_rad_s > 0.0:
            raise ConfigError("max_pivot_rate_rad_s", rate_rad_s, "must be > 0",
                              source=self.role)
        self.max_pivot_rate_rad_s = rate_rad_s

    def _on_activate(self) -> None:
        # the first sample after activation is the reference: nothing jumps after a reset
        self._started = False

    def read(self, now_s: float) -> CasterJointState:
        """Fill and return :attr:`joints`. Raises ``StaleSample`` if the newest sample is
        older than ``max_age_s``, ``CorruptData`` if a wheel moved implausibly far since the
        previous sample, ``DeviceTimeout``/``BusError``/``CorruptData``/``DeviceFault`` from
        the backend."""
        self._require(LifecycleState.ACTIVE)
        s = self.sample
        self._read(s)
        _check_fresh(self.role, now_s, s.timestamp_s, self.max_age_s)
        j = self.joints
        n = self.caster_count
        modulus = self.counter_modulus
        half = modulus >> 1
        wheel_k = self.wheel_rad_per_count
        pivot_k = self.pivot_rad_per_count
        if not self._started:
            for i in range(n):
                self._last_wheel[i] = s.wheel_counts[i]
                self._last_pivot[i] = s.pivot_counts[i]
                d = (s.pivot_counts[i] - self._pivot_zero[i]) % modulus
                self._pivot_total[i] = d - modulus if d >= half else d
                j.wheel_angle_rad[i] = 0.0
                j.wheel_increment_rad[i] = 0.0
            self._last_source_s = s.source_time_s
            self._started = True
            j.new = True
            j.dt_s = 0.0
        elif s.sequence == j.sequence:
            j.new = False
            j.dt_s = 0.0
            for i in range(n):
                j.wheel_increment_rad[i] = 0.0
            return j
        else:
            source = s.source_time_s
            if source == source:                   # the device's clock: tick spacing
                dt = source - self._last_source_s
                self._last_source_s = source
            else:
                dt = s.timestamp_s - j.timestamp_s
            span = dt if dt > 0.0 else 0.0
            limit = self.max_wheel_rate_rad_s * span / wheel_k + 2.0
            pivot_limit = self.max_pivot_rate_rad_s * span / pivot_k + 2.0
            wheel_counts, pivot_counts = s.wheel_counts, s.pivot_counts
            last_wheel, last_pivot = self._last_wheel, self._last_pivot
            wheel_sign, pivot_sign = self._wheel_sign, self._pivot_sign
            total, zero = self._pivot_total, self._zero_folded
            inc_out, angle_out = j.wheel_increment_rad, j.wheel_angle_rad
            out, raw_out = j.pivot_angle_rad, j.pivot_uncorrected_rad
            for i in range(n):
                c = wheel_counts[i]
                d = (c - last_wheel[i]) % modulus
                if d >= half:
                    d -= modulus
                if d > limit or -d > limit:
                    raise CorruptData(self.role, f"wheel {i} jumped {d} counts in "
                                                 f"{dt * 1e3:.2f} ms (limit {limit:.0f})")
                last_wheel[i] = c
                inc = wheel_sign[i] * d * wheel_k
                inc_out[i] = inc
                angle_out[i] += inc
                c = pivot_counts[i]
                d = (c - last_pivot[i]) % modulus
                if d >= half:
                    d -= modulus
                if d > pivot_limit or -d > pivot_limit:
                    raise CorruptData(self.role, f"pivot {i} jumped {d} counts "
                                                 f"({d * pivot_k * 57.29577951308232:.1f}°) in "
                                                 f"{dt * 1e3:.2f} ms (limit {pivot_limit:.0f})")
                last_pivot[i] = c
                t = total[i] + d
                total[i] = t
                out[i] = math.remainder(pivot_sign[i] * t * pivot_k, _TWO_PI)
                # the raw counter, unwrapped, before zero and direction: where a zero is found
                raw_out[i] = (t + zero[i]) * pivot_k
            j.new = True
            j.dt_s = dt
            j.timestamp_s = s.timestamp_s
            j.sequence = s.sequence
            return j
        total, sign, zero = self._pivot_total, self._pivot_sign, self._zero_folded
        out, raw_out = j.pivot_angle_rad, j.pivot_uncorrected_rad
        for i in range(n):
            out[i] = math.remainder(sign[i] * total[i] * pivot_k, _TWO_PI)
            raw_out[i] = (total[i] + zero[i]) * pivot_k
        j.timestamp_s = s.timestamp_s
        j.sequence = s.sequence
        return j

    @abstractmethod
    def _read(self, sample: EncoderSample) -> None:
        """Backend: write the newest counts, timestamp and sequence into ``sample``."""


class ForceTorqueSensor(Device):
    """The 6-axis force/torque sensor in the handle. The shared :meth:`read` applies the
    calibration once (:meth:`set_calibration`: bias, mounting yaw), so every consumer reads
    newtons in the robot's body frame."""

    role = "ft_sensor"

    def __init__(self, max_age_s: float, max_force_n: float = 1000.0,
                 max_torque_nm: float = 100.0) -> None:
        super().__init__()
        # (product, serial number, firmware version) as the sensor reported them at
        # configure, or None for a sensor that does not say
        self.identity: tuple[str, str, str] | None = None
        _check_age(self.role, max_age_s)
        for name, value in (("max_force_n", max_force_n), ("max_torque_nm", max_torque_nm)):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(name, value, "must be > 0", source=self.role)
        self.max_age_s = max_age_s
        # beyond the sensor's rated range a reading is not a measurement
        self.max_force_n = max_force_n
        self.max_torque_nm = max_torque_nm
        self.sample = WrenchSample()
        self._bias = [0.0] * 6
        self._cos = 1.0
        self._sin = 0.0
        self._fresh_s = -math.inf           # arrival of the newest sample that was new
        self._last_sequence = -1
        self._last_stamp = -1
        self._last_raw = [math.nan] * 6
        self._same_since = math.inf         # first arrival of a run of bit-identical samples

    def set_calibration(self, bias: Sequence[float] | None = None,
                        mount_yaw_rad: float | None = None) -> None:
        """The sensor's bias (Fx, Fy, Fz, Tx, Ty, Tz in its own frame, subtracted) and its
        mounting yaw in the body frame (rad)."""
        if bias is not None:
            if len(bias) != 6 or not all(math.isfinite(b) for b in bias):
                raise ConfigError("ft_bias", list(bias), "must be 6 finite numbers",
                                  source=self.role)
            # a bias beyond the sensor's rated range is not this sensor's zero
            if (max(abs(b) for b in bias[:3]) > self.max_force_n
                    or max(abs(b) for b in bias[3:]) > self.max_torque_nm):
                raise ConfigError("ft_bias", list(bias), f"must be within the sensor's rated "
                                                         f"range (±{self.max_force_n:g} N, "
                                                         f"±{self.max_torque_nm:g} N·m)",
                                  source=self.role)
            self._bias[:] = [float(b) for b in bias]
        if mount_yaw_rad is not None:
            if not math.isfinite(mount_yaw_rad):
                raise ConfigError("mount_yaw_rad", mount_yaw_rad, "must be finite",
                                  source=self.role)
            self._cos, self._sin = math.cos(mount_yaw_rad), math.sin(mount_yaw_rad)

    def _on_activate(self) -> None:
        self._fresh_s = -math.inf
        self._last_sequence = self._last_stamp = -1
        self._same_since = math.inf

    def read(self, now_s: float) -> WrenchSample:
        """Fill and return :attr:`sample`. A sample is *new* only if the backend's sequence
        advanced and, where the sensor stamps its samples, its own time stamp advanced too;
        the age limit counts from the newest new sample (``StaleSample``), so a sensor that
        repeats itself goes stale. ``StaleSample`` too for values bit-identical for longer
        than ``max_age_s`` (a frozen sensor: real readings always carry noise);
        ``CorruptData`` for a non-finite value or one beyond the rated range."""
        self._require(LifecycleState.ACTIVE)
        s = self.sample
        self._read(s)
        f, t = s.raw_force_n, s.raw_torque_nm
        stamp = s.source_stamp
        # the sensor's own stamp must move forward (32-bit, wrapping): a repeated or older
        # stamp (a frozen or replaying sensor) is not a new sample
        new = s.sequence != self._last_sequence and (
            stamp < 0 or self._last_stamp < 0
            or 0 < ((stamp - self._last_stamp) & 0xFFFFFFFF) < 0x80000000)
        s.new = new
        if new:
            self._last_sequence = s.sequence
            self._last_stamp = stamp
            self._fresh_s = s.timestamp_s
            last = self._last_raw
            if (f[0] == last[0] and f[1] == last[1] and f[2] == last[2]
                    and t[0] == last[3] and t[1] == last[4] and t[2] == last[5]):
                if self._same_since == math.inf:
                    self._same_since = s.timestamp_s
            else:
                self._same_since = math.inf
                last[0], last[1], last[2] = f[0], f[1], f[2]
                last[3], last[4], last[5] = t[0], t[1], t[2]
        _check_fresh(self.role, now_s, self._fresh_s, self.max_age_s)
        if now_s - self._same_since > self.max_age_s:
            raise StaleSample(self.role, f"frozen: bit-identical samples for "
                                         f"{(now_s - self._same_since) * 1e3:.0f} ms")
        total = f[0] + f[1] + f[2] + t[0] + t[1] + t[2]
        if total - total != 0.0:
            raise CorruptData(self.role, f"non-finite sample {f} {t}")
        fmax, tmax = self.max_force_n, self.max_torque_nm
        if (abs(f[0]) > fmax or abs(f[1]) > fmax or abs(f[2]) > fmax
                or abs(t[0]) > tmax or abs(t[1]) > tmax or abs(t[2]) > tmax):
            raise CorruptData(self.role, f"beyond the rated range (±{fmax:g} N, "
                                         f"±{tmax:g} N·m): {f} {t}")
        sensor_to_body(f, t, self._bias, self._cos, self._sin, s.force_n, s.torque_nm)
        return s

    @abstractmethod
    def _read(self, sample: WrenchSample) -> None:
        """Backend: write the newest raw wrench (``raw_force_n``, ``raw_torque_nm``, in the
        sensor's frame), timestamp, status and sequence into ``sample``."""


class GripSwitch(Device):
    """The handle's enabling grip switch (ISO 13849-style: two complementary channels), the
    hands-on signal that is not the force sensor. :meth:`read` checks the sample's age and
    the channels' agreement: A closed with B open is gripped, A open with B closed is
    released; both alike is a contact welded or a wire cut, counted as released at once and
    a ``DeviceFault`` once it has lasted ``discrepancy_s`` (two contacts switching by the same
    hand are apart for a few milliseconds)."""

    role = "grip"

    def __init__(self, max_age_s: float, discrepancy_s: float = 0.05) -> None:
        super().__init__()
        _check_age(self.role, max_age_s)
        if not (math.isfinite(discrepancy_s) and 0.0 < discrepancy_s <= 1.0):
            raise ConfigError("discrepancy_s", discrepancy_s, "must be in (0, 1] s",
                              source=self.role)
        self.max_age_s = max_age_s
        self.discrepancy_s = discrepancy_s
        self.sample = GripSample()
        self._disagree_since = math.inf

    def _on_activate(self) -> None:
        self._disagree_since = math.inf

    def read(self, now_s: float) -> GripSample:
        """Fill and return :attr:`sample` (``closed`` set as the class says)."""
        self._require(LifecycleState.ACTIVE)
        s = self.sample
        s.closed = False                  # (a read that raises leaves it released)
        self._read(s)
        _check_fresh(self.role, now_s, s.timestamp_s, self.max_age_s)
        a, b = s.channel_a, s.channel_b
        if a == b:
            if self._disagree_since == math.inf:
                self._disagree_since = s.timestamp_s
            if now_s - self._disagree_since > self.discrepancy_s:
                raise DeviceFault(self.role, f"the grip's two channels agree (A "
                                             f"{'closed' if a else 'open'}, B "
                                             f"{'closed' if b else 'open'}) for "
                                             f"{(now_s - self._disagree_since) * 1e3:.0f} ms: "
                                             "a contact welded or a wire cut")
        else:
            self._disagree_since = math.inf
            s.closed = a
        return s

    @abstractmethod
    def _read(self, sample: GripSample) -> None:
        """Backend: write the newest channels and their time into ``sample``."""


class Imu(Device):
    """The I/O node's 6-axis IMU (yaw rate and the floor-plane specific force are what the
    controller uses): motion sensing diverse from the encoders, for the cross-checks of
    issue #23. :meth:`read` checks the sample's age, that it is finite and within the
    part's rated range, and that it is alive: a MEMS part's noise changes its low bits
    every sample, so ``FROZEN_SAMPLES`` bit-identical new samples in a row are a frozen
    part or node (a ``DeviceFault``)."""

    role = "imu"

    #: bit-identical new samples in a row that make a frozen IMU (20 ms at 1 kHz, 80 ms at
    #: the classic-CAN rate of 250 Hz)
    FROZEN_SAMPLES = 20

    def __init__(self, max_age_s: float, max_rate_rad_s: float = 34.9,
                 max_accel_m_s2: float = 156.9) -> None:
        super().__init__()
        _check_age(self.role, max_age_s)
        for name, value in (("max_rate_rad_s", max_rate_rad_s),
                            ("max_accel_m_s2", max_accel_m_s2)):
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(name, value, "must be > 0", source=self.role)
        self.max_age_s = max_age_s
        # the rated ranges (defaults: ±2000 °/s, ±16 g, a common MEMS part's widest)
        self.max_rate_rad_s = max_rate_rad_s
        self.max_accel_m_s2 = max_accel_m_s2
        self.sample = ImuSample()
        self._last_sequence = -1
        self._last_g = self._last_ax = self._last_ay = math.nan
        self._same = 0

    def _on_activate(self) -> None:
        self._last_sequence = -1
        self._last_g = self._last_ax = self._last_ay = math.nan
        self._same = 0

    def read(self, now_s: float) -> ImuSample:
        self._require(LifecycleState.ACTIVE)
        s = self.sample
        self._read(s)
        _check_fresh(self.role, now_s, s.timestamp_s, self.max_age_s)
        s.new = s.sequence != self._last_sequence
        if not s.new:
            return s
        self._last_sequence = s.sequence
        g, ax, ay = s.gyro_z_rad_s, s.accel_m_s2[0], s.accel_m_s2[1]
        if not (abs(g) <= self.max_rate_rad_s and abs(ax) <= self.max_accel_m_s2
                and abs(ay) <= self.max_accel_m_s2):          # (NaN fails too)
            raise CorruptData(self.role, f"beyond the rated range (±{self.max_rate_rad_s:g} "
                                         f"rad/s, ±{self.max_accel_m_s2:g} m/s²) or not "
                                         f"finite: {g} rad/s, [{ax}, {ay}] m/s²")
        if g == self._last_g and ax == self._last_ax and ay == self._last_ay:
            self._same += 1
            if self._same >= self.FROZEN_SAMPLES:
                raise DeviceFault(self.role, f"{self._same + 1} new samples in a row are "
                                             "bit-identical: the part or its node is frozen "
                                             "(a live MEMS part's noise moves its low bits)")
        else:
            self._same = 0
            self._last_g, self._last_ax, self._last_ay = g, ax, ay
        return s

    @abstractmethod
    def _read(self, sample: ImuSample) -> None:
        """Backend: write the newest yaw rate, specific force, time and sequence."""


class ResetButton(Device):
    """A momentary reset button (on the I/O node): the person's hand in a reset. Only the
    firmware's supervisor reads it, in FAULT; :meth:`read` checks the sample's age."""

    role = "reset_button"

    def __init__(self, max_age_s: float) -> None:
        super().__init__()
        _check_age(self.role, max_age_s)
        self.max_age_s = max_age_s
        self.sample = ResetSample()

    def read(self, now_s: float) -> ResetSample:
        self._require(LifecycleState.ACTIVE)
        s = self.sample
        self._read(s)
        _check_fresh(self.role, now_s, s.timestamp_s, self.max_age_s)
        return s

    @abstractmethod
    def _read(self, sample: ResetSample) -> None:
        """Backend: write the newest level and its time into ``sample``."""


@dataclass(frozen=True)
class AmplifierLimits:
    """Per-amplifier current limits: ``max_current_a`` (setpoints are clamped to it) and the
    ``safe_current_a`` that :meth:`BrakeAmplifiers.hold` and the fault path apply."""

    max_current_a: float
    safe_current_a: float


class BrakeAmplifiers(Device):
    """Constant-current amplifiers driving the powder brakes' coils."""

    role = "brakes"

    # the readback may differ from the setpoint by this (A, plus 10 % of the setpoint) for
    # at most ``response_time_s``: a current amplifier settles in a few ms
    READBACK_TOLERANCE_A = 0.05

    def __init__(self, brake_count: int, limits: AmplifierLimits,
                 status_max_age_s: float | None = None, response_time_s: float = 0.05,
                 readback: bool = True) -> None:
        super().__init__()
        if status_max_age_s is not None:
            _check_age(self.role, status_max_age_s)
        self.status_max_age_s = status_max_age_s
        if not (math.isfinite(limits.max_current_a) and limits.max_current_a > 0):
            raise ConfigError("max_current_a", limits.max_current_a, "must be > 0",
                              source=self.role)
        if not (0.0 <= limits.safe_current_a <= limits.max_current_a):
            raise ConfigError("safe_current_a", limits.safe_current_a,
                              f"must be in [0, max_current_a = {limits.max_current_a}]",
                              source=self.role)
        self.brake_count = brake_count
        self.limits = limits
        self.status = AmplifierStatus(brake_count)
        self.setpoint_a = [limits.safe_current_a] * brake_count
        # whether the status's currents are measured (False: the backend echoes setpoints)
        self.readback = readback
        self.response_time_s = response_time_s
        self._mismatch_since = [math.inf] * brake_count
        # the setpoints' range over the last half to whole response time, per brake, in two
        # buckets of half a response time each: the readback of a coil that settles within
        # that lies inside it even while the setpoint switches every cycle
        self._bucket_start_s = -math.inf
        self._now_lo = [limits.safe_current_a] * brake_count
        self._now_hi = [limits.safe_current_a] * brake_count
        self._old_lo = [limits.safe_current_a] * brake_count
        self._old_hi = [limits.safe_current_a] * brake_count

    def write(self, currents_a: Sequence[float]) -> None:
        """Command a coil current per brake (A). Values are clamped to [0, max_current_a];
        a non-finite value makes every brake hold the safe current and raises CorruptData."""
        self._require(LifecycleState.ACTIVE)
        top = self.limits.max_current_a
        sp = self.setpoint_a
        bad = False
        for i in range(self.brake_count):
            c = currents_a[i]
            if c != c or c in (math.inf, -math.inf):
                bad = True
                break
            sp[i] = 0.0 if c < 0.0 else (top if c > top else c)
        if bad:
            self._hold()
            raise CorruptData(self.role, f"non-finite current setpoint {list(currents_a)}")
        self._write(sp)

    def hold(self) -> None:
        """Apply the safe current on every brake. Allowed in INACTIVE, ACTIVE and ERROR."""
        self._require(LifecycleState.INACTIVE, LifecycleState.ACTIVE, LifecycleState.ERROR)
        self._hold()

    def read(self, now_s: float) -> AmplifierStatus:
        """Fill and return :attr:`status`; raises ``DeviceFault`` if any amplifier reports a
        fault (the status is filled either way), ``StaleSample`` if the backend's status is
        older than ``status_max_age_s`` (a status that stopped coming cannot report a fault)."""
        self._require(LifecycleState.ACTIVE, LifecycleState.INACTIVE)
        st = self.status
        self._read(st)
        if self.status_max_age_s is not None:
            _check_fresh(self.role, now_s, st.timestamp_s, self.status_max_age_s)
        for i in range(self.brake_count):
            if st.fault_bits[i]:
                raise DeviceFault(self.role, f"amplifier {i} fault bits 0x{st.fault_bits[i]:x}")
        if self.readback and self._state is LifecycleState.ACTIVE:
            # the coil current must follow what we commanded: an amplifier that does not
            # (a dead stage, another program's setpoints on the bus) is not braking as asked.
            # "Follow" is: within the range of the setpoints of the last response time
            # (tolerance 0.05 A + 10 %), so a setpoint that switches faster than the coil
            # settles is not taken for a mismatch
            since = self._mismatch_since
            sp = self.setpoint_a
            now_lo, now_hi, old_lo, old_hi = self._now_lo, self._now_hi, self._old_lo, \
                self._old_hi
            if now_s - self._bucket_start_s >= 0.5 * self.response_time_s:
                self._bucket_start_s = now_s
                for i in range(self.brake_count):
                    old_lo[i], old_hi[i] = now_lo[i], now_hi[i]
                    now_lo[i] = now_hi[i] = sp[i]
            for i in range(self.brake_count):
                want = sp[i]
                if want < now_lo[i]:
                    now_lo[i] = want
                elif want > now_hi[i]:
                    now_hi[i] = want
                lo = now_lo[i] if now_lo[i] < old_lo[i] else old_lo[i]
                hi = now_hi[i] if now_hi[i] > old_hi[i] else old_hi[i]
                margin = self.READBACK_TOLERANCE_A + 0.1 * hi
                reading = st.current_a[i]
                if reading < lo - margin or reading > hi + margin:
                    if since[i] == math.inf:
                        since[i] = now_s
                    elif now_s - since[i] > self.response_time_s:
                        raise DeviceFault(self.role, f"amplifier {i} reads back "
                                                     f"{reading:.3f} A for setpoints of "
                                                     f"{lo:.3f}…{hi:.3f} A for "
                                                     f"{(now_s - since[i]) * 1e3:.0f} ms")
                else:
                    since[i] = math.inf
        return st

    def _hold(self) -> None:
        for i in range(self.brake_count):
            self.setpoint_a[i] = self.limits.safe_current_a
        self._write(self.setpoint_a)

    def _on_configure(self) -> None:
        self._hold()

    def _on_activate(self) -> None:
        for i in range(self.brake_count):
            self._mismatch_since[i] = math.inf

    def _on_deactivate(self) -> None:
        self._hold()

    def _on_error(self, error: HalError) -> None:
        self._hold()

    @abstractmethod
    def _write(self, currents_a: Sequence[float]) -> None:
        """Backend: send the (already validated) setpoints."""

    @abstractmethod
    def _read(self, status: AmplifierStatus) -> None:
        """Backend: write the readback currents, fault bits and timestamp into ``status``."""


def _check_fresh(role: str, now_s: float, timestamp_s: float, max_age_s: float) -> None:
    if now_s - timestamp_s > max_age_s:
        raise StaleSample(role, f"newest sample is {now_s - timestamp_s:.4f} s old "
                                f"(limit {max_age_s} s)")


# no sample may be older than this when used, whatever a config says: a limit of seconds
# would let a silent device steer the robot for seconds
MAX_SAMPLE_AGE_S = 0.1


def _check_age(role: str, max_age_s: float) -> None:
    if not (isinstance(max_age_s, (int, float)) and math.isfinite(max_age_s)
            and 0 < max_age_s <= MAX_SAMPLE_AGE_S):
        raise ConfigError("max_age_s", max_age_s, f"must be > 0 and ≤ {MAX_SAMPLE_AGE_S} s",
                          source=role)


class Transport(ABC):
    """A wire shared by several device roles (the CAN I/O node carries the encoders and the
    brake amplifiers). :meth:`RobotIO.read` polls each transport once per cycle, before any
    device reads, so no device depends on another having been read first."""

    role = "transport"
    last_error: HalError | None = None

    @abstractmethod
    def poll(self, now_s: float) -> None:
        """Take everything the wire has received (never blocks); raise a ``HalError`` for a
        wire that failed (bus-off, interface down)."""

    def diagnostics(self) -> dict[str, object]:
        return {}


class SimTruth(ABC):
    """The simulator's ground truth, for metrics, figures and tests. The controller never
    reads it; on hardware :attr:`RobotIO.truth` is None."""

    @property
    @abstractmethod
    def time_s(self) -> float: ...

    @abstractmethod
    def true_pose(self) -> tuple[float, float, float]:
        """Frame origin's world pose (x_m, y_m, heading_rad)."""

    @abstractmethod
    def true_point_p(self) -> tuple[float, float]:
        """World position of the representative point P."""

    @property
    @abstractmethod
    def speed_m_s(self) -> float:
        """Forward speed of the frame origin."""

    @property
    @abstractmethod
    def turn_rate_rad_s(self) -> float: ...

    @property
    @abstractmethod
    def distance_m(self) -> float:
        """Path length the robot has travelled since the start (m)."""

    @abstractmethod
    def true_pivot_rad(self, i: int) -> float: ...

    @abstractmethod
    def true_wheel_rate_rad_s(self, i: int) -> float: ...

    @abstractmethod
    def true_brake_torque_nm(self, i: int) -> float: ...

    @property
    @abstractmethod
    def brake_force_n(self) -> float: ...

    @property
    @abstractmethod
    def brake_moment_nm(self) -> float: ...

    @property
    @abstractmethod
    def gravity_force_n(self) -> float:
        """The floor's slope's force on the robot along its x axis (N)."""

    @property
    @abstractmethod
    def full_brake_force_n(self) -> float:
        """All brakes at full torque, along x, with the casters' true angles (N)."""

    @property
    @abstractmethod
    def person_wrench(self) -> tuple[float, float, float]:
        """The person's true (fx, fy, mz) on the handle, body frame."""

    @property
    @abstractmethod
    def collided(self) -> bool: ...

    @property
    @abstractmethod
    def at_goal(self) -> bool: ...

    @property
    @abstractmethod
    def goal_reached(self) -> bool: ...

    @property
    @abstractmethod
    def min_clearance_m(self) -> float:
        """Smallest true footprint clearance over the run (inf without obstacles)."""

    @property
    @abstractmethod
    def clearance_now_m(self) -> float: ...

    @property
    @abstractmethod
    def rest_band_rad_s(self) -> float:
        """Wheel rate below which the simulated brake holds statically."""

    @property
    @abstractmethod
    def brake_work_j(self) -> float: ...

    @abstractmethod
    def true_parameters(self) -> dict[str, Any]:
        """What calibration is meant to find, as the simulation set it: ``ft_bias`` (6),
        ``pivot_zero_counts``, and per brake ``brakes`` (``gain_nm_per_a``,
        ``residual_torque_nm``, ``hysteresis_nm``)."""


@dataclass
class RobotIO:
    """The device roles of one robot, as a backend provides them, and the one place that
    reads them all (:meth:`read`) and writes the brakes (:meth:`write`) each cycle."""

    backend: str
    clock: Clock
    encoders: EncoderBank
    ft_sensor: ForceTorqueSensor
    brakes: BrakeAmplifiers
    # the handle's grip switch (None: the robot file says it has none)
    grip: GripSwitch | None = None
    # the reset button (None: the robot file says it has none)
    reset_button: ResetButton | None = None
    # the I/O node's IMU (None: the robot file says it has none)
    imu: Imu | None = None
    # The simulator's ground truth (None on hardware). Tools and tests read it for metrics;
    # the controller never does.
    truth: SimTruth | None = None
    # called after the devices shut down (closing buses and ports the backend opened)
    closers: list[Callable[[], object]] = field(default_factory=list)
    # wires polled once per cycle before the devices read (the CAN I/O node)
    transports: list[Transport] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.state = RobotState(self.encoders.joints, self.ft_sensor.sample, self.brakes.status,
                                None if self.grip is None else self.grip.sample,
                                None if self.imu is None else self.imu.sample)
        roles: tuple[EncoderBank | ForceTorqueSensor | BrakeAmplifiers | GripSwitch | Imu
                     | ResetButton, ...] = (self.encoders, self.ft_sensor, self.brakes)
        if self.grip is not None:
            roles += (self.grip,)
        if self.imu is not None:
            roles += (self.imu,)
        # every device role this robot has, in the order a cycle reads them (the reset
        # button is read only outside RUNNING: the cycle never needs it)
        self.inputs = roles if self.reset_button is None else roles + (self.reset_button,)

    @property
    def devices(self) -> tuple[Device, ...]:
        return self.inputs

    def read(self, now_s: float) -> RobotState:
        """Every transport polled once, then every device read once, in SI: the cycle's
        :class:`RobotState`. The first error stops the read and propagates (the firmware
        decides what it means)."""
        for t in self.transports:
            t.poll(now_s)
        self.encoders.read(now_s)
        self.ft_sensor.read(now_s)
        self.brakes.read(now_s)
        if self.grip is not None:
            self.grip.read(now_s)
        if self.imu is not None:
            self.imu.read(now_s)
        state = self.state
        state.time_s = now_s
        return state

    def write(self, currents_a: Sequence[float]) -> None:
        """The cycle's brake setpoints (A)."""
        self.brakes.write(currents_a)

    def configure(self) -> None:
        for d in self.devices:
            d.configure()

    def activate(self) -> None:
        for d in self.devices:
            d.activate()

    def deactivate(self) -> None:
        for d in self.devices:
            if d.state is LifecycleState.ACTIVE:
                d.deactivate()

    def shutdown(self) -> None:
        for d in self.devices:
            d.shutdown()
        while self.closers:
            self.closers.pop()()
