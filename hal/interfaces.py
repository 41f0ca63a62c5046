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
from dataclasses import dataclass, field
from typing import Sequence

from .errors import (ConfigurationError, CorruptData, DeviceFault, HalError, LifecycleError,
                     StaleSample)


class LifecycleState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    ERROR = "error"
    FINALIZED = "finalized"


class Device(ABC):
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

    def diagnostics(self) -> dict:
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

    # -- backend hooks (defaults do nothing)
    def _on_configure(self) -> None: ...
    def _on_activate(self) -> None: ...
    def _on_deactivate(self) -> None: ...
    def _on_error(self, error: HalError) -> None: ...
    def _on_shutdown(self) -> None: ...

    def _require(self, *states: LifecycleState) -> None:
        if self._state not in states:
            raise LifecycleError(
                self.role, f"not allowed in state {self._state.value} "
                f"(needs {' or '.join(s.value for s in states)})")


# ----------------------------------------------------------------------------- samples


class EncoderSample:
    """Raw counts of every caster's wheel and pivot encoder, latched at ``timestamp_s``.

    Counts are unsigned and wrap at ``EncoderBank.counter_modulus``; ``sequence`` increases
    by one per new sample from the device.
    """

    __slots__ = ("wheel_counts", "pivot_counts", "timestamp_s", "sequence")

    def __init__(self, caster_count: int) -> None:
        self.wheel_counts = [0] * caster_count
        self.pivot_counts = [0] * caster_count
        self.timestamp_s = -math.inf
        self.sequence = -1


class WrenchSample:
    """One 6-axis F/T sample in the sensor's own frame: ``force_n`` (Fx, Fy, Fz) and
    ``torque_nm`` (Tx, Ty, Tz), the device's ``status`` bits (0 = all good)."""

    __slots__ = ("force_n", "torque_nm", "timestamp_s", "status", "sequence")

    def __init__(self) -> None:
        self.force_n = [0.0, 0.0, 0.0]
        self.torque_nm = [0.0, 0.0, 0.0]
        self.timestamp_s = -math.inf
        self.status = 0
        self.sequence = -1


class AmplifierStatus:
    """Brake amplifier readback: measured coil current per brake and fault bits per brake."""

    __slots__ = ("current_a", "fault_bits", "timestamp_s")

    def __init__(self, brake_count: int) -> None:
        self.current_a = [0.0] * brake_count
        self.fault_bits = [0] * brake_count
        self.timestamp_s = -math.inf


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

    def wait_until(self, ready, timeout_s: float, step_s: float = 0.001) -> bool:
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
    """Quadrature encoders on every caster's wheel shaft and pivot shaft."""

    role = "encoders"

    def __init__(self, caster_count: int, wheel_counts_per_rev: int, pivot_counts_per_rev: int,
                 counter_bits: int, max_age_s: float) -> None:
        super().__init__()
        for name, value in (("wheel_counts_per_rev", wheel_counts_per_rev),
                            ("pivot_counts_per_rev", pivot_counts_per_rev),
                            ("counter_bits", counter_bits)):
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ConfigurationError(self.role, name, value, "must be a positive integer")
        if not (8 <= counter_bits <= 64):
            raise ConfigurationError(self.role, "counter_bits", counter_bits, "must be 8…64")
        _check_age(self.role, max_age_s)
        self.caster_count = caster_count
        self.wheel_counts_per_rev = wheel_counts_per_rev
        self.pivot_counts_per_rev = pivot_counts_per_rev
        self.counter_modulus = 1 << counter_bits
        self.max_age_s = max_age_s
        self.sample = EncoderSample(caster_count)

    def read(self, now_s: float) -> EncoderSample:
        """Fill and return :attr:`sample`. Raises ``StaleSample`` if the newest sample is
        older than ``max_age_s``, ``DeviceTimeout``/``BusError``/``CorruptData`` from the
        backend."""
        self._require(LifecycleState.ACTIVE)
        s = self.sample
        self._read(s)
        _check_fresh(self.role, now_s, s.timestamp_s, self.max_age_s)
        return s

    @abstractmethod
    def _read(self, sample: EncoderSample) -> None:
        """Backend: write the newest counts, timestamp and sequence into ``sample``."""


class ForceTorqueSensor(Device):
    """The 6-axis force/torque sensor in the handle."""

    role = "ft_sensor"

    def __init__(self, max_age_s: float) -> None:
        super().__init__()
        _check_age(self.role, max_age_s)
        self.max_age_s = max_age_s
        self.sample = WrenchSample()

    def read(self, now_s: float) -> WrenchSample:
        """Fill and return :attr:`sample`; ``StaleSample`` if older than ``max_age_s``,
        ``CorruptData`` if any value is non-finite."""
        self._require(LifecycleState.ACTIVE)
        s = self.sample
        self._read(s)
        _check_fresh(self.role, now_s, s.timestamp_s, self.max_age_s)
        f, t = s.force_n, s.torque_nm
        total = f[0] + f[1] + f[2] + t[0] + t[1] + t[2]
        if total - total != 0.0:
            raise CorruptData(self.role, f"non-finite sample {f} {t}")
        return s

    @abstractmethod
    def _read(self, sample: WrenchSample) -> None:
        """Backend: write the newest wrench, timestamp, status and sequence into ``sample``."""


@dataclass(frozen=True)
class AmplifierLimits:
    """Per-amplifier current limits: ``max_current_a`` (setpoints are clamped to it) and the
    ``safe_current_a`` that :meth:`BrakeAmplifiers.hold` and the fault path apply."""

    max_current_a: float
    safe_current_a: float


class BrakeAmplifiers(Device):
    """Constant-current amplifiers driving the powder brakes' coils."""

    role = "brakes"

    def __init__(self, brake_count: int, limits: AmplifierLimits,
                 status_max_age_s: float | None = None) -> None:
        super().__init__()
        if status_max_age_s is not None:
            _check_age(self.role, status_max_age_s)
        self.status_max_age_s = status_max_age_s
        if not (math.isfinite(limits.max_current_a) and limits.max_current_a > 0):
            raise ConfigurationError(self.role, "max_current_a", limits.max_current_a, "must be > 0")
        if not (0.0 <= limits.safe_current_a <= limits.max_current_a):
            raise ConfigurationError(self.role, "safe_current_a", limits.safe_current_a,
                                     f"must be in [0, max_current_a = {limits.max_current_a}]")
        self.brake_count = brake_count
        self.limits = limits
        self.status = AmplifierStatus(brake_count)
        self.setpoint_a = [limits.safe_current_a] * brake_count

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
        return st

    def _hold(self) -> None:
        for i in range(self.brake_count):
            self.setpoint_a[i] = self.limits.safe_current_a
        self._write(self.setpoint_a)

    def _on_configure(self) -> None:
        self._hold()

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


def _check_age(role: str, max_age_s: float) -> None:
    if not (isinstance(max_age_s, (int, float)) and math.isfinite(max_age_s) and max_age_s > 0):
        raise ConfigurationError(role, "max_age_s", max_age_s, "must be a positive number")


@dataclass
class RobotIO:
    """The device roles of one robot, as a backend provides them."""

    backend: str
    clock: Clock
    encoders: EncoderBank
    ft_sensor: ForceTorqueSensor
    brakes: BrakeAmplifiers
    # The simulator's ground truth (None on hardware). Tools and tests read it for metrics;
    # the controller never does.
    truth: object = None
    # called after the devices shut down (closing buses and ports the backend opened)
    closers: list = field(default_factory=list)

    @property
    def devices(self) -> tuple[Device, ...]:
        return (self.encoders, self.ft_sensor, self.brakes)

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
