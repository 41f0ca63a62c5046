"""The firmware: a fixed-rate loop around :meth:`Controller.step`, a state machine with safe
states, watchdogs, timing statistics, telemetry and the systemd hooks.

States and transitions (each recorded with its time and reason)::

    BOOT ──► SELFTEST ──► READY ──► RUNNING ──► FAULT ──reset()──► READY
                 │                     │           │
                 └──────► FAULT        └──► STOPPED ◄── stop requested (SIGTERM, duration)

* SELFTEST: every device configures and activates, and over ``selftest_s`` answers with
  fresh samples; encoders plausible (no jump); brake calibration present. READY=1 to systemd.
* RUNNING: the controller steps at the loop rate.
* FAULT: any HAL error, non-finite value, encoder jump or overrun streak. The brakes ramp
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

import dataclasses

import enum
import logging
import math
import queue
import threading

from hal.errors import HalError
from hal.interfaces import LifecycleState, RobotIO

from .config import FirmwareConfig, brake_curves
from .controller import MODE_FAULT, Controller
from .stats import Histogram
from .telemetry import TelemetryRing, TelemetryWriter

log = logging.getLogger("casterbrake.firmware")


class State(enum.Enum):
    BOOT = "BOOT"
    SELFTEST = "SELFTEST"
    READY = "READY"
    RUNNING = "RUNNING"
    FAULT = "FAULT"
    STOPPED = "STOPPED"


STATE_CODES = {s: k for k, s in enumerate(State)}

TELEMETRY_COLUMNS = [
    "t_s", "state", "mode", "x_m", "y_m", "heading_rad", "p_x_m", "p_y_m", "vx_m_s", "vy_m_s",
    "wz_rad_s", "human_force_n", "human_moment_nm", "desired_force_n", "desired_moment_nm",
    "achieved_force_n", "achieved_moment_nm", "flags", "clearance_m", "lateral_error_m",
    "lateness_us", "compute_us",
]
CASTER_COLUMNS = ["pivot_rad", "wheel_rate_rad_s", "brake_torque_nm", "current_a", "motion_sign"]
MODE_CODE = {"starting": 0, "running": 1, "stop_rule": 2, "fault": 3, "hands_off": 4}


def telemetry_columns(n: int) -> list[str]:
    return TELEMETRY_COLUMNS + [f"{c}_{i}" for c in CASTER_COLUMNS for i in range(n)]


class Firmware:
    def __init__(self, config: FirmwareConfig, io: RobotIO, controller: Controller | None = None,
                 telemetry: bool | None = None) -> None:
        sc = config.scenario
        self.config = config
        self.io = io
        self.clock = io.clock
        curves = brake_curves(config)
        params = sc.params
        if curves:
            # the allocation's brake box from the measured brakes: the largest residual
            # torque (no brake can go below its own) and the smallest top torque
            params = dataclasses.replace(
                params, brake_residual_torque_nm=max(c.residual_torque_nm for c in curves),
                brake_max_torque_nm=min(c.max_torque_nm for c in curves))
        self.controller = controller or Controller(params, io, sc.controller, curves)
        self.controller.hold_on_fault = False          # we ramp to the hold ourselves
        n = sc.params.caster_count
        self.n = n
        self.period_s = 1.0 / config.loop.rate_hz
        self.state = State.BOOT
        self.fault_reason: str | None = None
        self.transitions: list[tuple[float, str, str, str]] = []
        self.events: "queue.SimpleQueue[tuple]" = queue.SimpleQueue()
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
        self._ramp_step = (limits.max_current_a * self.period_s / ramp) if ramp > 0 else math.inf
        self._command = [0.0] * n
        # stop requests (signal handlers set it; the loop reads it)
        self._stop_requested = False
        self._reset_requested = False
        # telemetry
        use = config.telemetry.enabled if telemetry is None else telemetry
        self.ring = TelemetryRing(telemetry_columns(n), config.telemetry.capacity) if use else None
        self.writer: TelemetryWriter | None = None

    # ------------------------------------------------------------------ control
    def request_stop(self) -> None:
        """Ask the loop to stop at the end of the cycle (safe from a signal handler)."""
        self._stop_requested = True

    def request_reset(self) -> None:
        """Ask the loop to leave FAULT at the next cycle (explicit reset)."""
        self._reset_requested = True

    def _transition(self, new: State, reason: str) -> None:
        old = self.state
        self.state = new
        record = (self.clock.now(), old.value, new.value, reason)
        self.transitions.append(record)
        self.events.put(("transition",) + record)

    def selftest(self) -> bool:
        """BOOT → SELFTEST → READY, or FAULT with the reason. Not real-time."""
        self._transition(State.SELFTEST, "boot")
        io = self.io
        try:
            # Bring the world up to the clock (a real-time simulation falls behind while
            # start-up runs; on hardware and in simulated time this returns at once).
            self.clock.sleep_until(self.clock.now())
            io.configure()
            io.activate()
            if not all(c.torque_nm for c in self.controller.curves):
                raise HalError("brakes", "no brake calibration")
            top = io.brakes.limits.max_current_a
            for i, c in enumerate(self.controller.curves):
                if c.max_current_a > top * 1.001:
                    raise HalError("brakes", f"brake {i}'s calibration table goes to "
                                             f"{c.max_current_a:.3f} A, the amplifiers stop at "
                                             f"{top:.3f} A: calibrate with this configuration")
            deadline = self.clock.now() + self.config.safety.selftest_s
            first = None
            while True:
                now = self.clock.now()
                enc = io.encoders.read(now)
                io.ft_sensor.read(now)
                io.brakes.read(now)
                # hold every cycle: the setpoint stream is what keeps the I/O node's
                # watchdog fed, and a trip here would be counted like a real one
                io.brakes.hold()
                if first is None:
                    first = list(enc.wheel_counts)
                if now >= deadline:
                    break
                self.clock.sleep_until(now + self.period_s)
            io.brakes.hold()
            # plausibility: over the self-test the robot may roll, but not faster than the
            # controller's wheel-rate limit
            limit = (self.controller._max_wheel_rate * (self.config.safety.selftest_s + 0.01)
                     / self.controller._wheel_rad_per_count)
            for i, (a, b) in enumerate(zip(first, enc.wheel_counts)):
                d = (b - a) % io.encoders.counter_modulus
                d = min(d, io.encoders.counter_modulus - d)
                if d > limit:
                    raise HalError("encoders", f"wheel {i} moved {d} counts during self-test")
        except HalError as exc:
            self._enter_fault(f"selftest: {exc}", exc)
            return False
        cal = self.config.calibration
        self._transition(State.READY, "selftest passed (calibration: " + (
            f"{self.config.calibration_file}, updated {cal.updated}" if cal is not None
            else "none, nominal linear brake curve") + ")")
        return True

    def _enter_fault(self, reason: str, exc: HalError | None = None) -> None:
        self.fault_reason = reason
        for device in self.io.devices:
            if exc is not None and getattr(exc, "device", None) == device.role:
                device.last_error = exc
        self._transition(State.FAULT, reason)

    # --------------------------------------------------------------------- loop
    def run(self, duration_s: float | None = None, on_cycle=None) -> State:
        """Self-test, then the loop until a stop request, ``duration_s``, or forever.
        ``on_cycle(firmware)`` (tests, status) is called after each cycle."""
        if self.state is State.BOOT and not self.selftest():
            pass                                  # FAULT: keep cycling in the safe hold
        if self.state is State.READY:
            self.controller.reset()
            self._transition(State.RUNNING, "start")
        if self.ring is not None and self.writer is None:
            self.writer = TelemetryWriter(self.ring, self.config.telemetry.folder,
                                          self.config.loop.rate_hz)
            self.writer.start()
        clock = self.clock
        period = self.period_s
        start = clock.now()
        end = math.inf if duration_s is None else start + duration_s
        deadline = start + period
        last_wake = start
        policy_skip = self.config.loop.overrun_policy == "skip"
        streak_limit = self.config.loop.overrun_fault_streak
        stopping = False
        stop_ramp_done = False
        while True:
            clock.sleep_until(deadline)
            wake = clock.now()
            lateness_us = (wake - deadline) * 1e6
            self.lateness.add(lateness_us)
            self.period.add((wake - last_wake) * 1e6)
            last_wake = wake
            # ---- one cycle
            if self._stop_requested or wake >= end:
                if not stopping:
                    stopping = True
                    self.events.put(("stopping", wake))
                stop_ramp_done = self._ramp_to_hold()
            elif self.state is State.RUNNING:
                rep = self.controller.step()
                if rep.mode == MODE_FAULT:
                    self._enter_fault(str(rep.fault), rep.fault)
                    self._ramp_to_hold()
                else:
                    for i in range(self.n):
                        self._command[i] = rep.current_a[i]
            elif self.state is State.FAULT:
                if self._reset_requested:
                    self._reset_requested = False
                    self._do_reset()
                else:
                    self._drain_inputs(wake)
                    self._ramp_to_hold()
            done = clock.now()
            compute_us = (done - wake) * 1e6
            self.compute.add(compute_us)
            if self.ring is not None:
                self._record(wake, lateness_us, compute_us)
            self.cycles += 1
            if on_cycle is not None:
                on_cycle(self)
            if stopping and stop_ramp_done:
                break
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
                    self._enter_fault(f"overrun streak: {self.overrun_streak} cycles late in a row")
            else:
                self.overrun_streak = 0
        self._finish()
        return self.state

    def _drain_inputs(self, now: float) -> None:
        """In FAULT the controller no longer reads; the devices still are, so their queues
        (a CAN socket, a serial line) do not fill up while the robot holds, and a reset
        starts from fresh samples. Errors here are the fault already being handled."""
        io = self.io
        for device in (io.encoders, io.ft_sensor, io.brakes):
            if device.state is LifecycleState.ACTIVE:
                try:
                    device.read(now)
                except HalError:
                    pass

    def _ramp_to_hold(self) -> bool:
        """One step of the ramp from the last command to the safe current; True when there.
        If the amplifiers cannot take setpoints any more, tell them to hold outright."""
        target = self.safe_current_a
        step = self._ramp_step
        done = True
        for i in range(self.n):
            c = self._command[i]
            if c < target - step:
                c += step
                done = False
            elif c > target + step:
                c -= step
                done = False
            else:
                c = target
            self._command[i] = c
        try:
            if self.io.brakes.state is LifecycleState.ACTIVE:
                self.io.brakes.write(self._command)
            else:
                self.io.brakes.hold()
        except HalError:
            try:
                self.io.brakes.hold()
            except HalError:
                pass
        return done

    def _do_reset(self) -> None:
        """FAULT → READY → RUNNING with the controller's state reset (nothing jumps)."""
        try:
            for d in self.io.devices:
                if d.state is LifecycleState.ERROR:
                    d.configure()
                if d.state is LifecycleState.INACTIVE:
                    d.activate()
        except HalError as exc:
            self._enter_fault(f"reset failed: {exc}", exc)
            return
        self.fault_reason = None
        self.overrun_streak = 0
        self._transition(State.READY, "reset")
        self.controller.reset(tuple(self.controller.report.pose))
        self._transition(State.RUNNING, "start after reset")

    def _record(self, wake_s: float, lateness_us: float, compute_us: float) -> None:
        # t_s is the cycle's wake time, not the controller's sample time: in FAULT the
        # controller no longer steps and its report is frozen, but the log must go on
        # showing every cycle of the ramp and the hold.
        ring = self.ring
        base = ring.slot()
        if base < 0:
            return
        b = ring.buffer
        r = self.controller.report
        b[base] = wake_s
        b[base + 1] = STATE_CODES[self.state]
        b[base + 2] = MODE_CODE.get(r.mode, -1)
        b[base + 3] = r.pose[0]
        b[base + 4] = r.pose[1]
        b[base + 5] = r.pose[2]
        b[base + 6] = r.point_p[0]
        b[base + 7] = r.point_p[1]
        b[base + 8] = r.twist[0]
        b[base + 9] = r.twist[1]
        b[base + 10] = r.twist[2]
        b[base + 11] = r.human_force_n
        b[base + 12] = r.human_moment_nm
        b[base + 13] = r.desired_force_n
        b[base + 14] = r.desired_moment_nm
        b[base + 15] = r.achieved_force_n
        b[base + 16] = r.achieved_moment_nm
        b[base + 17] = r.flags
        b[base + 18] = r.clearance_m
        b[base + 19] = r.lateral_error_m
        b[base + 20] = lateness_us
        b[base + 21] = compute_us
        k = base + 22
        n = self.n
        for i in range(n):
            b[k + i] = r.pivot_angle_rad[i]
            b[k + n + i] = r.wheel_rate_rad_s[i]
            b[k + 2 * n + i] = r.brake_torque_nm[i]
            b[k + 3 * n + i] = self._command[i]
            b[k + 4 * n + i] = r.motion_signs[i]
        ring.commit()

    def _finish(self) -> None:
        self._transition(State.STOPPED, "stop requested" if self._stop_requested else "duration")
        try:
            self.io.deactivate()
        except HalError:
            pass
        if self.writer is not None:
            self.writer.stop()

    # ----------------------------------------------------------------- reporting
    def status(self) -> str:
        """One line: state, speed, timing (systemd STATUS= and the live status line)."""
        r = self.controller.report
        lat = self.lateness
        comp = self.compute
        text = (f"{self.state.value} v={r.twist[0]:+.2f}m/s mode={r.mode} "
                f"late p99={lat.percentile(0.99):.0f}us max={lat.maximum:.0f}us "
                f"compute p99={comp.percentile(0.99):.0f}us overruns={self.overruns}")
        if self.fault_reason:
            text += f" fault: {self.fault_reason}"
        if self.ring is not None and self.ring.dropped:
            text += f" telemetry dropped={self.ring.dropped}"
        return text

    def summary(self) -> dict:
        return {
            "state": self.state.value, "cycles": self.cycles, "overruns": self.overruns,
            "skipped": self.skipped, "fault": self.fault_reason,
            "lateness_us": self.lateness.summary(), "compute_us": self.compute.summary(),
            "period_us": self.period.summary(),
            "telemetry": None if self.ring is None else {
                "recorded": self.ring.head, "dropped_in_loop": self.ring.dropped,
                "written": self.writer.written if self.writer else 0,
                "lost_on_disk": self.writer.lost_on_disk if self.writer else 0,
                "disk_errors": self.writer.errors if self.writer else 0},
            "transitions": [list(t) for t in self.transitions],
            "devices": {d.role: d.diagnostics() for d in self.io.devices},
        }

    def drain_events(self) -> None:
        """Turn queued loop events into log lines (non-real-time side)."""
        while True:
            try:
                event = self.events.get_nowait()
            except queue.Empty:
                return
            kind = event[0]
            if kind == "transition":
                _, t, old, new, reason = event
                level = logging.WARNING if new == "FAULT" else logging.INFO
                log.log(level, "t=%.3f %s -> %s: %s", t, old, new, reason)
            elif kind == "overrun":
                _, t, total, suppressed = event
                log.warning("t=%.3f loop overrun (total %d, %d more since last warning)",
                            t, total, suppressed)
            elif kind == "stopping":
                log.info("t=%.3f stopping: ramping the brakes to the safe hold", event[1])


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
