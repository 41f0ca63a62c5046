"""The firmware: it owns the cycle — ``io.read(t)`` → ``controller.update(state, t)`` →
``io.write(command)`` — at a fixed rate, with the state machine, the one fault path, timing
statistics, telemetry and the systemd hooks. The same firmware runs the robot
(``casterbrake run``), the simulator (``casterbrake sim``) and calibration (its procedures
are controllers run in RUNNING, like ros2_control's).

States and transitions (each recorded with its time and reason)::

    BOOT ──► SELFTEST ──► READY ──► RUNNING ──► FAULT ──reset()──► READY
                 │                     │           │
                 └──────► FAULT        └──► STOPPED ◄── stop requested (SIGTERM, duration)

* SELFTEST: every device configures and activates, and over ``selftest_s`` answers with
  fresh samples (these cycles are the loop's own); encoders plausible (no jump); brake
  calibration present. READY=1 to systemd.
* RUNNING: the active controller updates at the loop rate.
* FAULT: any error of any type in a cycle (a HAL error, a non-finite estimate, an encoder
  jump, a bug), or an overrun streak: here, and only here. The brakes ramp
  from their last current to the safe holding current over ``safe_ramp_s`` and hold. Only
  an explicit :meth:`reset` leaves it (it resets the controller, so nothing jumps).
* STOPPED: after a stop request the brakes ramp to the hold, devices deactivate, the loop
  ends.

The loop sleeps to absolute deadlines (``next += period``) on the injected clock, measures
wake-up lateness, compute time and period into fixed-bin histograms, counts overruns and
skips missed cycles (policy ``skip``) or runs them at once (``catch_up``). Nothing in the
cycle allocates arrays, reads configuration or logs synchronously: events go to a queue that
a non-real-time thread (or :meth:`drain_events`) turns into log lines.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import logging
import math
import queue
import threading
import traceback
from collections.abc import Callable
from typing import Any, Protocol

from control import BrakeCurve, RobotParameters
from hal.errors import CorruptData, DeadlineMissed, HalError
from hal.interfaces import LifecycleState, RobotIO, RobotState

from . import log_channels as lc
from .config import FirmwareConfig, brake_curves
from .controller import Command, Controller, Mode, Status
from .fault_store import FaultStore
from .stats import Histogram
from .telemetry import TelemetryRing, TelemetryWriter, compile_recorder, firmware_columns

log = logging.getLogger("casterbrake.firmware")


class State(enum.IntEnum):
    """The firmware's states (telemetry code = the value)."""

    BOOT = 0
    SELFTEST = 1
    READY = 2
    RUNNING = 3
    FAULT = 4
    STOPPED = 5


#: resets taken in any 60 s, at most (issue #23: a process sending SIGHUP in a loop is not
#: a person answering a FAULT)
MAX_RESETS_PER_MINUTE = 3
#: an armed reset waits this long for the reset button's press and release
RESET_ARM_S = 30.0
#: the press that completes it lasts this long (s), as monitored-reset relays ask: shorter
#: is a glitch or a bounce, longer a button stuck or leaned on
RESET_PRESS_S = (0.05, 5.0)

STATE_CODES = {s: int(s) for s in State}
# the names of the State and Mode codes in the telemetry, for the log's /state channel
STATE_NAMES = {int(s): s.name for s in State}
MODE_NAMES = {int(m): m.name for m in Mode}


#: the IMU at the self-test, the robot held: no more yaw rate than a trimmed part's bias and
#: its noise (rad/s), no more specific force than g·sin 15° (the steepest floor modelled) and
#: the part's bias (m/s²)
IMU_REST_RATE_RAD_S = 0.05
IMU_REST_FORCE_M_S2 = 9.80665 * math.sin(math.radians(15.0)) + 0.5


def describe(exc: BaseException) -> str:
    """A fault reason: a HAL error says its device and what happened; anything else is
    named by its type too (it was not expected)."""
    return str(exc) if isinstance(exc, HalError) else f"{type(exc).__name__}: {exc}"


class Recorder(Protocol):
    """Called after every cycle with the cycle's timing (the simulator's truth log)."""

    def record(self, fw: Firmware, wake_s: float, late_us: float, compute_us: float
               ) -> None: ...


class ActiveController(Protocol):
    """What the firmware runs in RUNNING: the robot's :class:`Controller`, or a procedure
    (calibration, verify) built the same way, like ros2_control's controllers."""

    def reset(self, pose: Any = None) -> None: ...

    def update(self, state: RobotState, t: float) -> Command: ...


def controller_parameters(params: RobotParameters, curves: list[BrakeCurve] | None
                          ) -> RobotParameters:
    """The allocation's brake box from the measured brakes: the largest residual torque (no
    brake can go below its own) and the smallest top torque."""
    if not curves:
        return params
    return dataclasses.replace(
        params, brake_residual_torque_nm=max(c.residual_torque_nm for c in curves),
        brake_max_torque_nm=min(c.max_torque_nm for c in curves))


class Firmware:
    """The loop, the state machine and the one fault path around an active controller."""

    def __init__(self, config: FirmwareConfig, io: RobotIO, controller: Controller | None = None,
                 telemetry: bool | None = None, check_ft_identity: bool = True) -> None:
        sc = config.scenario
        self.config = config
        self.check_ft_identity = check_ft_identity
        self.io = io
        self.clock = io.clock
        curves = brake_curves(config)
        self.controller = controller or Controller(controller_parameters(sc.params, curves),
                                                   sc.controller, curves)
        self.active: ActiveController = self.controller
        n = sc.params.caster_count
        self.n = n
        # the HAL applies the calibration once, for every consumer
        cc = sc.controller
        io.encoders.set_calibration(pivot_zero_counts=cc.pivot_zero_counts or None)
        io.encoders.set_max_wheel_rate(cc.max_wheel_rate_rad_s)
        io.encoders.set_max_pivot_rate(cc.max_pivot_rate_rad_s)
        io.ft_sensor.set_calibration(bias=cc.ft_bias, mount_yaw_rad=cc.ft_mount_yaw_rad)
        self.period_s = 1.0 / config.loop.rate_hz
        self.state = State.BOOT
        self.fault_reason: str | None = None
        self.fault_error: BaseException | None = None
        self.transitions: list[tuple[float, str, str, str]] = []
        self._started_at = self.clock.now()
        self.robot_id = ""
        self.events: queue.SimpleQueue[tuple] = queue.SimpleQueue()
        # timing statistics
        self.lateness = Histogram()
        self.compute = Histogram()
        self.period = Histogram()
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0
        self.overrun_streak = 0
        self._last_warning = -math.inf
        self._suppressed = 0
        # safe ramp
        limits = io.brakes.limits
        self.safe_current_a = (config.safety.safe_current_a if config.safety.safe_current_a
                               is not None else limits.safe_current_a)
        self.safe_current_a = min(self.safe_current_a, limits.max_current_a)
        ramp = config.safety.safe_ramp_s
        # the ramp is a function of the time since it began, not of cycles: a loop slowed to
        # 250 Hz (a CAN storm) still reaches the hold by safe_ramp_s
        self.ramp_rate_a_per_s = limits.max_current_a / ramp if ramp > 0 else math.inf
        # what was written last (the ramp starts from it); the amplifiers start at the hold
        self.command_a = [limits.safe_current_a] * n
        self._ramp_from = [limits.safe_current_a] * n
        self._ramp_since: float | None = None     # when the ramp began (None: not ramping)
        self._selftest_end = math.inf
        self._selftest_first: list[float] | None = None
        # stop requests (signal handlers set it; the loop reads it)
        self._stop_requested = False
        self._reset_requested = False
        self._resetting = False      # a reset's self-test is running
        # the last resets taken, oldest first
        self._reset_times: collections.deque[float] = collections.deque(
            maxlen=MAX_RESETS_PER_MINUTE)
        # a reset on the robot: armed by the request, completed by the reset button
        # (unresolved, None, as in a config built in code: the robot's way, the button)
        self._needs_button = config.safety.software_reset is not True
        self._reset_armed_until = -math.inf
        self._button_was_down = False
        self._button_down_since = math.inf
        self._fault_since = -math.inf
        # the restart interlock: a FAULT persisted by an earlier process
        self.fault_store = FaultStore(config.state_file) if config.state_file else None
        self.persisted_fault = self.fault_store.load() if self.fault_store else None
        self._stopping = False
        self._observing = False      # the controller has run: its estimator follows on
        # telemetry
        use = config.telemetry.enabled if telemetry is None else telemetry
        self.ring = TelemetryRing(firmware_columns(n), config.telemetry.capacity) if use else None
        self._record = compile_recorder(self.ring.columns) if self.ring is not None else None
        self.writer: TelemetryWriter | None = None
        self.recorder: Recorder | None = None

    # ------------------------------------------------------------------ control
    def request_stop(self) -> None:
        """Ask the loop to stop at the end of the cycle (safe from a signal handler)."""
        self._stop_requested = True

    @property
    def stopping(self) -> bool:
        """A stop was requested or the duration is over: the brakes ramp to the hold."""
        return self._stopping or self._stop_requested

    def request_reset(self) -> bool:
        """A person's explicit reset (SIGHUP, ``casterbrake reset``, ``systemctl reload``).
        Taken only while in FAULT: the next cycle sets the devices up again and runs the
        self-test, and only its passing leaves FAULT. At any other time it is logged and
        ignored (returns False): a reset cannot be stored up for a FAULT to come. Safe from
        a signal handler."""
        if self.state is State.FAULT and not self._stopping and not self._stop_requested:
            now = self.clock.now()
            if self._reset_requested or self._reset_armed_until > now:
                # already asked for, or armed and waiting for the button: not another (a
                # press in progress is kept, and the minute's count is not spent again)
                return True
            held = now - self._fault_since
            if held < self.config.safety.reset_min_fault_s:
                # a reset that lands as the FAULT begins was not made in answer to it
                self.events.put(("warning", f"reset ignored: the FAULT is {held * 1e3:.0f} ms "
                                            f"old (a reset counts after "
                                            f"{self.config.safety.reset_min_fault_s:g} s)"))
                return False
            recent = self._reset_times
            if len(recent) == MAX_RESETS_PER_MINUTE and now - recent[0] < 60.0:
                # a person resets now and then; a process that resets in a loop is not one
                self.events.put(("warning", f"reset ignored: {len(recent)} resets in the last "
                                            f"{now - recent[0]:.0f} s (at most "
                                            f"{MAX_RESETS_PER_MINUTE} a minute)"))
                return False
            recent.append(now)                    # (the oldest of more drops out)
            if self._needs_button:
                # on the robot the request only arms the reset: a person completes it by
                # pressing and releasing the I/O node's reset button (ISO 13849-1's manual
                # reset, at the release), a press begun after this
                button = self.io.reset_button
                if button is None:
                    self.events.put(("warning", "reset ignored: it needs the reset button, "
                                                "and this robot has none"))
                    return False
                self._reset_armed_until = now + RESET_ARM_S
                self._button_was_down = bool(button.sample.pressed)
                self._button_down_since = math.inf
                self.events.put(("warning", f"reset armed: press and release the reset button "
                                            f"within {RESET_ARM_S:g} s"))
                return True
            self._reset_requested = True
            return True
        self.events.put(("warning", f"reset ignored: the firmware is {self.state.name}, "
                                    "not in FAULT"))
        return False

    def _transition(self, new: State, reason: str) -> None:
        old = self.state
        self.state = new
        record = (self.clock.now(), old.name, new.name, reason)
        self.transitions.append(record)
        self.events.put(("transition",) + record)

    @property
    def mode(self) -> Mode:
        """What steers the robot this cycle: the controller's mode, or FAULT (the hold)."""
        return Mode.FAULT if self.state is State.FAULT else self.controller.report.mode

    def _enter_fault(self, reason: str, exc: BaseException | None = None,
                     persist: bool = True) -> None:
        self.fault_reason = reason
        self.fault_error = exc
        self._reset_requested = False        # only a reset made in this FAULT counts
        self._reset_armed_until = -math.inf
        self._resetting = False
        self._fault_since = self.clock.now()
        if persist and self.fault_store is not None:
            # before anything else of this cycle: a process that dies from here on must
            # come up in FAULT again (a slow disk delays the ramp, and the I/O node's own
            # watchdog then holds the brakes: safe either way)
            try:
                self.fault_store.save_fault(reason)
            except Exception as store_exc:  # noqa: BLE001 - the fault path must not throw
                self.events.put(("warning", f"cannot persist the FAULT to "
                                            f"{self.fault_store.path}: {store_exc}"))
        if isinstance(exc, HalError):
            for device in self.io.devices:
                if exc.device == device.role:
                    device.last_error = exc
            for transport in self.io.transports:
                if exc.device == transport.role:
                    transport.last_error = exc
        if exc is not None and not isinstance(exc, HalError):
            # not a device's report: a bug or an unexpected condition; keep the traceback
            self.events.put(("traceback", "".join(traceback.format_exception(exc))))
        self._transition(State.FAULT, reason)

    # --------------------------------------------------------------- start-up
    def _start(self) -> bool:
        """BOOT → SELFTEST: open and activate every device, check the calibration fits the
        amplifiers. The cycles of the self-test then run in the loop."""
        self._transition(State.SELFTEST, "boot")
        io = self.io
        try:
            # Bring the world up to the clock (a real-time simulation falls behind while
            # start-up runs; on hardware and in simulated time this returns at once).
            self.clock.sleep_until(self.clock.now())
            io.configure()
            self._check_ft_identity()
            io.activate()
            if self.persisted_fault is not None:
                # the interlock: the FAULT an earlier process was in (or an unreadable
                # state file) holds until a person resets it
                reason, when = self.persisted_fault
                self._enter_fault(f"FAULT from before the restart ({when}): {reason}",
                                  persist=False)
                return False
            self._static_checks()
            if self.fault_store is not None:
                # armed: from here on a process that ends without a clean stop (a crash, a
                # kill, a power loss) leaves the file saying so, and the next one comes up
                # in FAULT; a robot whose interlock cannot be written does not run
                self.fault_store.arm()
        except Exception as exc:  # noqa: BLE001 - every error ends in FAULT
            self._enter_fault(f"selftest: {exc}", exc)
            return False
        self._selftest_end = self.clock.now() + self.config.safety.selftest_s
        self._selftest_first = None
        self.controller.forget_held()
        return True

    def _static_checks(self) -> None:
        """What every self-test checks besides fresh samples, at boot and at each reset:
        the brake calibration is there and within the amplifiers' current limit; the hold
        current holds (at least half the brakes' rated current); a robot whose file says
        it has an IMU has one on this backend (the cross-checks are not quietly off)."""
        if self.config.scenario.params.imu and self.io.imu is None:
            raise HalError("imu", f"the robot file says it has an IMU, the "
                                  f"{self.io.backend!r} backend gives none")
        if not all(c.torque_nm for c in self.controller.curves):
            raise HalError("brakes", "no brake calibration")
        top = self.io.brakes.limits.max_current_a
        for i, c in enumerate(self.controller.curves):
            if c.max_current_a > top * 1.001:
                raise HalError("brakes", f"brake {i}'s calibration table goes to "
                                         f"{c.max_current_a:.3f} A, the amplifiers stop at "
                                         f"{top:.3f} A: calibrate with this configuration")
        rated = self.config.scenario.params.brake_rated_current_a
        if self.safe_current_a < 0.5 * rated - 1e-9:
            raise HalError("brakes", f"the hold is {self.safe_current_a:.4f} A (the amplifiers' "
                                     f"limit {top:.4f} A): under half the brakes' rated "
                                     f"{rated:.3f} A, it would not hold the robot")

    def _check_ft_identity(self) -> None:
        """The F/T bias in use was measured on this sensor: the serial number and firmware
        it reported at configure must be those the calibration file recorded (another
        sensor, or new firmware with other gauge calibration, has another bias). Off for
        the step that measures the bias anew (``calibrate ft-bias``)."""
        cal = self.config.calibration
        identity = self.io.ft_sensor.identity
        if not self.check_ft_identity or cal is None or cal.ft_bias is None:
            return
        if not cal.ft_sensor_serial:
            text = (f"the calibration's F/T bias names no sensor (measured "
                    f"{cal.ft_bias_date or 'on an unknown date'}): run `casterbrake calibrate "
                    "ft-bias` to record it")
            if self.io.truth is None:          # the robot: the bias may be another sensor's
                raise HalError("ft_sensor", text)
            self.events.put(("warning", text))
            return
        if identity is None:
            raise HalError("ft_sensor", f"the sensor does not report its serial number, the "
                                        f"calibration's F/T bias was measured on S/N "
                                        f"{cal.ft_sensor_serial}")
        _, serial, firmware = identity
        if (serial, firmware) != (cal.ft_sensor_serial, cal.ft_sensor_firmware):
            raise HalError("ft_sensor", f"this sensor is S/N {serial}, firmware {firmware}; the "
                                        f"calibration's F/T bias was measured on S/N "
                                        f"{cal.ft_sensor_serial}, firmware "
                                        f"{cal.ft_sensor_firmware}: run `casterbrake "
                                        "calibrate ft-bias`")

    def _selftest_cycle(self, state: RobotState, now: float) -> None:
        """SELFTEST, one cycle: every device answered with a fresh sample (``read`` raised
        otherwise); the brakes hold (the setpoint stream feeds the I/O node's watchdog);
        at the end the wheels may have rolled, but not faster than the wheel-rate limit."""
        self.io.brakes.hold()
        if self._resetting and self._observing:
            # the robot held through the reset's reset_clear_s may still creep (a slope):
            # the estimator follows it, so RUNNING starts from where the robot is
            self.controller.observe(state, now)
        # the held robot's IMU: the cross-checks' floor gravity and gyro bias
        self.controller.held(state)
        wheels = state.joints.wheel_angle_rad
        if self._selftest_first is None:
            self._selftest_first = list(wheels)
        if now < self._selftest_end:
            return
        limit = (self.io.encoders.max_wheel_rate_rad_s
                 * (self.config.safety.selftest_s + 0.01))
        for i, (a, b) in enumerate(zip(self._selftest_first, wheels, strict=True)):
            if abs(b - a) > limit:
                raise HalError("encoders", f"wheel {i} turned {abs(b - a):.2f} rad during "
                                           f"the self-test (limit {limit:.2f} rad)")
        self._check_ft_zero(state)
        self._check_imu_at_rest(state)
        button = self.io.reset_button
        if button is not None and button.state is LifecycleState.ACTIVE and \
                button.read(now).pressed:
            raise HalError("reset_button", "held down at the self-test: stuck, or wired "
                                           "inverted (it must read released at rest)")
        cal = self.config.calibration
        self._transition(State.READY, "selftest passed (calibration: " + (
            f"{self.config.calibration_file}, updated {cal.updated}" if cal is not None
            else "none, nominal linear brake curve") + ")")
        if self._resetting:
            # a reset's self-test passed: the FAULT is over, on disk too
            self._resetting = False
            self.fault_reason = None
            self.fault_error = None
            self.persisted_fault = None
            if self.fault_store is not None:
                self.fault_store.arm()        # (running again: armed, not "ok")
            # from the pose the estimator followed through the FAULT: nothing jumps
            self._go_running("start after reset", tuple(self.controller.report.pose))

    def _check_ft_zero(self, state: RobotState) -> None:
        """With the grip switch open no hand is on the handle: the F/T sensor, its
        calibrated bias removed, must read near zero across it (issue #23: a sealed
        calibration with a bias 30 N off was taken, and hands-off never engaged). A grip
        held at the self-test leaves the check to the controller's, once released; with no
        bias configured (a simulated robot before `calibrate ft-bias`) there is nothing to
        compare."""
        grip = state.grip
        if grip is None or grip.closed or not self.check_ft_identity:
            # (``calibrate ft-bias`` measures the bias anew: the old one is what it replaces)
            return
        cal = self.config.calibration
        if not ((cal is not None and cal.ft_bias is not None)
                or any(self.config.scenario.controller.ft_bias)):
            return          # no bias to check: the sensor's own offset, before calibration
        f = state.wrench.force_n
        value = math.hypot(f[0], f[1])
        band = self.config.scenario.controller.grip_open_force_n
        if not value <= band:
            raise CorruptData("ft_sensor", f"reads {value:.1f} N across the handle with the "
                                           f"grip switch open (at most {band:g} N): the "
                                           "calibration's F/T bias is not this sensor's zero, "
                                           "or the sensor drifts (`casterbrake calibrate "
                                           "ft-bias`)")

    def _check_imu_at_rest(self, state: RobotState) -> None:
        """The robot is held through the self-test: the IMU must read no turn (a gyro bias
        beyond what a trimmed part has, or its z axis not vertical) and no more specific
        force than the steepest floor's gravity and the part's bias (a wrong axis, a g-scale
        error). The cross-checks start from this reading (firmware_py/motion_check.py)."""
        imu = state.imu
        if imu is None:
            return
        gyro = imu.gyro_z_rad_s
        force = math.hypot(imu.accel_m_s2[0], imu.accel_m_s2[1])
        mean = self.controller.motion.held_mean()
        if mean is not None:
            # (the mean is what the cross-checks start from: the larger of the two counts)
            gyro = gyro if abs(gyro) > abs(mean[0]) else mean[0]
            force = force if force > mean[1] else mean[1]
        if not abs(gyro) <= IMU_REST_RATE_RAD_S:
            raise HalError("imu", f"reads {gyro:.3f} rad/s with the robot held (at most "
                                  f"{IMU_REST_RATE_RAD_S:g}): a gyro bias beyond the part's, "
                                  "or its axes not the body's")
        if not force <= IMU_REST_FORCE_M_S2:
            raise HalError("imu", f"reads {force:.2f} m/s² along the floor with the robot held "
                                  f"(at most {IMU_REST_FORCE_M_S2:.2f}: the steepest floor's "
                                  "gravity and the part's bias): its axes not the body's, or "
                                  "a wrong scale")

    def selftest(self) -> bool:
        """BOOT → SELFTEST → READY (True), or FAULT with the reason (False). The self-test's
        cycles are the loop's own (same read, same fault path); not real-time critical."""
        if self.state is State.BOOT and self._start():
            self._loop(None, None, until_selftest=True)
        return self.state is State.READY

    # --------------------------------------------------------------------- loop
    def run(self, duration_s: float | None = None,
            on_cycle: Callable[[Firmware], None] | None = None,
            controller: ActiveController | None = None) -> State:
        """Self-test (if not done), then the loop until a stop request, ``duration_s``, the
        active controller finishing, or forever. ``controller`` replaces the robot's
        controller for this run (a calibration procedure). ``on_cycle(firmware)`` (tests,
        the simulator's recorder) is called after each cycle."""
        if controller is not None:
            self.active = controller
        if self.state is State.BOOT:
            self.selftest()
        # (the log's folder and first files are made before the robot runs, not in the
        # first RUNNING cycles)
        if self.ring is not None and self.writer is None:
            try:
                self.writer = self._make_writer()
                self.writer.start()
            except Exception as exc:  # noqa: BLE001 - a log never stops the robot
                self.writer = None
                self.events.put(("warning", f"telemetry: no log ({describe(exc)})"))
            if self.writer is not None and self.writer.errors:
                # a log that cannot be written never stops the robot: said, counted, on
                self.events.put(("warning", f"telemetry: cannot write "
                                            f"{self.config.telemetry.folder} "
                                            f"({self.writer.last_error}); running without "
                                            "a log"))
        if self.state is State.READY:
            self._go_running("start")
        try:
            self._loop(duration_s, on_cycle)
        except BaseException as exc:
            # Something outside the cycle's own fault path (a hook, KeyboardInterrupt, a bug
            # in the loop itself): the brakes hold outright before anything propagates.
            self._emergency_hold(exc)
            raise
        self._finish()
        return self.state

    def _make_writer(self) -> Any:
        """The run's MCAP log and, if configured, its live stream (both off the loop's
        thread; see firmware_py/telemetry.py and firmware_py/live.py)."""
        import time as wall

        from .config import robot_id
        from .run_log import RunLog
        tc = self.config.telemetry
        self.robot_id = robot_id(tc.robot_id)
        ring = self.ring
        assert ring is not None
        columns = [c.name for c in ring.columns]
        units = [c.unit for c in ring.columns]
        # the wall clock at the injected clock's zero (once, before the loop runs)
        epoch_offset_ns = wall.time_ns() - int(round(self.clock.now() * 1e9))
        # the log's arguments: for RunLog / LiveServer here, or as JSON for the log process
        run_log: dict[str, Any] = {
            "columns": columns, "units": units, "robot_id": self.robot_id,
            "epoch_offset_ns": epoch_offset_ns, "state_names": STATE_NAMES,
            "mode_names": MODE_NAMES, "pose_rate_hz": tc.pose_rate_hz,
            "state_rate_hz": tc.state_rate_hz,
            "metadata": {"config": self.config.source, "backend": self.config.scenario.backend,
                         "rate_hz": str(self.config.loop.rate_hz)}}
        files: dict[str, Any] = {
            "folder": tc.folder, "segment_bytes": int(tc.segment_mb * (1 << 20)),
            "retention_bytes": int(tc.retention_mb * (1 << 20))}
        live: dict[str, Any] | None = {
            "path": tc.live_socket, "robot_id": self.robot_id, "columns": columns,
            "units": units, "epoch_offset_ns": epoch_offset_ns,
            "rate_hz": self.config.loop.rate_hz} if tc.live_socket else None
        if tc.writer == "process":
            # the encoding and the stream in a process of their own, off this interpreter
            # (firmware_py/log_process.py says why)
            from .log_process import LogForwarder
            return LogForwarder(ring, {"run_log": run_log, "files": files, "live": live,
                                       "capacity": tc.capacity},
                                transitions=self.transitions, status=self.live_status,
                                events=self.events)
        from .live import LiveServer
        return TelemetryWriter(ring, files["folder"], RunLog(**run_log),
                               segment_bytes=files["segment_bytes"],
                               retention_bytes=files["retention_bytes"],
                               transitions=self.transitions,
                               live=LiveServer(**live) if live else None,
                               status=self.live_status)

    def live_status(self) -> dict[str, Any]:
        """The status the live stream and the fleet table show (non-real-time side: reads
        the loop's statistics as they stand)."""
        r = self.controller.report
        now = self.clock.now()
        last = self.transitions[-1] if self.transitions else None
        return {"robot_id": self.robot_id, "state": self.state.name,
                "mode": self.mode.name, "fault": self.fault_reason,
                "speed_m_s": round(float(r.twist[0]), 4),
                "uptime_s": round(now - self._started_at, 3),
                "loop_p99_us": round(self.lateness.percentile(0.99), 1),
                "compute_p99_us": round(self.compute.percentile(0.99), 1),
                "overruns": self.overruns, "cycles": self.cycles,
                "last_event": None if last is None else f"{last[1]} -> {last[2]}: {last[3]}",
                "telemetry_dropped": self.ring.dropped if self.ring is not None else 0}

    def _emergency_hold(self, exc: BaseException) -> None:
        try:
            self.io.brakes.hold()
        except Exception:  # noqa: BLE001
            pass
        for i in range(self.n):
            self.command_a[i] = self.safe_current_a
        self._ramp_since = None
        if self.state is not State.FAULT:
            try:
                self._enter_fault(f"loop ended by {describe(exc)}", exc)
            except Exception:  # noqa: BLE001
                pass

    def _loop(self, duration_s: float | None, on_cycle, until_selftest: bool = False) -> None:
        clock = self.clock
        period = self.period_s
        start = clock.now()
        end = math.inf if duration_s is None else start + duration_s
        deadline = start + period
        last_wake = start
        policy_skip = self.config.loop.overrun_policy == "skip"
        streak_limit = self.config.loop.overrun_fault_streak
        max_gap = self.config.safety.max_cycle_gap_s
        ring = self._record is not None
        while True:
            clock.sleep_until(deadline)
            wake = clock.now()
            lateness_us = (wake - deadline) * 1e6
            self.lateness.add(lateness_us)
            gap = wake - last_wake
            self.period.add(gap * 1e6)
            last_wake = wake
            if gap > max_gap and self.state is State.RUNNING and not self._stopping:
                # one long stall is a fault of its own (the overrun streak needs many)
                error = DeadlineMissed("clock", f"cycle gap: {gap * 1e3:.1f} ms since the "
                                                f"previous cycle (limit {max_gap * 1e3:.0f} ms)")
                self._enter_fault(str(error), error)
            if not self._stopping and (self._stop_requested or wake >= end):
                self._stopping = True
                self.events.put(("stopping", wake))
            done_stopping = self._cycle(wake)
            done = clock.now()
            compute_us = (done - wake) * 1e6
            self.compute.add(compute_us)
            if ring:
                self._log(wake, lateness_us, compute_us)
            if self.recorder is not None:
                self.recorder.record(self, wake, lateness_us, compute_us)
            self.cycles += 1
            if on_cycle is not None:
                on_cycle(self)
            if done_stopping:
                return
            if until_selftest and self.state is not State.SELFTEST:
                return
            # ---- next deadline
            deadline += period
            if done > deadline:
                self.overruns += 1
                self.overrun_streak += 1
                if done - self._last_warning >= self.config.loop.warn_interval_s:
                    self.events.put(("overrun", done, self.overruns, self._suppressed))
                    self._last_warning = done
                    self._suppressed = 0
                else:
                    self._suppressed += 1
                if policy_skip:
                    missed = int((done - deadline) / period) + 1
                    self.skipped += missed
                    deadline += missed * period
                if self.overrun_streak >= streak_limit and self.state is State.RUNNING:
                    error = DeadlineMissed("clock", f"overrun streak: {self.overrun_streak} "
                                                    "cycles late in a row")
                    self._enter_fault(str(error), error)
            else:
                self.overrun_streak = 0

    def _cycle(self, wake: float) -> bool:
        """One cycle: read every device once → the active controller's update → write its
        currents. Any error of any type → FAULT, and from then on the ramp to the hold.
        Returns True when a stop has finished ramping."""
        io = self.io
        state = self.state
        if not self._stopping:
            if state is State.RUNNING:
                try:
                    robot = io.read(wake)
                    command = self.active.update(robot, wake)
                    currents = command.current_a
                    io.write(currents)
                    out = self.command_a
                    for i in range(self.n):
                        out[i] = currents[i]
                    self._ramp_since = None          # a ramp starts from this command
                    if command.status is Status.FINISHED:
                        self.request_stop()
                    return False
                except Exception as exc:  # noqa: BLE001 - every error ends in FAULT
                    self._enter_fault(describe(exc), exc)
            elif state is State.SELFTEST:
                try:
                    self._selftest_cycle(io.read(wake), wake)
                    return False
                except Exception as exc:  # noqa: BLE001
                    self._enter_fault(f"selftest: {exc}", exc)
            elif self.state is State.FAULT and self._reset_requested:
                self._reset_requested = False
                self._do_reset()
                return False
            elif self.state is State.FAULT and self._reset_armed_until >= wake:
                self._watch_reset_button(wake)
        # FAULT, READY, or stopping: the devices are still read (their queues must not fill
        # up while the robot holds, and a reset starts from fresh samples); errors here are
        # the fault already being handled
        self._drain_inputs(wake)
        return self._ramp_to_hold(wake) and self._stopping

    def _go_running(self, reason: str, pose: tuple[float, ...] | None = None) -> None:
        try:
            if pose is None:
                self.active.reset()
            else:
                self.active.reset(pose)
        except Exception as exc:  # noqa: BLE001 - every error ends in FAULT
            self._enter_fault(f"controller reset: {describe(exc)}", exc)
            return
        self._observing = True
        self._transition(State.RUNNING, reason)

    def _watch_reset_button(self, now: float) -> None:
        """An armed reset, each FAULT cycle: a press of the reset button begun after the
        arming and lasting ``RESET_PRESS_S`` (a glitch or a bounce is no person; a button
        held for minutes is stuck), then its release, completes it. A button that could not
        be set up at the FAULT (a device failing before it at boot) is set up here; one
        that cannot be read completes nothing."""
        button = self.io.reset_button
        if button is None:
            return
        if button.state is not LifecycleState.ACTIVE:
            try:
                if button.state is not LifecycleState.INACTIVE:
                    button.configure()
                button.activate()
                button.read(now)
            except Exception:  # noqa: BLE001 - a button that cannot come up resets nothing
                return
            self._button_was_down = button.sample.pressed   # (a press begins after this)
        down = button.sample.pressed
        if down and not self._button_was_down:
            self._button_down_since = now
        elif not down and self._button_was_down and self._button_down_since != math.inf:
            # (a press begun before the arming has no start here, and counts for nothing)
            held = now - self._button_down_since
            self._button_down_since = math.inf
            if RESET_PRESS_S[0] <= held <= RESET_PRESS_S[1]:
                self._reset_armed_until = -math.inf
                self._reset_requested = True       # taken next cycle
            else:
                self.events.put(("warning", f"reset button held {held:.2f} s: a press of "
                                            f"{RESET_PRESS_S[0]:g}–{RESET_PRESS_S[1]:g} s "
                                            "completes the reset"))
        self._button_was_down = down

    def _drain_inputs(self, now: float) -> None:
        """Outside RUNNING every device is still read (queues drained, fresh samples for a
        reset), and while the encoders answer the controller's estimator keeps following
        the robot (:meth:`Controller.observe`): the odometry counts what the robot rolls
        while the brakes ramp and hold. Errors here are the fault already being handled."""
        io = self.io
        try:
            for t in io.transports:
                t.poll(now)
        except Exception:  # noqa: BLE001
            pass
        joints_ok = False
        for device in io.inputs:
            if device.state is LifecycleState.ACTIVE:
                try:
                    device.read(now)
                    if device is io.encoders:
                        joints_ok = True
                except Exception:  # noqa: BLE001
                    pass
        if joints_ok and self._observing:
            try:
                self.controller.observe(io.state, now)
            except Exception:  # noqa: BLE001
                pass

    def _ramp_to_hold(self, now: float) -> bool:
        """The ramp from the command written last to the safe current, at
        ``max_current_a / safe_ramp_s``, as a function of the time since it began (the
        first call after a command); True when there. If the amplifiers cannot take
        setpoints any more, tell them to hold outright."""
        cmd = self.command_a
        start = self._ramp_from
        if self._ramp_since is None:
            self._ramp_since = now
            for i in range(self.n):
                start[i] = cmd[i]
        rate = self.ramp_rate_a_per_s
        # (never negative: a clock read earlier than the ramp's start must not turn it back)
        elapsed = max(0.0, now - self._ramp_since)
        reach = math.inf if rate == math.inf else rate * elapsed
        # in FAULT the brakes only ever rise to the hold: a brake braking harder than the
        # hold when the FAULT came (hands-off, the stop rule) keeps it, as the robot may be
        # rolling still (a stop in FAULT too); a stop outside FAULT ramps to the hold
        # (not for a fault of the amplifiers themselves: over-current or over-temperature
        # is not cured by keeping the current that caused it)
        error = self.fault_error
        faulted = self.state is State.FAULT and not (
            isinstance(error, HalError) and error.device == self.io.brakes.role)
        done = True
        for i in range(self.n):
            c = start[i]
            target = self.safe_current_a
            if faulted and c > target:
                target = c
            if c < target - reach:
                c += reach
                done = False
            elif c > target + reach:
                c -= reach
                done = False
            else:
                c = target
            cmd[i] = c
        try:
            if self.io.brakes.state is LifecycleState.ACTIVE:
                self.io.brakes.write(cmd)
            else:
                self.io.brakes.hold()
        except Exception:  # noqa: BLE001
            try:
                self.io.brakes.hold()
            except Exception:  # noqa: BLE001
                pass
        return done

    def _do_reset(self) -> None:
        """FAULT → SELFTEST (devices set up again) → READY → RUNNING, the controller
        reset to the pose its estimator followed through the FAULT (nothing jumps)."""
        try:
            ft = self.io.ft_sensor
            error = self.fault_error
            if (isinstance(error, HalError) and error.device == ft.role
                    and ft.state is LifecycleState.ACTIVE):
                # the F/T sensor failed: set it up again, its identity read anew (it may
                # have been swapped while the robot held; the I/O node's watchdog holds the
                # brakes meanwhile)
                ft.deactivate()
                ft.configure()
            for d in self.io.devices:
                # (a device whose setup failed at boot is still unconfigured: set it up now)
                if d.state is LifecycleState.ERROR or d.state is LifecycleState.UNCONFIGURED:
                    d.configure()
                if d is ft and d.state is LifecycleState.INACTIVE:
                    self._check_ft_identity()
                if d.state is LifecycleState.INACTIVE:
                    d.activate()
                elif d.state is LifecycleState.ACTIVE and d is self.io.encoders:
                    d.deactivate()
                    d.activate()
            # the boot self-test's checks too: a reset cannot clear a FAULT whose cause
            # (a calibration beyond the amplifiers, a hold that does not hold) is still there
            self._static_checks()
        except Exception as exc:  # noqa: BLE001 - every error ends in FAULT
            self._enter_fault(f"reset failed: {describe(exc)}", exc)
            return
        self.overrun_streak = 0
        # FAULT → SELFTEST: the reset's self-test cycles run in the loop; only their passing
        # leaves FAULT (_selftest_cycle), a failure is a FAULT again
        # the reset's self-test lasts reset_clear_s: the cause must stay away that long
        safety = self.config.safety
        self._selftest_end = self.clock.now() + max(safety.selftest_s, safety.reset_clear_s)
        self._selftest_first = None
        self.controller.forget_held()
        self._resetting = True
        self._transition(State.SELFTEST, "reset (by a person)")

    def _log(self, wake_s: float, lateness_us: float, compute_us: float) -> None:
        # t_s is the cycle's wake time, not the controller's sample time: in FAULT the
        # controller no longer updates and its report is frozen, but the log must go on
        # showing every cycle of the ramp and the hold.
        ring = self.ring
        base = ring.slot()  # type: ignore[union-attr]
        if base < 0:
            return
        self._record(ring.buffer, base, self, self.controller.report,  # type: ignore[misc,union-attr]
                     wake_s, lateness_us, compute_us, None)
        ring.commit()  # type: ignore[union-attr]

    def _finish(self) -> None:
        self._transition(State.STOPPED, "stop requested" if self._stop_requested else "duration")
        if self.fault_store is not None and self.fault_reason is None:
            # a clean stop: the next start need not come up in FAULT (after a FAULT the
            # file keeps it)
            try:
                self.fault_store.clear()
            except Exception as exc:  # noqa: BLE001 - the next start comes up in FAULT
                self.events.put(("warning", f"cannot clear {self.fault_store.path}: {exc}"))
        try:
            self.io.deactivate()
        except Exception:  # noqa: BLE001
            pass
        if self.writer is not None:
            self.writer.stop(summary={"state": self.state.name, "cycles": self.cycles,
                                      "overruns": self.overruns,
                                      "fault": self.fault_reason or "",
                                      "lateness_p99_us": self.lateness.percentile(0.99),
                                      "compute_p99_us": self.compute.percentile(0.99)})

    # ----------------------------------------------------------------- reporting
    def status(self) -> str:
        """One line: state, speed, timing (systemd STATUS= and the live status line)."""
        r = self.controller.report
        lat = self.lateness
        comp = self.compute
        text = (f"{self.state.name} v={r.twist[0]:+.2f}m/s mode={self.mode.name.lower()} "
                f"late p99={lat.percentile(0.99):.0f}us max={lat.maximum:.0f}us "
                f"compute p99={comp.percentile(0.99):.0f}us overruns={self.overruns}")
        if self.fault_reason:
            text += f" fault: {self.fault_reason}"
        if self.ring is not None and self.ring.dropped:
            text += f" telemetry dropped={self.ring.dropped}"
        return text

    def summary(self) -> dict:
        return {
            "state": self.state.name, "cycles": self.cycles, "overruns": self.overruns,
            "skipped": self.skipped, "fault": self.fault_reason,
            "lateness_us": self.lateness.summary(), "compute_us": self.compute.summary(),
            "period_us": self.period.summary(),
            "telemetry": None if self.ring is None else {
                "recorded": self.ring.head, "dropped_in_loop": self.ring.dropped,
                "written": self.writer.written if self.writer else 0,
                "lost_on_disk": self.writer.lost_on_disk if self.writer else 0,
                "disk_errors": self.writer.errors if self.writer else 0,
                "segments": self.writer.segments if self.writer else 0,
                "folder": str(self.writer.folder) if self.writer else None,
                "live": (self.writer.live.diagnostics()
                         if self.writer and self.writer.live else None)},
            "transitions": [list(t) for t in self.transitions],
            "devices": {**{d.role: d.diagnostics() for d in self.io.devices},
                        **{t.role: t.diagnostics() for t in self.io.transports}},
        }

    def drain_events(self) -> None:
        """Turn queued loop events into log lines (non-real-time side)."""
        while True:
            try:
                event = self.events.get_nowait()
            except queue.Empty:
                return
            kind = event[0]
            writer = self.writer
            if kind == "transition":
                _, t, old, new, reason = event
                level = logging.WARNING if new == "FAULT" else logging.INFO
                log.log(level, "t=%.3f %s -> %s: %s", t, old, new, reason)
                # (the log's writer reads transitions from self.transitions itself)
            elif kind == "overrun":
                _, t, total, suppressed = event
                log.warning("t=%.3f loop overrun (total %d, %d more since last warning)",
                            t, total, suppressed)
                if writer is not None:
                    writer.note(t, lc.WARNING, f"loop overrun (total {total}, {suppressed} more "
                                      "since the last warning)")
            elif kind == "traceback":
                log.error("the fault's traceback:\n%s", event[1])
                if writer is not None:
                    writer.note(self.clock.now(), lc.ERROR, "the fault's traceback:\n" + event[1])
            elif kind == "stopping":
                log.info("t=%.3f stopping: ramping the brakes to the safe hold", event[1])
                if writer is not None:
                    writer.note(event[1], lc.INFO, "stopping: ramping the brakes to the safe hold")
            elif kind == "warning":
                log.warning("%s", event[1])
                if writer is not None:
                    writer.note(self.clock.now(), lc.WARNING, event[1])


class EventLogger:
    """Drains a firmware's events to the log from a background thread."""

    def __init__(self, firmware: Firmware, interval_s: float = 0.1) -> None:
        self.firmware = firmware
        self.interval_s = interval_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="event-log", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.firmware.drain_events()

    def _run(self) -> None:
        from firmware_py.realtime import demote_current_thread
        demote_current_thread()
        while not self._stop.wait(self.interval_s):
            self.firmware.drain_events()
