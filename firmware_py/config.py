"""Scenario and controller configuration: one TOML file, validated once at start-up.

A scenario file has the tables ``[scenario]`` (name, duration, control law, backend),
optionally ``[robot]`` (a full robot table; default: the shipped paper robot),
``[controller]`` (with ``[controller.path]`` and ``[controller.avoid]``; its ``start_pose``
is where odometry starts), ``[world]`` (obstacles and the robot's footprint, known to the
controller in advance as in the paper) and the backend's options table (``[sim]``, with
``[sim.person]``, or ``[hardware]``: :mod:`hal.registry` says which). Every key is checked;
an unknown key or a bad value raises :class:`control.config.ConfigError` naming
``table.key`` and the value.

The configuration dataclasses declare each field's range and unit beside it
(:func:`control.config.spec`), and :func:`control.config.from_table` reads them; only the
checks across fields are written out here.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from control import RobotParameters, paper_robot
from control.config import ConfigError, Table, from_table, parse_toml, read_text_file, spec
from hal.registry import DEFAULT_BACKEND, backend_spec, options_tables

LAWS = ("none", "path", "avoid")
SHIPPED_SCENARIOS = ("path", "avoid", "avoid_dead_ahead")


@dataclass(frozen=True)
class PathLawConfig:
    """``[controller.path]``, eq. (19)–(21): cosine path and the PD gains of the lateral
    force at P."""

    period_m: float = field(default=4.0, metadata=spec(positive=True, unit="m"))
    amplitude_m: float = field(default=0.25, metadata=spec(low=0.0, unit="m"))
    # the tuned gains (docs/tuning.md): a scenario that omits them gets these
    kp_n_per_m: float = field(default=3000.0, metadata=spec(low=0.0, unit="N/m"))
    kd_n_s_per_m: float = field(default=2000.0, metadata=spec(low=0.0, unit="N·s/m"))
    # "pd": the paper's PD force at P (eq. 21); "moment_first": the yaw acceleration that
    # gives P's normal error ë = −ω²e − 2ζωė, with the path's curvature fed forward
    # (previewed by preview_s), the person's measured moment compensated and the moment
    # given priority in the allocation (docs/control.md#the-moment-first-path-law)
    form: str = field(default="moment_first", metadata=spec(choices=("pd", "moment_first")))
    bandwidth_rad_s: float = field(default=3.0, metadata=spec(positive=True, high=50.0,
                                                              unit="rad/s"))
    damping_ratio: float = field(default=1.0, metadata=spec(positive=True, high=5.0))
    preview_s: float = field(default=0.1, metadata=spec(low=0.0, high=1.0, unit="s"))
    # the steepest angle to the path P comes back at (a large error is closed along a line)
    approach_deg: float = field(default=20.0, metadata=spec(positive=True, high=80.0,
                                                            unit="deg"))
    # the carried load's radius of gyration about the rigid wheel the yaw inertia is
    # estimated with (inertia + load × radius²; the load's mass is the load estimate's)
    load_radius_m: float = field(default=0.35, metadata=spec(low=0.0, high=2.0, unit="m"))


@dataclass(frozen=True)
class AvoidLawConfig:
    """``[controller.avoid]``, eq. (24)–(26) potential field, and the independent stop
    rule."""

    influence_m: float = field(default=0.8, metadata=spec(positive=True, unit="m"))
    gain: float = field(default=8.0, metadata=spec(low=0.0))
    # obstacles grown by this for P's potential (0 = paper)
    inflation_m: float = field(default=0.0, metadata=spec(low=0.0, unit="m"))
    stop_rule: bool = True
    stop_clearance_m: float = field(default=0.05, metadata=spec(low=0.0, unit="m"))
    # the share of the brakes' nominal force the stop rule counts on: the brakes' gain
    # spreads (±15 % unless calibrated), and a person braked keeps pushing, harder
    capacity_factor: float = field(default=0.8, metadata=spec(positive=True, high=1.0))
    # the brakes' torque lag (a first-order time constant, the coil's included) the stop
    # rule's stopping distance plans with; assumed until `casterbrake calibrate brake-lag`
    # measures it (then the slowest brake's × BRAKE_LAG_MARGIN: apply_calibration)
    brake_lag_s: float = field(default=0.3, metadata=spec(low=0.0, high=1.0, unit="s"))
    # the stop barrier (docs/control.md#the-stop-barrier): brake, before the stop rule
    # must, just enough that the clearance left over the stopping distance falls no faster
    # than this rate times itself (γ of ḣ ≥ −γh); 0 = off, the stop rule alone
    barrier_rate_per_s: float = field(default=2.0, metadata=spec(low=0.0, high=100.0,
                                                                   unit="1/s"))
    # … planning against the strongest push of about this long (a decaying peak; 0 = the
    # push of the moment only)
    barrier_push_memory_s: float = field(default=10.0, metadata=spec(low=0.0, high=600.0,
                                                                       unit="s"))


@dataclass(frozen=True)
class ControllerConfig:
    """``[controller]``; ``law`` comes from ``[scenario]``, ``obstacles`` and ``footprint_m``
    from ``[world]``. ``start_pose`` is where the controller's odometry starts (and, unless
    ``[sim] start_pose`` says otherwise, where the simulated robot really starts)."""

    rate_hz: float = field(default=1000.0, metadata=spec(low=10.0, high=10000.0, unit="Hz"))
    law: str = field(default="none", metadata=spec(elsewhere="scenario.law"))
    brakes_enabled: bool = True
    rate_window: int = field(default=10, metadata=spec(low=1, high=1000, unit="cycles"))
    # brake assist: while the person holds the robot back (their force against the
    # travel, above 0.05 m/s) the brakes add this many times their force (0 = off); and
    # above max_speed_m_s (a runaway downhill) they brake overspeed_gain × the excess
    brake_assist: float = field(default=1.0, metadata=spec(low=0.0, high=10.0))
    max_speed_m_s: float = field(default=1.2, metadata=spec(positive=True, high=5.0,
                                                            unit="m/s"))
    overspeed_gain_n_s_per_m: float = field(default=200.0, metadata=spec(
        low=0.0, high=10000.0, unit="N·s/m"))
    # the load the robot is rated to carry: until the load estimate has seen the robot
    # start off (control.estimation), the stop rule assumes this much on board
    max_load_kg: float = field(default=40.0, metadata=spec(low=0.0, high=1000.0, unit="kg"))
    # the motion classifier's rest band; stop ≤ start is checked in parse_scenario
    start_threshold_rad_s: float = field(default=0.2, metadata=spec(positive=True, unit="rad/s"))
    stop_threshold_rad_s: float = field(default=0.1, metadata=spec(positive=True, unit="rad/s"))
    regularisation: float = field(default=0.0, metadata=spec(low=0.0))
    # W diagonal; None = M⁻¹
    allocation_weight: tuple[float, float] | None = None
    handle_m: tuple[float, float] = (-0.3, 0.0)
    ft_mount_yaw_rad: float = field(default=0.0, metadata=spec(
        key="ft_mount_yaw_deg", convert=math.radians, low=-360.0, high=360.0, unit="deg"))
    ft_bias: tuple[float, ...] = field(default=(0.0,) * 6, metadata=spec(length=6,
                                                                         unit="N, N·m"))
    # one per caster: read with the robot's caster count (parse_scenario)
    pivot_zero_counts: tuple[int, ...] = field(default=(), metadata=spec(
        elsewhere="controller.pivot_zero_counts, one per caster"))
    start_pose: tuple[float, float, float] = field(default=(0.0, 0.0, 0.0),
                                                   metadata=spec(unit="m, m, rad"))
    path: PathLawConfig = field(default_factory=PathLawConfig)
    avoid: AvoidLawConfig = field(default_factory=AvoidLawConfig)
    obstacles: tuple[tuple[float, float, float], ...] = field(
        default=(), metadata=spec(elsewhere="world.obstacles"))
    footprint_m: tuple[float, float, float, float] = field(
        default=(-0.35, 0.65, -0.3, 0.3), metadata=spec(elsewhere="world.footprint_m"))
    # watchdog: a wheel count jump faster than this (rad/s) is a glitch, not motion
    # (at most 200 rad/s: 10 m/s at r = 0.05 m, twice a sprint)
    max_wheel_rate_rad_s: float = field(default=100.0, metadata=spec(positive=True, high=200.0,
                                                                     unit="rad/s"))
    # ... and a pivot angle changing faster than this (a caster swivels at a few rad/s;
    # 50 leaves room for a flip at a walk) is a glitch or a corrupt frame
    max_pivot_rate_rad_s: float = field(default=50.0, metadata=spec(positive=True, high=100.0,
                                                                    unit="rad/s"))
    # the kinematic cross-check: the residual of the caster rates' rigid-body fit (m/s,
    # low-passed over kinematic_tau_s) beyond kinematic_band_m_s + kinematic_band_ratio ×
    # the wheels' rim speed for longer than kinematic_hold_s is a FAULT (a pivot angle
    # off, a wheel slipping, a frame that lies); false turns it off
    kinematic_check: bool = True
    # bounded so that no value switches the check off (issue #23): a band of 0.2 m/s is a
    # fifth of a walk, 0.3 of the rim speed a caster a third off; a longer hold than 1 s
    # lets a robot at 1 m/s roll a metre on a lying frame
    kinematic_band_m_s: float = field(default=0.01, metadata=spec(positive=True, high=0.2,
                                                                  unit="m/s"))
    kinematic_band_ratio: float = field(default=0.05, metadata=spec(low=0.0, high=0.3))
    kinematic_tau_s: float = field(default=0.05, metadata=spec(positive=True, high=1.0,
                                                                unit="s"))
    kinematic_hold_s: float = field(default=0.2, metadata=spec(low=0.0, high=1.0, unit="s"))
    # hands off: the horizontal |F_h| (not z: a bag on the handle weighs too) below this force
    # (N) for hands_off_time_s brakes to a stop and holds. The time is what a
    # walking-speed robot rolls before it brakes: 0.01 s is 1 cm at 1 m/s, ten F/T samples
    # (the sensor's noise, 0.1 N, never stays 2.5 N off for ten). 0.05 s left 19 of the 389
    # feasible slope runs of 500 stopping 2-5 cm past 0.3 m, where 0.01 s leaves 3 of 385,
    # with the path and avoid sweeps unchanged (docs/control.md#hands-off)
    # No value turns it off (issue #23): at least 1 N (ten times the sensor's noise: a bar
    # under the noise never sees the hands leave), and at most 20 N, below the push a walk
    # needs (10–90 N in the sweeps; a higher bar brakes a person who pushes, the safe side,
    # but would hide a drifting sensor's bias under it); at most 0.5 s (0.5 m at 1 m/s)
    hands_off_force_n: float = field(default=2.5, metadata=spec(low=1.0, high=20.0,
                                                                unit="N"))
    hands_off_time_s: float = field(default=0.01, metadata=spec(low=0.0, high=0.5, unit="s"))
    # with the grip switch open the handle's horizontal force (low-passed over 0.1 s) must
    # be near its zero: beyond this for grip_open_hold_s it is a drifting or stuck F/T
    # sensor, a FAULT (issue #23). 5 N is above what the sweeps' drift (≤ 0.02 N/s an axis)
    # reaches in a 120 s run and below the 30 N of a bias left in a calibration. The hold
    # costs no safety (with the grip open the brakes hold): 1 s rides out the handle's and a
    # hanging bag's swing as the robot stops
    grip_open_force_n: float = field(default=5.0, metadata=spec(low=1.0, high=20.0, unit="N"))
    grip_open_hold_s: float = field(default=1.0, metadata=spec(low=0.05, high=5.0, unit="s"))
    # the motion cross-checks of issue #23 (firmware_py/motion_check.py), on a robot with an
    # IMU: the gyro's yaw rate against the encoders' (low-passed over 0.05 s), the IMU's
    # velocity (its acceleration, leaky-integrated, following the encoders' over 0.5 s)
    # against the encoders', and the IMU's acceleration against the F/T push over the
    # robot's mass range. Each beyond its band (plus a ratio of the motion's own size) for
    # motion_hold_s is a FAULT naming the sensor the other two outvote. The bands' sizes
    # were measured on the sweeps' noise (docs/threat-model.md); the bounds keep each below
    # what a wrong sensor does in 0.3 m
    motion_check: bool = True
    motion_rate_band_rad_s: float = field(default=0.05, metadata=spec(positive=True,
                                                                      high=0.3, unit="rad/s"))
    motion_velocity_band_m_s: float = field(default=0.06, metadata=spec(positive=True,
                                                                        high=0.3, unit="m/s"))
    motion_band_ratio: float = field(default=0.1, metadata=spec(low=0.0, high=0.3))
    # the encoders' changes of velocity against the IMU's, as a ratio: beyond 1 ± this
    motion_scale_band: float = field(default=0.08, metadata=spec(positive=True, high=0.09))
    motion_force_band_n: float = field(default=10.0, metadata=spec(positive=True, high=100.0,
                                                                   unit="N"))
    motion_hold_s: float = field(default=0.1, metadata=spec(low=0.0, high=0.5, unit="s"))


@dataclass(frozen=True)
class ScenarioConfig:
    name: str
    description: str
    duration_s: float
    params: RobotParameters
    controller: ControllerConfig
    backend: str
    backend_options: dict[str, Any]
    end_at_goal: bool
    source: str
    # [sweep]: where a generated scenario came from (family, seed, the values drawn); kept
    # as recorded, for the run's metrics JSON (firmware_py/sweep.py)
    sweep: dict[str, Any] = field(default_factory=dict)


def _sweep_record(root: Table) -> dict[str, Any]:
    """``[sweep]``: ``family`` (a string), ``seed`` (an integer) and ``parameters`` (a table
    of numbers, strings, booleans and lists of them: the values drawn)."""
    sw = root.table("sweep", {})
    if not sw.has("family"):
        sw.done()
        return {}
    record: dict[str, Any] = {"family": sw.string("family"), "seed": sw.integer("seed")}
    drawn = sw.table("parameters", {})
    values = {}
    for key in list(drawn.data):
        value = drawn.value(key)
        if not _plain(value):
            raise drawn.error(key, value, "must be a number, string, boolean or a list of them")
        values[key] = value
    drawn.done()
    record["parameters"] = values
    sw.done()
    return record


def _plain(value: Any) -> bool:
    if isinstance(value, list):
        return all(_plain(v) for v in value)
    if isinstance(value, float):
        return math.isfinite(value)
    return isinstance(value, (str, bool, int))


def parse_scenario(document: dict[str, Any], source: str = "<table>") -> ScenarioConfig:
    """Validate a whole scenario document (already parsed from TOML) and the backend's
    options in it (by the backend's validator, opening no device). Errors are
    :class:`ConfigError` naming the field."""
    # errors name the file, when there is one
    root = Table(document, "", source=None if source.startswith("<") else source)
    sc = root.table("scenario")
    name = sc.string("name")
    description = sc.string("description", "")
    duration = sc.number("duration_s", positive=True, high=3600.0)
    law = sc.string("law", "none", choices=LAWS)
    end_at_goal = sc.boolean("end_at_goal", law == "avoid")
    backend = backend_spec(sc.string("backend", DEFAULT_BACKEND), "scenario.backend")
    sc.done()

    if root.has("robot"):
        try:
            params = RobotParameters.from_table(root.value("robot"))
        except ConfigError as exc:
            raise exc.located(root.source) from None
    else:
        params = paper_robot()
    n = params.caster_count

    world = root.table("world", {})
    obstacles = world.obstacles("obstacles")
    footprint = world.rectangle("footprint_m", ControllerConfig.footprint_m)
    world.done()

    c = root.table("controller", {})
    ctrl = from_table(ControllerConfig, c, law=law, obstacles=obstacles, footprint_m=footprint,
                      pivot_zero_counts=c.int_list("pivot_zero_counts", n, (0,) * n))
    if ctrl.stop_threshold_rad_s > ctrl.start_threshold_rad_s:
        raise c.error("stop_threshold_rad_s", ctrl.stop_threshold_rad_s,
                      f"must be ≤ start_threshold_rad_s = {ctrl.start_threshold_rad_s}")

    # Any document may carry the options of every kind of backend (a robot's file keeps its
    # [sim] tables for trying it on the simulator); the backend's own table is used.
    for table_name in options_tables():
        if not isinstance(root.value(table_name, {}), Mapping):
            raise root.error(table_name, document[table_name], "must be a table")
    options = copy.deepcopy(dict(root.value(backend.options_table, {})))
    if not backend.drives_hardware:
        # The simulated world gets the obstacles and footprint of [world], and by default the
        # start pose, handle, sensor mounting and pivot zeros the controller believes in (a
        # scenario may make them differ, to test the controller against a wrong belief).
        options.setdefault("obstacles", [list(o) for o in obstacles])
        options.setdefault("footprint_m", list(footprint))
        options.setdefault("start_pose", list(ctrl.start_pose))
        options.setdefault("handle_m", list(ctrl.handle_m))
        ft = options.setdefault("ft", {})
        if isinstance(ft, dict):
            ft.setdefault("mount_yaw_deg", math.degrees(ctrl.ft_mount_yaw_rad))
        encoders = options.setdefault("encoders", {})
        if isinstance(encoders, dict):
            encoders.setdefault("pivot_zero_counts", list(ctrl.pivot_zero_counts))
    sweep = _sweep_record(root)
    root.done()
    # validate the backend table now, so a bad file fails before anything runs
    backend.validate(params, options)
    return ScenarioConfig(name=name, description=description, duration_s=duration,
                          params=params, controller=ctrl, backend=backend.name,
                          backend_options=options, end_at_goal=end_at_goal, source=source,
                          sweep=sweep)


def load_scenario(name_or_path: str) -> ScenarioConfig:
    """A shipped scenario by name (``path``, ``avoid``, ``avoid_dead_ahead``) or a TOML file.

    A missing file or a TOML syntax error raises :class:`ConfigError` naming the file.
    """
    document, source = read_document(name_or_path, SHIPPED_SCENARIOS, "scenarios", "scenario")
    return parse_scenario(document, source)


def read_document(name: str, shipped: tuple[str, ...], folder: str,
                  field: str = "config") -> tuple[dict[str, Any], str]:
    """Parse a shipped TOML file (``firmware_py/<folder>/<name>.toml``) by name, or a file by
    path. Errors name the file (or ``field``) and say what is wrong."""
    if name in shipped:
        text = resources.files("firmware_py").joinpath(f"{folder}/{name}.toml").read_text("utf-8")
        source = f"shipped:{name}"
    else:
        try:
            text = read_text_file(name, field)
        except ConfigError as exc:
            raise ConfigError(field, name, f"{exc.reason} (shipped: {', '.join(shipped)})",
                              source="config") from None
        source = name
    return parse_toml(text, field, name), source


# ------------------------------------------------------------------ firmware configuration


@dataclass(frozen=True)
class LoopConfig:
    """``[loop]``; ``rate_hz`` defaults to the controller's."""

    rate_hz: float = field(default=1000.0, metadata=spec(low=10.0, high=10000.0, unit="Hz"))
    # skip missed cycles | "catch_up": run them at once
    overrun_policy: str = field(default="skip", metadata=spec(choices=("skip", "catch_up")))
    # this many overruns in a row is a fault
    overrun_fault_streak: int = field(default=50, metadata=spec(low=1, high=1000,
                                                                unit="cycles"))
    # overrun warnings at most this often
    warn_interval_s: float = field(default=1.0, metadata=spec(positive=True, unit="s"))


@dataclass(frozen=True)
class SafetyConfig:
    """``[safety]``."""

    # default (None): the amplifiers' safe current; at least half the brakes' rated current
    # (checked in parse_firmware, which knows the robot): the hold must hold the robot
    safe_current_a: float | None = field(default=None, metadata=spec(positive=True, unit="A"))
    # FAULT/STOPPING: ramp to the hold over this time (at most a second: a FAULT brakes now)
    safe_ramp_s: float = field(default=0.1, metadata=spec(low=0.0, high=1.0, unit="s"))
    # SELFTEST: read every device for this long
    selftest_s: float = field(default=0.05, metadata=spec(positive=True, high=10.0, unit="s"))
    # a cycle that starts later than this after the previous one is a FAULT: for that long
    # the brakes had no fresh command (the I/O node's own watchdog is 20 ms)
    # a reset counts only once the FAULT has held this long (one landing as the FAULT
    # begins was not made in answer to it)
    reset_min_fault_s: float = field(default=0.1, metadata=spec(low=0.05, high=10.0,
                                                                unit="s"))
    # … and clears it only once the cause has been absent this long: the reset's self-test
    # reads every device for it, and any error in that time is the FAULT again (issue #23: a
    # SIGHUP every 10 ms cleared a FAULT 0.09 s after it began, its cause gone by itself)
    reset_clear_s: float = field(default=1.0, metadata=spec(low=0.5, high=10.0, unit="s"))
    # true: SIGHUP / `casterbrake reset` resets by themselves (a bench, the simulator);
    # false: they only arm a reset the I/O node's reset button completes. Default: false on
    # a backend that drives hardware, true on a simulated one (parse_firmware). True on
    # hardware is refused on a robot without a grip switch, false on one without a button
    software_reset: bool | None = None
    max_cycle_gap_s: float = field(default=0.05, metadata=spec(positive=True, high=0.1,
                                                                 unit="s"))


@dataclass(frozen=True)
class TelemetryConfig:
    """``[telemetry]``."""

    enabled: bool = True
    folder: str = "out/run"
    # records in the ring (16 s at 1 kHz); at most 262 144 (4.4 min, tens of MB)
    capacity: int = field(default=16384, metadata=spec(low=16, high=262144, unit="records"))
    # a run's records go in segments of at most this size; the runs under the folder are
    # kept to the retention (the oldest go first)
    segment_mb: float = field(default=64.0, metadata=spec(low=1.0, high=4096.0, unit="MiB"))
    retention_mb: float = field(default=2048.0, metadata=spec(low=1.0, high=1e6, unit="MiB"))
    # the robot's name in the log, on the live stream and on the fleet network (Zenoh key
    # casterbrake/<robot_id>/...): letters, digits, - and _ ("" = this computer's hostname)
    robot_id: str = ""
    # the live stream's AF_UNIX socket, which `casterbrake bridge` reads ("" = no stream)
    live_socket: str = ""
    # where the MCAP log is encoded and the live stream served: "process", a process of its
    # own (the default: off the loop's interpreter, see firmware_py/log_process.py), or
    # "thread", a thread of the firmware's (tests, and a computer that cannot spawn)
    writer: str = field(default="process", metadata=spec(choices=("process", "thread")))
    # the pose (/tf, /pose) and the state (/state) channels' rates; every cycle is on /cycle
    pose_rate_hz: float = field(default=50.0, metadata=spec(low=1.0, high=1000.0, unit="Hz"))
    state_rate_hz: float = field(default=10.0, metadata=spec(low=0.1, high=100.0, unit="Hz"))


@dataclass(frozen=True)
class FirmwareConfig:
    scenario: ScenarioConfig          # with the calibration's values applied
    loop: LoopConfig
    realtime: object
    safety: SafetyConfig
    telemetry: TelemetryConfig
    source: str
    calibration: Any = None           # control.calibration_file.Calibration, or None
    calibration_file: str | None = None
    lock_file: str | None = None      # see firmware_py/instance_lock.py
    state_file: str | None = None     # the restart interlock, firmware_py/fault_store.py


FIRMWARE_TABLES = ("firmware", "loop", "realtime", "safety", "telemetry", "calibration")


#: the stop rule plans with the slowest measured brake lag times this (a fit's scatter over
#: repeats is a few per cent; the powder's warm-up and wear move it more)
BRAKE_LAG_MARGIN = 1.25


def planned_brake_lag_s(lags_s) -> float:
    """The lag the stop rule plans with, from each brake's measured one: the slowest
    × :data:`BRAKE_LAG_MARGIN`, at most ``avoid.brake_lag_s``'s 1 s bound."""
    return min(1.0, max(lags_s) * BRAKE_LAG_MARGIN)


def apply_calibration(scenario: ScenarioConfig, cal) -> ScenarioConfig:
    """The scenario with the calibration's F/T bias and pivot zeros in the controller's
    config, and the stop rule planning with the measured brake lag (the slowest brake's,
    times :data:`BRAKE_LAG_MARGIN`, instead of the assumed ``avoid.brake_lag_s``); the
    brake curves go to the controller itself (:func:`brake_curves`)."""
    changes: dict[str, Any] = {}
    if cal.ft_bias is not None:
        changes["ft_bias"] = tuple(cal.ft_bias)
    if cal.pivot_zero_counts is not None:
        changes["pivot_zero_counts"] = tuple(cal.pivot_zero_counts)
    lags = cal.brake_lag_s
    if lags:
        changes["avoid"] = dataclasses.replace(
            scenario.controller.avoid, brake_lag_s=planned_brake_lag_s(lags))
    controller = dataclasses.replace(scenario.controller, **changes)  # type: ignore[arg-type]
    return dataclasses.replace(scenario, controller=controller)


def brake_curves(config: FirmwareConfig):
    """Per-brake current ↔ torque maps from the calibration, or None (nominal linear)."""
    cal = config.calibration
    if cal is None or cal.brakes is None:
        return None
    return [b.curve() for b in cal.brakes]


def calibration_path(file: str, base_dir: Path | None) -> Path:
    """``[calibration] file``: relative to the config file's folder (the current folder for
    the shipped configs). The firmware and `casterbrake calibrate` both resolve it here."""
    path = Path(file)
    return base_dir / path if base_dir is not None and not path.is_absolute() else path


def config_dir(source: str) -> Path | None:
    return Path(source).parent if source and not source.startswith(("shipped:", "<")) else None


#: how far a calibrated brake's gain may be from the robot file's rated gain (the sweeps
#: draw ±15 %; a unit beyond ±30 % is not a ZKG-20YN in working order)
BRAKE_GAIN_TOLERANCE = 0.3


def _calibration(root: Table, scenario: ScenarioConfig, base_dir: Path | None):
    """``[calibration] file`` and ``required`` (default: if the backend's spec says it needs
    one, i.e. on the hardware backends). A named file must exist, be intact and be this
    robot's; a required one must have every section the controller uses."""
    from .calibration_store import check_robot, load
    ct = root.table("calibration", {})
    file = ct.string("file", "") or None
    required = ct.boolean("required", backend_spec(scenario.backend).needs_calibration)
    ct.done()
    if file is None:
        if required:
            raise ConfigError("calibration.file", None,
                              f"missing: backend {scenario.backend!r} needs the robot's "
                              "calibration (`casterbrake calibrate ...` writes it)",
                              source="calibration")
        return None, None
    path = calibration_path(file, base_dir)
    cal = load(path)
    check_robot(cal, scenario.params.name, scenario.params.caster_count, path)
    # the robot file bounds what a calibration may say: a brake table beyond the brake's
    # top torque (plus a margin for a strong unit) is another brake's, or a bad fit
    top = 1.25 * scenario.params.brake_max_torque_nm
    for k, b in enumerate(cal.brakes or ()):
        worst = max(max(b.torque_nm), b.residual_torque_nm)
        if not worst <= top:
            raise ConfigError(f"brake[{k}].torque_nm", worst,
                              f"in {path}: beyond 1.25 × the robot's brake_max_torque_nm "
                              f"({top:g} N·m): not this robot's brake", source="calibration")
    # … and a brake stronger or weaker per ampere than the rated one ±30 % is another
    # brake's or a bad fit too (issue #23: a table reaching 2 N·m at a tenth of the current
    # was taken, and the stop rule planned on it). Every point of the table against the
    # rated line from its first point, clipped at the brake's top torque (a table run past
    # the rated current flattens there): no point may rise faster than 1.3 × the rated
    # gain, none may fall below 0.7 × the rated rise
    p = scenario.params
    nominal = (p.brake_max_torque_nm - p.brake_residual_torque_nm) / p.brake_rated_current_a
    headroom = p.brake_max_torque_nm - p.brake_residual_torque_nm
    low, high = 1.0 - BRAKE_GAIN_TOLERANCE, 1.0 + BRAKE_GAIN_TOLERANCE
    for k, b in enumerate(cal.brakes or ()):
        c0, t0 = b.current_a[0], b.torque_nm[0]
        for c, t in zip(b.current_a[1:], b.torque_nm[1:], strict=True):
            rise, rated = t - t0, min(nominal * (c - c0), headroom)
            if not low * rated <= rise <= high * nominal * (c - c0):
                raise ConfigError(f"brake[{k}].torque_nm", round(t, 4),
                                  f"in {path}: {t:.3g} N·m at {c:.3g} A rises {rise:.3g} N·m "
                                  f"from the table's first point, where the rated gain "
                                  f"({nominal:.3g} N·m/A ±{BRAKE_GAIN_TOLERANCE:.0%}, at "
                                  f"most to {p.brake_max_torque_nm:g} N·m) gives "
                                  f"{low * rated:.3g}…{high * nominal * (c - c0):.3g}: not "
                                  "this robot's brake, or a bad fit", source="calibration")
    if cal.encoders is not None and not cal.encoders["passed"]:
        raise ConfigError("encoders.passed", False,
                          f"the last encoder check in {path} failed: fix the wiring "
                          "and run `casterbrake calibrate encoders` again", source="calibration")
    if required and cal.missing():
        raise ConfigError("calibration.file", str(path),
                          f"has no {', '.join(cal.missing())} section(s) yet: run "
                          "`casterbrake calibrate` for them", source="calibration")
    return cal, str(path)


ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_robot_id(robot_id: str, name: str, source: str | None = None) -> None:
    """A robot id is one Zenoh key chunk and one file-name part: 1–64 of A–Z a–z 0–9 - _
    ("" is allowed: the hostname, cleaned, see :func:`robot_id`)."""
    if robot_id and not ROBOT_ID.fullmatch(robot_id):
        raise ConfigError(name, robot_id, "must be 1–64 letters, digits, '-' or '_' (it "
                          "is a Zenoh key chunk: no '/', '*', '$', '?', '#')", source=source)


def robot_id(configured: str) -> str:
    """The configured id, or this computer's hostname made a valid one."""
    if configured:
        return configured
    import socket
    name = re.sub(r"[^A-Za-z0-9_-]", "-", socket.gethostname().split(".")[0])[:64]
    return name or "robot"


SHIPPED_CONFIGS = ("robot",)
# the restart interlock on the robot, by default (the unit's StateDirectory)
HARDWARE_STATE_FILE = "/var/lib/casterbrake/state.json"


#: the settings that turn a safety function off when false or 0: a bench's or a
#: simulation's, never the robot's (issue #23: ``kinematic_check = false`` was taken on
#: hardware, exit 0)
SAFETY_SWITCHES = (
    ("controller.kinematic_check", lambda c: c.kinematic_check,
     "the encoders' kinematic cross-check"),
    ("controller.motion_check", lambda c: c.motion_check,
     "the motion cross-checks (encoders, IMU, F/T)"),
    ("controller.brakes_enabled", lambda c: c.brakes_enabled, "the brakes"),
    ("controller.avoid.stop_rule", lambda c: c.avoid.stop_rule, "the stop rule"),
    ("controller.overspeed_gain_n_s_per_m", lambda c: c.overspeed_gain_n_s_per_m,
     "the overspeed brake (a runaway downhill)"),
)


def _refuse_checks_off(scenario: ScenarioConfig, realtime: Any, source: str) -> None:
    """On a backend that drives hardware no safety function is switched off, and
    ``[realtime] cpu_affinity`` names only CPUs this machine has."""
    if backend_spec(scenario.backend).drives_hardware:
        for key, setting, what in SAFETY_SWITCHES:
            value = setting(scenario.controller)
            if not value:
                raise ConfigError(key, value, f"switches {what} off, which only a simulated "
                                              f"backend allows (the backend is "
                                              f"{scenario.backend!r})", source=source)
    if realtime.cpu_affinity:
        # the CPUs that exist, not this process's mask: an isolated core (isolcpus=) is in
        # no process's default mask, yet pinning to it is the point (realtime.apply reports
        # a pinning the kernel refuses)
        count = os.cpu_count() or 1
        missing = sorted(c for c in set(realtime.cpu_affinity) if c >= count)
        if missing:
            raise ConfigError("realtime.cpu_affinity", list(realtime.cpu_affinity),
                              f"CPU {', '.join(map(str, missing))} does not exist (this "
                              f"machine has CPUs 0–{count - 1})", source=source)


def _resolve_reset(safety: SafetyConfig, scenario: ScenarioConfig, source: str
                   ) -> SafetyConfig:
    """``[safety] software_reset``: unset, false on a backend that drives hardware and true
    on a simulated one. On hardware a reset by a signal alone is a bench's way, refused on
    a robot without a grip switch; one that needs the reset button is refused on a robot
    without one (nothing could clear its FAULT)."""
    params = scenario.params
    hardware = backend_spec(scenario.backend).drives_hardware
    software = safety.software_reset
    if software is None:
        software = not hardware
    if software and hardware and not params.grip_switch:
        raise ConfigError("safety.software_reset", True,
                          "a reset by SIGHUP alone needs the grip switch (robot.grip_switch): "
                          "without it any process with signal rights counts as a person",
                          source=source)
    if not software and not params.reset_button:
        raise ConfigError("safety.software_reset", False,
                          "the robot file has no reset button (robot.reset_button): nothing "
                          "could complete a reset (a bench may set software_reset = true)",
                          source=source)
    return dataclasses.replace(safety, software_reset=software)


def parse_firmware(document: dict[str, Any], source: str = "<table>") -> FirmwareConfig:
    """A firmware config: ``[firmware] scenario = NAME|FILE`` names the scenario document
    (robot, controller, world, sim) which the file's own ``[robot]``, ``[controller]``,
    ``[world]``, ``[sim]`` tables override key by key; plus ``[loop]``, ``[realtime]``,
    ``[safety]``, ``[telemetry]`` (the scenario's tables are checked by
    :func:`parse_scenario`, on the merged document). Every key is checked."""
    root = Table(document, "", source=None if source.startswith("<") else source)
    fw = root.table("firmware", {})
    base_name = fw.string("scenario", "path")
    lock_file = fw.string("lock_file", "") or None
    # the restart interlock's file (firmware_py/fault_store.py); relative to the config's
    # folder; none by default (the unit passes --state-file)
    state_file = fw.string("state_file", "") or None
    folder = config_dir(source)
    if state_file is not None and folder is not None:
        state_file = str(folder / state_file)
    fw.done()
    base = _scenario_text(base_name)
    merged = _merge(base, {k: v for k, v in document.items() if k not in FIRMWARE_TABLES})
    scenario = parse_scenario(merged, f"{source} (scenario {base_name})")

    from .realtime import RealtimeConfig
    loop = from_table(LoopConfig, root.table("loop", {}),
                      defaults={"rate_hz": scenario.controller.rate_hz})
    realtime = from_table(RealtimeConfig, root.table("realtime", {}))
    safety = from_table(SafetyConfig, root.table("safety", {}))
    _refuse_checks_off(scenario, realtime, source)
    safety = _resolve_reset(safety, scenario, source)
    rated = scenario.params.brake_rated_current_a
    if safety.safe_current_a is not None and not (
            0.5 * rated <= safety.safe_current_a <= rated):
        raise ConfigError("safety.safe_current_a", safety.safe_current_a,
                          f"must be {0.5 * rated:g}…{rated:g} A (half to all of the brakes' "
                          "rated current): the hold must hold the robot", source=source)
    telemetry = from_table(TelemetryConfig, root.table("telemetry", {}))
    check_robot_id(telemetry.robot_id, "telemetry.robot_id", source)
    if telemetry.live_socket and len(telemetry.live_socket.encode()) > 100:
        raise ConfigError("telemetry.live_socket", telemetry.live_socket,
                          "an AF_UNIX path must be under 100 bytes", source=source)
    calibration, calibration_file = _calibration(root, scenario, config_dir(source))
    if calibration is not None:
        scenario = apply_calibration(scenario, calibration)
    return FirmwareConfig(scenario=scenario, loop=loop, realtime=realtime, safety=safety,
                          telemetry=telemetry, source=source, calibration=calibration,
                          calibration_file=calibration_file,
                          lock_file=lock_file or backend_spec(scenario.backend).default_lock_file,
                          state_file=state_file or (HARDWARE_STATE_FILE if backend_spec(
                              scenario.backend).drives_hardware else None))


def load_telemetry_config(name_or_path: str | None) -> TelemetryConfig:
    """Only the ``[telemetry]`` table of a firmware config, checked as the firmware checks
    it: what ``casterbrake bridge`` needs (it must not need the calibration file or the
    devices the firmware's other tables name, which its unit cannot read)."""
    document, source = read_document(name_or_path or "robot", SHIPPED_CONFIGS, "configs",
                                     "--config")
    root = Table(document, "", source=None if source.startswith("<") else source)
    telemetry = from_table(TelemetryConfig, root.table("telemetry", {}))
    check_robot_id(telemetry.robot_id, "telemetry.robot_id", source)
    return telemetry


def load_firmware_config(name_or_path: str | None) -> FirmwareConfig:
    """The shipped ``robot`` config (paper robot, sim backend, path scenario) or a file."""
    document, source = read_document(name_or_path or "robot", SHIPPED_CONFIGS, "configs",
                                     "--config")
    return parse_firmware(document, source)


def _scenario_text(name: str) -> dict[str, Any]:
    return read_document(name, SHIPPED_SCENARIOS, "scenarios", "firmware.scenario")[0]


def _merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out
