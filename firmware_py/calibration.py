"""Calibration procedures, run by the firmware like any controller (any backend: the code
cannot tell the simulated robot from the real one).

A :class:`CalibrationSession` is an active controller for :meth:`Firmware.run
<firmware_py.firmware.Firmware.run>`: each cycle the firmware reads every device once (in
SI, through the HAL), calls :meth:`CalibrationSession.update`, and writes the currents it
returns, with the self-test before, the state machine around and the one fault path (a
device error is a FAULT, the brakes ramp to the hold, and the procedure ends). A procedure
is a generator: ``yield`` hands the cycle back to the firmware, and the next update resumes
it on the new state. Each procedure tells the person what to do through an
:class:`Operator` (the terminal, or a script), waits for the robot to do it (at rest,
moving steadily, stopped again) within a timeout, and either returns its result or raises
:class:`~control.calibration.CalibrationError` saying what went wrong. The maths is
:mod:`control.calibration`. Nothing here writes the calibration file: a failed run changes
nothing.

This is commissioning, not the 1 kHz control loop: it builds Python lists as it records.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Generator
from dataclasses import dataclass
from statistics import median
from typing import Any, Protocol

from control import RobotParameters
from control.calibration import (
    BrakeFit,
    BrakeLagFit,
    CalibrationError,
    PivotZero,
    brake_torques,
    check_encoders,
    check_geometry,
    fit_brake_curve,
    fit_brake_lag,
    fit_damping,
    ft_bias,
    heading_change_rad,
    line_fit,
    moment_about,
    pivot_zero,
)
from hal.interfaces import AmplifierLimits, RobotState

from .controller import Command, Status

TWO_PI = 2.0 * math.pi

Procedure = Generator[None, None, Any]


class Operator(Protocol):
    """The person being guided (or a script standing in for them)."""

    def instruct(self, text: str) -> None:
        """A new instruction: what to do now."""

    def confirmed(self) -> bool:
        """Whether the person has said they are ready (never blocks: the firmware's cycle
        goes on, the brakes as the procedure set them, while the person reads)."""

    def progress(self, fraction: float, reading: str) -> None:
        """Live feedback, about 10 times a second: a fraction done and a reading."""


class SilentOperator:
    def instruct(self, text: str) -> None:
        pass

    def confirmed(self) -> bool:
        return True

    def progress(self, fraction: float, reading: str) -> None:
        pass


@dataclass(frozen=True)
class SessionSettings:
    handle_m: tuple[float, float]
    limits: AmplifierLimits                  # the brake amplifiers' (safe and top current)
    wheel_counts_per_rev: int                # what the encoders are declared to have
    pivot_counts_per_rev: int
    counter_modulus: int
    rate_hz: float = 1000.0
    speed_window_s: float = 0.05             # speed from the wheel angles over this window


@dataclass(frozen=True)
class Steady:
    speed_m_s: float
    force_n: float
    moment_nm: float
    accel_m_s2: float
    turn_rate_rad_s: float
    turn_accel_rad_s2: float
    pivot_rad: list


@dataclass(frozen=True)
class LagStep:
    """One recorded current step of brake-lag: the samples at the loop's period from
    ``pre_s`` before the step; the fit is :func:`control.calibration.fit_brake_lag`'s,
    after the run (it takes longer than a cycle)."""

    brake: int
    current_a: float
    step_index: int
    travel_m: list
    force_n: list


@dataclass(frozen=True)
class BrakeLagRecording:
    steps: tuple[LagStep, ...]
    period_s: float


# above this spread of one brake's steps (relative), the push was not steady enough
LAG_SPREAD = 0.3


@dataclass(frozen=True)
class LagResult:
    lag_s: tuple[float, ...]              # per brake, the slowest of its steps
    per_step_s: tuple[tuple[float, ...], ...]
    rms_m: tuple[float, ...]              # per brake, the worst step's fit residual
    force_n: tuple[float, ...]            # per brake, the median step in brake force
    mass_kg: float                        # the median mass the fits found (a check)
    spread: float                         # the largest (max − min)/median of one brake's steps


def fit_lags(recording: BrakeLagRecording, params: RobotParameters) -> LagResult:
    """Each recorded step's fit (:func:`control.calibration.fit_brake_lag`), per brake:
    after the run, as a fit takes longer than a cycle."""
    n = params.caster_count
    fits: list[list[BrakeLagFit]] = [[] for _ in range(n)]
    for s in recording.steps:
        fits[s.brake].append(fit_brake_lag(recording.period_s, s.travel_m, s.force_n,
                                           s.step_index, params.damping_n_s_per_m))
    # the slowest of each brake's steps: a median would let one quick step plan the stop
    # rule below a lag the brake was measured to have
    lags = tuple(max(f.lag_s for f in fb) for fb in fits)
    spread = max((max(f.lag_s for f in fb) - min(f.lag_s for f in fb)) / median(
        f.lag_s for f in fb) for fb in fits)
    return LagResult(lag_s=lags, per_step_s=tuple(tuple(f.lag_s for f in fb) for fb in fits),
                     rms_m=tuple(max(f.rms_m for f in fb) for fb in fits),
                     force_n=tuple(median(f.force_step_n for f in fb) for fb in fits),
                     mass_kg=median(f.mass_kg for fb in fits for f in fb), spread=spread)


@dataclass(frozen=True)
class BrakeCurveResult:
    fits: tuple[BrakeFit, ...]
    damping_n_s_per_m: float
    drag_n: float                            # speed-independent drag with no current
    points: tuple[tuple[int, float, bool, float, float], ...]  # brake, I, rising, T, speed


class CalibrationSession:
    """The estimates every procedure needs, updated each cycle from the firmware's state,
    and the procedures themselves (generators)."""

    def __init__(self, params: RobotParameters, settings: SessionSettings,
                 operator: Operator | None = None) -> None:
        wx, wy = params.rigid_wheel_m
        self.caster_x = tuple(cx - wx for cx, _ in params.caster_pivots_m)
        self.caster_y = tuple(cy - wy for _, cy in params.caster_pivots_m)
        check_geometry(self.caster_y)
        self.params = params
        self.settings = settings
        self.operator = operator or SilentOperator()
        self.n = params.caster_count
        self.period_s = 1.0 / settings.rate_hz
        self._pivot_counts_per_rad = settings.pivot_counts_per_rev / TWO_PI
        self._wheel_counts_per_rad = settings.wheel_counts_per_rev / TWO_PI
        self.command = Command(self.n)
        self.currents = self.command.current_a
        self._procedure: Procedure | None = None
        self.result: Any = None
        self.error: CalibrationError | None = None
        self.finished = False
        self.reset()

    def reset(self, pose: Any = None) -> None:
        """At activation: forget the estimates (the joints restart from the new sample)."""
        n = self.n
        self.wheel_counts = [0.0] * n           # wheel angle since activation, in counts
        self.pivot_counts = [0.0] * n           # pivot angle without the zero, in counts
        self.ft_raw = [0.0] * 6
        self.force_n = self.moment_nm = 0.0
        self.speed_m_s = 0.0
        self.pivot_rad = [0.0] * n
        self._history: list[tuple[float, list[float]]] = []   # (t, each wheel's travel)
        self.motion_m_s = 0.0     # mean |wheel speed|: motion even with an encoder reversed
        self._turn_history: list[tuple[float, float]] = []   # (t, heading from the wheels)
        self.turn_rate_rad_s = 0.0
        self.now = 0.0
        self._last_progress = -math.inf
        self.recorded: dict = {}  # the last procedure's raw data (for records and tests)
        self._slow_since: float | None = None
        # the handle's grip switch (None: the robot has none), and whether this procedure
        # has seen it closed (a person took the handle)
        self.grip_closed: bool | None = None
        self._grip_seen_closed = False
        self._walking = False     # brake-curve: from the first steady walk on, keep moving

    # ------------------------------------------------------------------ loop
    def start(self, procedure: Procedure) -> None:
        """The procedure the next firmware run executes (one of the ``measure_*`` /
        ``check_*`` generators)."""
        self._procedure = procedure
        self.result = self.error = None
        self.finished = False
        self._grip_seen_closed = False

    def update(self, state: RobotState, t: float) -> Command:
        """One firmware cycle: new estimates from the state, then the procedure runs on
        until it yields (or ends: :attr:`Status.FINISHED`, the firmware stops)."""
        self.now = t
        self._estimate(state)
        if self.finished or self._procedure is None:
            self.command.status = Status.FINISHED
            return self.command
        try:
            next(self._procedure)
        except StopIteration as done:
            self.result = done.value
            self.finished = True
        except CalibrationError as exc:
            self.error = exc
            self.finished = True
        self.command.status = Status.FINISHED if self.finished else Status.OK
        return self.command

    def cycle(self) -> Procedure:
        """Wait one firmware cycle (the estimates are then the new cycle's)."""
        yield

    def instruct(self, text: str) -> Procedure:
        """Tell the person what to do next, and wait — cycle by cycle, the loop running — for
        them to say they are ready."""
        self.operator.instruct(text)
        while not self.operator.confirmed():
            yield

    def _estimate(self, state: RobotState) -> None:
        j = state.joints
        for i in range(self.n):
            self.wheel_counts[i] = j.wheel_angle_rad[i] * self._wheel_counts_per_rad
            self.pivot_counts[i] = j.pivot_uncorrected_rad[i] * self._pivot_counts_per_rad
            self.pivot_rad[i] = j.pivot_angle_rad[i]
        now = self.now
        travel = self.travel_m()
        self._history.append((now, travel))
        self._turn_history.append((now, heading_change_rad(travel, self.caster_y)))
        window = self.settings.speed_window_s
        while len(self._history) > 2 and self._history[1][0] <= now - window:
            self._history.pop(0)
            self._turn_history.pop(0)
        (t0, d0), (t1, d1) = self._history[0], self._history[-1]
        if t1 > t0:
            rates = [(b - a) / (t1 - t0) for a, b in zip(d0, d1, strict=True)]
            self.speed_m_s = sum(rates) / self.n
            self.motion_m_s = sum(abs(v) for v in rates) / self.n
        else:
            self.speed_m_s = self.motion_m_s = 0.0
        # body turn rate from the two wheels' travel (casters trailing in line)
        (_, e0), (_, e1) = self._turn_history[0], self._turn_history[-1]
        self.turn_rate_rad_s = (e1 - e0) / (t1 - t0) if t1 > t0 else 0.0
        grip = state.grip
        self.grip_closed = None if grip is None else grip.closed
        if self.grip_closed:
            self._grip_seen_closed = True
        w = state.wrench
        self.ft_raw[0:3] = w.raw_force_n
        self.ft_raw[3:6] = w.raw_torque_nm
        # the HAL gave the wrench in the body frame: its moment about the rigid wheel, as
        # the controller takes it
        fx = w.force_n[0]
        moment = moment_about(fx, w.force_n[1], w.torque_nm[2], self.settings.handle_m,
                              self.params.rigid_wheel_m)
        self.force_n, self.moment_nm = fx, moment

    def travel_m(self) -> list[float]:
        r = self.params.wheel_radius_m
        return [c / self._wheel_counts_per_rad * r for c in self.wheel_counts]

    def _progress(self, fraction: float, reading: str) -> None:
        if self.now - self._last_progress >= 0.1:
            self._last_progress = self.now
            self.operator.progress(min(max(fraction, 0.0), 1.0), reading)

    def _reading(self) -> str:
        return (f"v={self.speed_m_s:+.2f} m/s F={self.force_n:+6.1f} N "
                f"M={self.moment_nm:+5.2f} N·m "
                f"pivots={', '.join(f'{math.degrees(p):+5.1f}°' for p in self.pivot_rad)}")

    def wait_for(self, step: str, condition: Callable[[], bool], timeout_s: float,
                 what: str, hold_s: float = 0.0, watch: Callable[[str], None] | None = None
                 ) -> Procedure:
        """Cycle until ``condition`` has held for ``hold_s``; a timeout is an error.
        ``watch(step)`` runs each cycle and may raise (the person stopped, ...)."""
        start = self.now
        since = None
        while True:
            yield from self.cycle()
            if watch is not None:
                watch(step)
            if condition():
                since = self.now if since is None else since
                if self.now - since >= hold_s:
                    return
            else:
                since = None
            if self.now - start > timeout_s:
                raise CalibrationError(step, f"gave up after {timeout_s:.0f} s waiting for "
                                             f"{what} ({self._reading()})")
            self._progress((self.now - start) / timeout_s, f"waiting for {what}: {self._reading()}")

    def at_rest(self) -> bool:
        return self.motion_m_s < 0.01

    def keep_gripping(self, step: str) -> None:
        """A push step, each cycle: the grip switch opening after it was closed means the
        person let go: the step ends, and with it the procedure's currents (the firmware's
        stop ramps the brakes to the hold)."""
        if self.grip_closed is False and self._grip_seen_closed:
            raise CalibrationError(step, "the grip switch opened: the person let go of the "
                                         "handle. Run it again and keep the grip closed "
                                         "until told")

    def keep_pushing(self, step: str) -> None:
        """Once walking has started: standing for a second means the person gave up, and
        the grip switch opening after it was closed means they let go (the step ends and
        the brakes go to the hold at once: the procedures' currents are not a hold)."""
        self.keep_gripping(step)
        if self.speed_m_s < 0.05:
            if self._slow_since is None:
                self._slow_since = self.now
            elif self.now - self._slow_since > 1.0:
                raise CalibrationError(step, "the robot stopped: the person stopped pushing. "
                                             "Run it again and keep walking until told")
        else:
            self._slow_since = None

    # ------------------------------------------------------------------ procedures
    def measure_ft_bias(self, duration_s: float = 2.0, **limits: Any) -> Procedure:
        """Hands off: the F/T sensor's offsets (returns :class:`FtBias`)."""
        step = "ft-bias"
        self.currents[:] = [self.settings.limits.safe_current_a] * self.n   # robot held
        yield from self.instruct("Take your hands off the handle and keep clear of the robot.")
        yield from self.wait_for(step, self.at_rest, 10.0, "the robot to be at rest", hold_s=0.5)
        samples = []
        start = self.now
        while self.now - start < duration_s:
            yield from self.cycle()
            if self.grip_closed:
                # the grip is the hands-on signal that is not the force being measured
                raise CalibrationError(step, "the grip switch is closed: a hand is on the "
                                             "handle. Take your hands off and run it again")
            samples.append(list(self.ft_raw))
            self._progress((self.now - start) / duration_s,
                           f"F=({self.ft_raw[0]:+.2f}, {self.ft_raw[1]:+.2f}, "
                           f"{self.ft_raw[2]:+.2f}) N")
        self.recorded = {"ft_samples": samples}
        return ft_bias(samples, **limits)

    def _record_push(self, step: str, max_s: float, min_travel_m: float,
                     sample: Callable[[], None]) -> Procedure:
        """From the first motion until the robot stands again (after ``min_travel_m``)."""
        yield from self.wait_for(step, lambda: self.motion_m_s > 0.1, 30.0, "the push to start")
        start = self.now
        start_travel = self.travel_m()
        still_since = None
        while True:
            yield from self.cycle()
            if not self.at_rest():
                # letting go at the mark, once standing, ends the push as standing does; a
                # let-go while the robot still moves ends the step
                self.keep_gripping(step)
            # how far, whatever each encoder's direction (the encoders step checks those)
            gone = sum(abs(t - s) for t, s in zip(self.travel_m(), start_travel, strict=True))
            gone /= self.n
            if not self.at_rest():              # a person creeping up to a mark still moves
                sample()
                still_since = None
            elif still_since is None:
                still_since = self.now
            if still_since is not None and self.now - still_since > 0.5:
                if gone >= min_travel_m:
                    return
                raise CalibrationError(step, f"the robot stopped after {gone:.2f} m (need "
                                             f"{min_travel_m:.2f} m): keep pushing until told")
            if self.now - start > max_s:
                raise CalibrationError(step, f"still moving after {max_s:.0f} s: stop at the mark")
            self._progress(gone / max(min_travel_m, 1e-3), self._reading())

    def measure_pivot_zero(self, min_travel_m: float = 0.8, **limits: Any) -> Procedure:
        """A straight push: each pivot's raw count at φ = 0 (returns :class:`PivotZero`)."""
        step = "pivot-zero"
        self.currents[:] = [0.0] * self.n
        yield from self.instruct("Push the robot straight ahead, handle first, for about a "
                               "metre at a walking pace, then stop.")
        yield from self.wait_for(step, self.at_rest, 10.0, "the robot to be at rest", hold_s=0.3)
        base = self.travel_m()
        travel, pivots = [], []

        def sample():
            if self.speed_m_s > 0.1:      # going forward: rolling back swings the casters round
                travel.append([t - b for t, b in zip(self.travel_m(), base, strict=True)])
                pivots.append([round(c) for c in self.pivot_counts])
        yield from self._record_push(step, 30.0, min_travel_m, sample)
        self.recorded = {"travel_m": travel, "pivot_counts": pivots}
        result = pivot_zero(travel, pivots, self.settings.pivot_counts_per_rev, self.caster_y,
                            min_travel_m=min_travel_m, **limits)
        # the pivot counts are the raw counter's, unwrapped: the stored zero is a raw
        # counter value, folded into ±half the counter's range (the HAL takes it modulo)
        m = self.settings.counter_modulus
        raw = tuple((round(z) + m // 2) % m - m // 2 for z in result.zero_counts)
        return PivotZero(zero_counts=raw, spread_deg=result.spread_deg,
                         travel_m=result.travel_m, heading_change_deg=result.heading_change_deg)

    def check_encoders(self, distance_m: float, tolerance: float = 0.03) -> Procedure:
        """Directions and counts per revolution (returns :class:`EncoderCheck`)."""
        step = "encoders"
        self.currents[:] = [0.0] * self.n
        yield from self.instruct(f"With the casters trailing (push it forward a little first), "
                               f"put the robot on a start mark, then push it straight ahead "
                               f"exactly {distance_m:.2f} m to a second mark and stop there.")
        yield from self.wait_for(step, self.at_rest, 10.0, "the robot to be at rest", hold_s=0.3)
        wheel0 = list(self.wheel_counts)
        pivot_ref = list(self.pivot_counts)

        def last_forward():
            # the casters trail in line while the robot goes forward; any roll back at the
            # mark swings them, so the reference is the last forward sample
            if self.motion_m_s > 0.2:
                pivot_ref[:] = self.pivot_counts
        yield from self._record_push(step, 60.0, 0.5 * distance_m, last_forward)
        wheel1 = list(self.wheel_counts)
        yield from self.instruct("Now push on, turning to the left (about a quarter turn), "
                               "then stop.")
        sums = [0.0] * self.n
        count = [0]

        rev = self.settings.pivot_counts_per_rev

        def sample():
            if self.motion_m_s > 0.2:          # walking, not shuffling at the mark
                for i in range(self.n):
                    # within one turn of the caster: one that swung right round while the
                    # robot rolled back at the mark is back in line, not 360° off
                    d = (self.pivot_counts[i] - pivot_ref[i] + rev / 2) % rev - rev / 2
                    sums[i] += d
                count[0] += 1
        yield from self._record_push(step, 60.0, 0.3, sample)
        wheel2 = list(self.wheel_counts)
        st = self.settings
        mean_pivot = [s / max(count[0], 1) for s in sums]
        straight = [round(b - a) for a, b in zip(wheel0, wheel1, strict=True)]
        turning = [round(b - a) for a, b in zip(wheel1, wheel2, strict=True)]
        return check_encoders(straight, distance_m, turning, mean_pivot,
                              self.params.wheel_radius_m, st.wheel_counts_per_rev,
                              st.pivot_counts_per_rev, self.caster_x, self.caster_y,
                              tolerance=tolerance)

    def _steady(self, step: str, seconds: float, what: str, min_speed: float = 0.15,
                max_wait_s: float = 10.0, differ_from: float | None = None) -> Procedure:
        """Averages over ``seconds`` of steady motion."""
        def ok():
            return (self.speed_m_s > min_speed and
                    (differ_from is None or abs(self.speed_m_s - differ_from) >= 0.15))
        deadline = self.now + max_wait_s
        while True:
            yield from self.wait_for(step, ok, max(deadline - self.now, 0.5), what, hold_s=0.3,
                          watch=self.keep_pushing if self._walking else None)
            u, f, mo, w = [], [], [], []
            piv = [0.0] * self.n
            start = self.now
            while self.now - start < seconds:
                yield from self.cycle()
                u.append(self.speed_m_s)
                f.append(self.force_n)
                mo.append(self.moment_nm)
                w.append(self.turn_rate_rad_s)
                for i in range(self.n):
                    piv[i] += self.pivot_rad[i]
                self.keep_pushing(step)
            mean_u = sum(u) / len(u)
            spread = max(u) - min(u)
            if spread < 0.1 * mean_u + 0.03:
                # mean acceleration: the slope of a straight line through the speeds
                return Steady(speed_m_s=mean_u, force_n=sum(f) / len(f),
                              moment_nm=sum(mo) / len(mo), accel_m_s2=self._slope(u),
                              turn_rate_rad_s=sum(w) / len(w), turn_accel_rad_s2=self._slope(w),
                              pivot_rad=[p / len(u) for p in piv])
            if self.now > deadline:
                raise CalibrationError(step, f"the speed never settled ({min(u):.2f}–{max(u):.2f} "
                                             "m/s): walk at a steady pace")

    def _slope(self, values: list[float]) -> float:
        """Mean rate of change of a per-cycle series: a least-squares line's slope."""
        return line_fit([j * self.period_s for j in range(len(values))], values)[0]

    def measure_brake_curve(self, levels: int = 6, settle_s: float = 0.4,
                            average_s: float = 0.5) -> Procedure:
        """Each brake's current ↔ torque curve (returns :class:`BrakeCurveResult`)."""
        step = "brake-curve"
        p = self.params
        top = self.settings.limits.max_current_a
        currents = [top * k / (levels - 1) for k in range(levels)]
        sweep = [(c, True) for c in currents] + [(c, False) for c in reversed(currents[:-1])]
        self.currents[:] = [0.0] * self.n
        yield from self.instruct("Walk the robot straight ahead SLOWLY (about 0.3 m/s) and "
                               "keep going until told.")
        self._walking = False
        slow = yield from self._steady(step, 1.0, "a slow steady walk", max_wait_s=20.0)
        self._walking = True            # from here on the robot must keep moving
        yield from self.instruct("Now walk BRISKLY (about 0.6 m/s), still straight.")
        brisk = yield from self._steady(step, 1.0, "a brisker steady walk",
                                        differ_from=slow.speed_m_s,
                             max_wait_s=20.0)
        self.recorded = {"baseline": [dataclasses.asdict(slow), dataclasses.asdict(brisk)],
                         "levels": []}
        damping, drag = fit_damping(
            [slow.speed_m_s, brisk.speed_m_s],
            [s.force_n - p.mass_kg * s.accel_m_s2 for s in (slow, brisk)])
        yield from self.instruct("Walk at your normal pace, straight, and keep it steady: the "
                               "brakes will pull one after the other. Keep pushing until told.")
        nominal = (p.brake_max_torque_nm - p.brake_residual_torque_nm) / p.brake_rated_current_a
        points, fits = [], []
        total = self.n * len(sweep)
        done = 0
        for b in range(self.n):
            per_brake = []
            for current, rising in sweep:
                self.currents[:] = [0.0] * self.n
                self.currents[b] = current
                end = self.now + settle_s
                while self.now < end:
                    yield from self.cycle()
                    self.keep_pushing(step)
                m = yield from self._steady(step, average_s, "a steady walk", min_speed=0.1)
                torques = brake_torques(m.force_n, m.moment_nm, m.speed_m_s, m.accel_m_s2,
                                        m.pivot_rad, damping, p.mass_kg, p.wheel_radius_m,
                                        self.caster_x, self.caster_y, m.turn_rate_rad_s,
                                        m.turn_accel_rad_s2, p.inertia_kgm2,
                                        p.damping_n_m_s_per_rad)
                per_brake.append((current, rising, torques[b]))
                self.recorded["levels"].append({"brake": b, "current_a": current,
                                                "rising": rising, **dataclasses.asdict(m)})
                points.append((b, current, rising, torques[b], m.speed_m_s))
                done += 1
                self._progress(done / total, f"brake {b} at {current:.2f} A: "
                                             f"{torques[b]:.3f} N·m at {m.speed_m_s:.2f} m/s")
            self.currents[:] = [0.0] * self.n
            # fit now: a brake that does not respond stops the run before the next one
            fits.append(fit_brake_curve(per_brake, b, nominal, p.brake_max_torque_nm))
        return BrakeCurveResult(fits=tuple(fits), damping_n_s_per_m=damping, drag_n=drag,
                                points=tuple(points))

    def measure_brake_lag(self, step_fraction: float = 0.6, repeats: int = 2,
                          pre_s: float = 0.3, record_s: float = 2.0, settle_s: float = 1.0
                          ) -> Procedure:
        """Each brake's torque lag: while the person walks steadily, each brake in turn
        gets a current step (``step_fraction`` of the top current, from none), ``repeats``
        times; the travel and the push are recorded from ``pre_s``
        before each step to ``record_s`` after (returns :class:`BrakeLagRecording`; the
        fit is after the run)."""
        step = "brake-lag"
        top = self.settings.limits.max_current_a
        current = step_fraction * top
        self.currents[:] = [0.0] * self.n
        yield from self.instruct("Walk the robot straight ahead at your normal pace and keep "
                                 "it steady: each brake will pull for two seconds, one after the "
                                 "other. Keep pushing until told.")
        self._walking = False
        yield from self._steady(step, 0.5, "a steady walk", max_wait_s=20.0)
        self._walking = True
        steps = []
        total = self.n * repeats
        for rep in range(repeats):
            for b in range(self.n):
                self.currents[:] = [0.0] * self.n
                end = self.now + settle_s
                while self.now < end:
                    yield from self.cycle()
                    self.keep_pushing(step)
                # steady again before the step: a step into a speed change fits worse
                yield from self._steady(step, 0.2, "a steady walk", min_speed=0.15)
                travel: list[float] = []
                force: list[float] = []
                index = -1
                start = self.now
                while self.now - start < pre_s + record_s:
                    if index < 0 and self.now - start >= pre_s:
                        index = len(travel)
                        self.currents[b] = current
                    yield from self.cycle()
                    self.keep_pushing(step)
                    travel.append(math.fsum(self.travel_m()) / self.n)
                    force.append(self.force_n)
                self.currents[:] = [0.0] * self.n
                steps.append(LagStep(brake=b, current_a=current, step_index=index,
                                     travel_m=travel, force_n=force))
                self._progress(len(steps) / total, f"brake {b}: step {rep + 1} of {repeats}")
        self.recorded = {"lag_steps": [dataclasses.asdict(s) for s in steps]}
        return BrakeLagRecording(steps=tuple(steps), period_s=self.period_s)


def run_procedure(firmware: Any, session: CalibrationSession, procedure: Procedure,
                  step: str) -> Any:
    """Run one procedure as the firmware's active controller: self-test, RUNNING until the
    procedure ends, then the ramp to the hold. Returns its result; raises
    :class:`CalibrationError` for a failed procedure, and for a FAULT (the firmware's hold
    ends the run: a device error stops the calibration)."""
    from .firmware import State
    session.start(procedure)

    def end_on_fault(fw: Any) -> None:
        if fw.state is State.FAULT and not fw.stopping:
            fw.request_stop()
    firmware.run(controller=session, on_cycle=end_on_fault)
    if session.error is not None:
        raise session.error
    reason = firmware.fault_reason
    if reason is not None:
        if not any(t[2] == "RUNNING" for t in firmware.transitions):
            raise CalibrationError("start", f"the robot's devices did not come up: {reason}")
        raise CalibrationError(step, f"device error, calibration stopped: {reason}")
    if not session.finished:
        raise CalibrationError(step, "the run stopped before the procedure ended")
    return session.result
