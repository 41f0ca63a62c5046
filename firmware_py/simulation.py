"""A scenario on the simulated robot, through the firmware: self-test, state machine, the
one fault path and the safe ramp, in simulated time (faster than real time).

:func:`run_scenario` builds the same :class:`~firmware_py.firmware.Firmware` that drives the
robot, on a simulated backend, and attaches a :class:`SimRecorder` (the firmware's columns
plus the simulator's ground truth, every cycle). The run ends at the scenario's duration,
at a collision, at the goal (stopped), when the stop rule has held the robot still for a
second, or — after a FAULT — once the robot has stopped (at most 2 s after the fault), so
the figures show what the hold did. :func:`compute_metrics` turns the record into the
metrics JSON.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from control.config import ConfigError
from control.laws import path_reference
from hal.interfaces import SimTruth
from hal.registry import backend_spec, create_io

from .config import FirmwareConfig, LoopConfig, SafetyConfig, ScenarioConfig, TelemetryConfig
from .controller import Mode
from .firmware import Firmware, State
from .realtime import RealtimeConfig
from .telemetry import (
    FIRMWARE_CASTER_COLUMNS,
    FIRMWARE_COLUMNS,
    SIM_TRUTH_CASTER_COLUMNS,
    SIM_TRUTH_COLUMNS,
    SIM_TRUTH_PRELUDE,
    Column,
    compile_row,
    expand,
)

AFTER_FAULT_S = 2.0          # a run goes on this long after a FAULT, or until stopped


@dataclasses.dataclass
class RunResult:
    scenario: ScenarioConfig
    columns: list[str]
    telemetry: np.ndarray          # (cycles, columns)
    metrics: dict[str, Any]
    units: list[str] = dataclasses.field(default_factory=list)
    #: the simulator's physics when the person let go (None without a let-go), the
    #: amplifiers' top current and the physics step: what the physical-limit oracle
    #: (hal/sim/oracle.py) starts from
    let_go_state: tuple[Any, float, float] | None = None


def true_lateral_error_m(point_p: tuple[float, float] | list[float], path_cfg: Any) -> float:
    """The true P's signed distance from the reference path (eq. 19), normal to it (+ to
    the left of the path walked along +x), for metrics and checks: what a tape measure
    between the robot and a line on the floor gives. (y − y_ref(x) overstates it where the
    path slopes, by 1/cos of the path's angle: 13 % on a 0.3 m × 3 m cosine.)"""
    return path_normal_distance_m(point_p[0], point_p[1], path_cfg.period_m,
                                  path_cfg.amplitude_m)


def path_normal_distance_m(px: float, py: float, period_m: float, amplitude_m: float
                           ) -> float:
    """Signed distance from (px, py) to the nearest point q of the cosine path
    y = f(x) (control.laws.path_reference, eq. 19): Newton's method on the squared distance
    g(x) = (x − px)² + (f(x) − py)², from x = px. The nearest point lies within
    |f(px) − py| of px. Within the path's least radius of curvature a²/(4π²b) (0.76 m at
    the sweeps' tightest 3 m × 0.3 m) g has one minimum there and Newton converges to it
    from px; a robot further off than that (a run already failed) starts Newton from the
    best of a scan of the interval instead, as g may have several minima. A step never
    leaves the interval."""
    k = 2.0 * math.pi / period_m
    f0 = path_reference(px, 0.0, period_m, amplitude_m)[0]
    reach = abs(f0 - py)
    x = px
    if amplitude_m > 0.0 and reach * amplitude_m * k * k >= 1.0:
        best = math.inf
        for j in range(129):
            xs = px - reach + 2.0 * reach * j / 128
            fs = path_reference(xs, 0.0, period_m, amplitude_m)[0]
            d = (xs - px) ** 2 + (fs - py) ** 2
            if d < best:
                best, x = d, xs
    for _ in range(8):
        f, slope = path_reference(x, 1.0, period_m, amplitude_m)   # (ẋ = 1: ẏ = f′)
        curvature = -k * k * (f + amplitude_m)                     # f″ = −k²·b·cos(kx)
        gradient = (x - px) + (f - py) * slope
        hessian = 1.0 + slope * slope + (f - py) * curvature
        if hessian <= 0.0:
            break
        step = -gradient / hessian
        x = min(px + reach, max(px - reach, x + step))
        if abs(step) < 1e-12:
            break
    f, slope = path_reference(x, 1.0, period_m, amplitude_m)
    # the offset along the path's left normal (−f′, 1)/√(1 + f′²)
    return ((py - f) - slope * (px - x)) / math.sqrt(1.0 + slope * slope)


def sim_columns(n: int) -> list[Column]:
    """The simulator's record: the firmware's telemetry schema, then the ground truth."""
    return expand(FIRMWARE_COLUMNS + SIM_TRUTH_COLUMNS,
                  FIRMWARE_CASTER_COLUMNS + SIM_TRUTH_CASTER_COLUMNS, n)


def firmware_config(scenario: ScenarioConfig) -> FirmwareConfig:
    """The firmware configuration a scenario runs with in the simulator: the loop at the
    controller's rate, the default safety settings, no telemetry files (the recorder keeps
    every cycle in memory)."""
    return FirmwareConfig(scenario=scenario, loop=LoopConfig(rate_hz=scenario.controller.rate_hz),
                          realtime=RealtimeConfig(),
                          # (a simulated robot: resets by request, as parse_firmware resolves)
                          safety=SafetyConfig(software_reset=True),
                          telemetry=TelemetryConfig(enabled=False), source=scenario.source)


#: the columns :func:`compute_metrics` reads ({i}: each caster's); a sweep records only these
METRIC_COLUMNS = frozenset((
    "t_s", "state", "mode", "flags", "x_m", "y_m", "true_x_m", "true_y_m", "true_p_x_m",
    "true_speed_m_s", "true_distance_m", "true_person_force_n", "true_gravity_force_n",
    "true_full_brake_force_n", "true_lateral_error_m", "brake_torque_nm_{i}",
    "true_wheel_rate_rad_s_{i}", "motion_sign_{i}", "current_a_{i}",
    "motion_rate_residual_rad_s", "motion_velocity_residual_m_s", "motion_force_residual_n",
    "motion_scale", "true_clearance_m"))


class SimRecorder:
    """Every cycle's firmware columns and ground truth, one tuple per row (one compiled
    function builds it, see :func:`~firmware_py.telemetry.compile_row`). The simulator keeps
    the whole run in memory; the robot's own log is the firmware's preallocated ring.
    ``lean`` keeps only :data:`METRIC_COLUMNS` (a sweep's runs draw no figures: a row of 22
    columns instead of 57)."""

    def __init__(self, scenario: ScenarioConfig, truth: SimTruth, max_cycles: int,
                 lean: bool = False) -> None:
        n = scenario.params.caster_count
        columns = sim_columns(n)
        if lean:
            wanted = {name.format(i=i) for name in METRIC_COLUMNS for i in range(n)}
            columns = [c for c in columns if c.name in wanted]
        self.columns = columns
        self.width = len(self.columns)
        self.max_cycles = max_cycles
        self.rows: list[tuple[float, ...]] = []
        self.truth = truth
        path = scenario.controller.path
        lateral: Callable[[Any], float] = (
            (lambda pp: true_lateral_error_m(pp, path)) if scenario.controller.law == "path"
            else (lambda pp: 0.0))
        self._row = compile_row(self.columns, SIM_TRUTH_PRELUDE, {"lateral_error": lateral})

    def record(self, fw: Firmware, wake_s: float, late_us: float, compute_us: float) -> None:
        if len(self.rows) < self.max_cycles:
            self.rows.append(self._row(fw, fw.controller.report, wake_s, late_us, compute_us,
                                       self.truth))

    def data(self) -> np.ndarray:
        if not self.rows:
            return np.zeros((0, self.width))
        return np.array(self.rows, dtype=np.float64)


class _EndConditions:
    """The on-cycle hook that ends a simulated run (see the module docstring)."""

    def __init__(self, scenario: ScenarioConfig, truth: SimTruth,
                 progress: Callable[[float, float], None] | None, period_s: float) -> None:
        self.scenario = scenario
        self.period_s = period_s
        self.end_s: float | None = None          # the scenario's duration, from RUNNING on
        self.truth = truth
        self.progress = progress
        self.ended_by = "duration"
        self.ended_at_s: float | None = None
        self.stopped_since: float | None = None
        self.fault_time_s: float | None = None
        self.fault_distance_m = 0.0
        self.stopped_after_fault_s: float | None = None
        self._last_report = -1.0

    def __call__(self, fw: Firmware) -> None:
        t = fw.clock.now()
        if self.end_s is None:
            # the first cycle the hook sees is the first RUNNING one (after the self-test)
            self.end_s = t - self.period_s + self.scenario.duration_s
        truth = self.truth
        if self.progress is not None and t - self._last_report >= 0.5:
            self._last_report = t
            self.progress(t, self.scenario.duration_s)
        if fw.stopping:
            if self.ended_at_s is None:
                self.ended_at_s = t
            return
        slow = abs(truth.speed_m_s) < 0.01 and abs(truth.turn_rate_rad_s) < 0.02
        if t >= self.end_s - 1e-9 and fw.state is not State.FAULT and self.fault_time_s is None:
            fw.request_stop()                    # the duration (ended_by stays "duration")
            self.ended_at_s = t
            return
        if fw.state is State.FAULT:
            # a FAULT goes on past the duration until the robot has stopped (at most 2 s)
            if self.fault_time_s is None:
                self.fault_time_s = t
                self.fault_distance_m = truth.distance_m
                self.ended_by = "fault"
            if slow or t - self.fault_time_s >= AFTER_FAULT_S:
                if slow:
                    self.stopped_after_fault_s = t - self.fault_time_s
                fw.request_stop()
            return
        if truth.collided:
            self.ended_by = "collision"
            fw.request_stop()
            return
        if self.scenario.end_at_goal and truth.at_goal and slow:
            self.ended_by = "goal"
            fw.request_stop()
            return
        if fw.controller.report.mode is Mode.STOP_RULE and fw.state is State.RUNNING and slow:
            self.stopped_since = t if self.stopped_since is None else self.stopped_since
            if t - self.stopped_since >= 1.0:
                self.ended_by = "stopped"
                fw.request_stop()
        else:
            self.stopped_since = None


def run_scenario(scenario: ScenarioConfig,
                 progress: Callable[[float, float], None] | None = None,
                 config: FirmwareConfig | None = None, lean: bool = False) -> RunResult:
    """Run one scenario through the firmware on its (simulated) backend; ``lean`` records
    only what the metrics need (:data:`METRIC_COLUMNS`)."""
    if backend_spec(scenario.backend, "scenario.backend").drives_hardware:
        # never open the robot's bus from the simulator (no lock, no calibration)
        raise ConfigError("scenario.backend", scenario.backend,
                          "drives hardware: casterbrake sim runs only simulated backends "
                          "(use casterbrake run for the robot)")
    config = config or firmware_config(scenario)
    params = scenario.params
    io = create_io(scenario.backend, params, scenario.backend_options)
    truth = io.truth
    if truth is None:
        io.shutdown()
        raise ConfigError("scenario.backend", scenario.backend, "has no ground truth")
    fw = Firmware(config, io, telemetry=False)
    period = 1.0 / config.loop.rate_hz
    extra_s = config.safety.selftest_s + AFTER_FAULT_S + config.safety.safe_ramp_s + 0.5
    recorder = SimRecorder(scenario, truth, int((scenario.duration_s + extra_s) / period) + 10,
                           lean=lean)
    fw.recorder = recorder
    ends = _EndConditions(scenario, truth, progress, period)
    wall_start = time.perf_counter()
    try:
        fw.run(on_cycle=ends)
    finally:
        io.shutdown()
    wall = time.perf_counter() - wall_start
    columns = [c.name for c in recorder.columns]
    telemetry = recorder.data()
    metrics = compute_metrics(scenario, columns, telemetry, truth, wall, ends, fw)
    snapshot = getattr(truth, "let_go_physics", None)
    let_go = None
    if snapshot is not None:
        opts = truth.opts  # type: ignore[attr-defined]
        let_go = (snapshot, opts.max_current_a, opts.physics_step_s)
    return RunResult(scenario, columns, telemetry, metrics, [c.unit for c in recorder.columns],
                     let_go)


LET_GO_STOPPED_M_S = 0.005    # the robot has stopped after the person let go: slower than this
LET_GO_CREEP_S = 10.0         # the creep after that stop is measured over this long


def let_go_metrics(telemetry: np.ndarray, col: dict[str, int], let_go_s: float | None
                   ) -> dict[str, Any]:
    """What happened after the person let go of the handle (``[sim.person] let_go_s``):
    ``let_go_speed_m_s`` (the true speed then), ``let_go_stop_distance_m`` (true travel until
    the speed first fell below 5 mm/s; null if it never did), ``let_go_stop_s`` (how long
    that took) and ``let_go_creep_m`` (how far the robot truly moved over the 10 s after
    that stop; null if the run ended sooner). All null without a let-go, or when the run
    ended before it."""
    none: dict[str, Any] = {"let_go_s": let_go_s, "let_go_speed_m_s": None,
                            "let_go_stop_distance_m": None, "let_go_stop_s": None,
                            "let_go_creep_m": None}
    if let_go_s is None or not len(telemetry):
        return none
    t = telemetry[:, col["t_s"]]             # simulated time, as the person's let_go_s
    after = np.nonzero(t >= let_go_s)[0]
    if not after.size:
        return none
    k0 = int(after[0])
    speed = np.abs(telemetry[:, col["true_speed_m_s"]])
    distance = telemetry[:, col["true_distance_m"]]
    out = dict(none)
    out["let_go_speed_m_s"] = round(float(speed[k0]), 5)
    slow = np.nonzero(speed[k0:] < LET_GO_STOPPED_M_S)[0]
    if not slow.size:
        return out
    k1 = k0 + int(slow[0])
    out["let_go_stop_distance_m"] = round(float(distance[k1] - distance[k0]), 5)
    out["let_go_stop_s"] = round(float(t[k1] - t[k0]), 4)
    later = np.nonzero(t >= t[k1] + LET_GO_CREEP_S)[0]
    if later.size:
        # how far the robot moved (its frame origin), not the path length: a held wheel's
        # micro-motion back and forth in the simulated brake's rest band is no creep
        k2 = int(later[0])
        out["let_go_creep_m"] = round(float(math.hypot(
            telemetry[k2, col["true_x_m"]] - telemetry[k1, col["true_x_m"]],
            telemetry[k2, col["true_y_m"]] - telemetry[k1, col["true_y_m"]])), 6)
    return out


#: how long before a contact the push is compared with what the brakes could hold
OVERPOWER_WINDOW_S = 2.0


def overpowered_before_contact(telemetry: np.ndarray, col: dict[str, int], period_s: float,
                               collided: bool) -> float | None:
    """For a run that ended in a collision, how long in the last :data:`OVERPOWER_WINDOW_S`
    before the contact the person and the slope together pushed the robot along its travel
    harder than all its brakes at full torque could hold (the true forces; the rolling
    drag, which would help the brakes, left out). The sweep counts a collision as forced
    when this is at least ``firmware_py.sweep.OVERPOWERED_MIN_S`` (a moment of it, a caster
    swinging through 90°, is not the robot being pushed in). ``None`` without a
    collision."""
    if not collided or not len(telemetry):
        return None
    t = telemetry[:, col["t_s"]]
    last = t >= t[-1] - OVERPOWER_WINDOW_S
    speed = telemetry[last, col["true_speed_m_s"]]
    push = (telemetry[last, col["true_person_force_n"]]
            + telemetry[last, col["true_gravity_force_n"]]) * np.sign(speed)
    beaten = (np.abs(speed) > 0.01) & (push > telemetry[last, col["true_full_brake_force_n"]])
    return round(float(np.count_nonzero(beaten)) * period_s, 4)


def _motion_residual_max(telemetry: np.ndarray, col: dict[str, int], running: np.ndarray
                         ) -> dict[str, float]:
    """The motion cross-checks' largest residuals over the RUNNING cycles before any
    contact (an obstacle's push is a force no sensor of ours measures: the F/T check rightly
    calls the motion unexplained then, and a collision has ended the run's judgement)."""
    contact = telemetry[:, col["true_clearance_m"]] <= 0.0
    if contact.any():
        running = running & (np.arange(len(running)) < int(contact.argmax()))
    if not running.any():
        return {"rate_rad_s": 0.0, "velocity_m_s": 0.0, "force_n": 0.0, "scale": 0.0}
    d = telemetry[running]
    return {
        "rate_rad_s": round(float(np.max(np.abs(d[:, col["motion_rate_residual_rad_s"]]))), 5),
        "velocity_m_s": round(float(np.max(d[:, col["motion_velocity_residual_m_s"]])), 5),
        "force_n": round(float(np.max(d[:, col["motion_force_residual_n"]])), 3),
        "scale": round(float(np.max(np.abs(d[:, col["motion_scale"]] - 1.0))), 5),
    }


def compute_metrics(scenario: ScenarioConfig, columns: list[str], telemetry: np.ndarray,
                    truth: SimTruth, wall_s: float, ends: _EndConditions, fw: Firmware
                    ) -> dict[str, Any]:
    """The metrics JSON.

    * ``lateral_rms_m`` / ``lateral_max_m`` (path law): true P's distance in y from the path,
      over the cycles in RUNNING after P has gone 0.5 m along x;
    * ``min_clearance_m``: smallest true distance of the footprint to an obstacle surface;
    * ``overpowered_s`` (a collision only): :func:`overpowered_before_contact`;
    * ``constraint_violations``: RUNNING cycles in which a commanded torque broke eq. (7)
      against the *true* wheel rate (τ·ω > 0 on a wheel the controller classified as moving,
      that truly turns faster than the simulated brake's rest band, and whose brake it asked
      for current: a zero-current command leaves only the residual drag, which opposes the
      wheel whatever sign was written) or exceeded τ_max; counted until the run's end is
      requested (the firmware's own ramp to the hold drives the brakes after that);
    * ``ended_by`` / ``ended_at_s``: what ended the run and when (before the ramp to the hold);
    * ``infeasible_fraction``: fraction of controlled cycles whose F_d was clipped;
    * ``mean_operator_force_n``: mean magnitude of the person's true force;
    * ``transitions``: the firmware's ``[t_s, from, to, reason]``; ``fault_time_s``,
      ``fault_reason``, ``stopped_after_fault_s`` (null if not stopped within 2 s) and
      ``distance_after_fault_m`` (the true travel after the fault), null without a fault.
    """
    params = scenario.params
    n = params.caster_count
    col = {c: k for k, c in enumerate(columns)}
    t = telemetry[:, col["t_s"]]
    period = 1.0 / fw.config.loop.rate_hz
    duration = float(t[-1] - t[0]) + period if len(t) else 0.0
    state = telemetry[:, col["state"]]
    running = state == State.RUNNING
    tau = np.stack([telemetry[:, col[f"brake_torque_nm_{i}"]] for i in range(n)], axis=1)
    omega = np.stack([telemetry[:, col[f"true_wheel_rate_rad_s_{i}"]] for i in range(n)], axis=1)
    sign = np.stack([telemetry[:, col[f"motion_sign_{i}"]] for i in range(n)], axis=1)
    # A wheel slower than the simulated brake's rest band is stuck: its brake torque is a
    # static holding torque of either sign, so only truly turning wheels are judged.
    turning = np.abs(omega) > truth.rest_band_rad_s
    # A command of no current asks the brake for nothing (its residual drag opposes the
    # wheel whatever the sign the controller wrote), so only a torque asked for counts.
    asked = np.stack([telemetry[:, col[f"current_a_{i}"]] for i in range(n)], axis=1) > 0.0
    bad = (np.abs(tau) > params.brake_max_torque_nm * (1 + 1e-12)) | (
        (tau * omega > 0) & (sign != 0) & turning & asked)
    # … while the controller commands: after the run's end is requested the firmware's own
    # ramp to the hold drives the brakes (as in FAULT) and the report's torques and signs
    # are the last cycle's, not what is written
    commanding = running
    if ends.ended_at_s is not None:
        commanding = running & (t < ends.ended_at_s - 1e-9)
    violations = int(np.count_nonzero(np.any(bad, axis=1) & commanding))
    mode = telemetry[:, col["mode"]]
    controlled = (mode == Mode.RUNNING) & running
    clipped = (telemetry[:, col["flags"]].astype(int) & 2) != 0
    law = scenario.controller.law
    faulted = ends.fault_time_s is not None
    end_distance = truth.distance_m
    pose = truth.true_pose()
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "source": scenario.source,
        "law": law,
        "brakes_enabled": scenario.controller.brakes_enabled,
        "seed": int(scenario.backend_options.get("seed", 0)),
        "duration_s": round(duration, 6),
        "wall_s": round(wall_s, 4),
        "realtime_factor": round(duration / wall_s, 2) if wall_s > 0 else None,
        "cycles": int(len(t)),
        "ended_by": ends.ended_by,
        "ended_at_s": None if ends.ended_at_s is None else round(ends.ended_at_s, 6),
        "collided": bool(truth.collided),
        "overpowered_s": overpowered_before_contact(telemetry, col, period,
                                                    bool(truth.collided)),
        "reached_goal": bool(truth.goal_reached),
        "stopped_by_stop_rule": bool(np.any((mode == Mode.STOP_RULE) & running)),
        "min_clearance_m": (None if not math.isfinite(truth.min_clearance_m)
                            else round(float(truth.min_clearance_m), 5)),
        "constraint_violations": violations,
        # the motion cross-checks' largest residuals in RUNNING (their bands are set from
        # these over the sweeps: docs/threat-model.md)
        "motion_residual_max": _motion_residual_max(telemetry, col, running),
        "infeasible_fraction": round(float(np.mean(clipped[controlled])) if controlled.any()
                                     else 0.0, 4),
        "mean_operator_force_n": round(float(np.mean(np.abs(
            telemetry[:, col["true_person_force_n"]]))), 3),
        "final_true_pose": [round(float(v), 4) for v in pose],
        "odometry_error_m": round(math.hypot(telemetry[-1, col["x_m"]] - pose[0],
                                             telemetry[-1, col["y_m"]] - pose[1]), 5),
        "brake_energy_j": round(float(truth.brake_work_j), 3),
        "fault": fw.fault_reason,
        "transitions": [[round(tr[0], 6), tr[1], tr[2], tr[3]] for tr in fw.transitions],
        "fault_time_s": None if not faulted else round(ends.fault_time_s or 0.0, 6),
        "fault_reason": fw.fault_reason if faulted else None,
        "stopped_after_fault_s": (None if ends.stopped_after_fault_s is None
                                  else round(ends.stopped_after_fault_s, 4)),
        "distance_after_fault_m": (None if not faulted
                                   else round(end_distance - ends.fault_distance_m, 5)),
    }
    if scenario.sweep:
        metrics["sweep"] = scenario.sweep
    person = scenario.backend_options.get("person", {})
    let_go = person.get("let_go_s") if isinstance(person, dict) else None
    metrics.update(let_go_metrics(telemetry, col, let_go))
    if law == "path":
        px = telemetry[:, col["true_p_x_m"]]
        after = (px >= px[0] + 0.5) & running
        err = telemetry[after, col["true_lateral_error_m"]]
        metrics["lateral_rms_m"] = round(float(np.sqrt(np.mean(err ** 2))), 5) if err.size else None
        metrics["lateral_max_m"] = round(float(np.max(np.abs(err))), 5) if err.size else None
    return metrics
