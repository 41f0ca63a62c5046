"""Scenario and controller configuration: one TOML file, validated once at start-up.

A scenario file has the tables ``[scenario]`` (name, duration, control law), optionally
``[robot]`` (a full robot table; default: the shipped paper robot), ``[controller]`` (with
``[controller.path]`` and ``[controller.avoid]``), ``[world]`` (obstacles and the robot's
footprint, known to the controller in advance as in the paper) and ``[sim]`` (the sim
backend's options, with ``[sim.person]``). Every key is checked; an unknown key or a bad
value raises :class:`hal.errors.ConfigurationError` naming ``table.key`` and the value.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from control import ParameterError, RobotParameters, paper_robot
from hal.errors import ConfigurationError
from hal.tables import Table

LAWS = ("none", "path", "avoid")
SHIPPED_SCENARIOS = ("path", "avoid", "avoid_dead_ahead")


@dataclass(frozen=True)
class PathLawConfig:
    """Eq. (19)–(21): cosine path and the PD gains of the lateral force at P."""

    period_m: float = 4.0
    amplitude_m: float = 0.25
    kp_n_per_m: float = 300.0
    kd_n_s_per_m: float = 60.0


@dataclass(frozen=True)
class AvoidLawConfig:
    """Eq. (24)–(26) potential field, and the independent stop rule."""

    influence_m: float = 0.8
    gain: float = 8.0
    inflation_m: float = 0.0        # obstacles grown by this for P's potential (0 = paper)
    stop_rule: bool = True
    stop_clearance_m: float = 0.05
    brake_lag_s: float = 0.15      # command → full torque, for the stop rule's stopping distance


@dataclass(frozen=True)
class ControllerConfig:
    rate_hz: float = 1000.0
    law: str = "none"
    brakes_enabled: bool = True
    rate_window: int = 10
    start_threshold_rad_s: float = 0.2
    stop_threshold_rad_s: float = 0.1
    regularisation: float = 0.0
    allocation_weight: tuple[float, float] | None = None     # W diagonal; None = M⁻¹
    handle_m: tuple[float, float] = (-0.3, 0.0)
    ft_mount_yaw_rad: float = 0.0
    ft_bias: tuple[float, ...] = (0.0,) * 6
    pivot_zero_counts: tuple[int, ...] = ()
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    path: PathLawConfig = field(default_factory=PathLawConfig)
    avoid: AvoidLawConfig = field(default_factory=AvoidLawConfig)
    obstacles: tuple[tuple[float, float, float], ...] = ()
    footprint_m: tuple[float, float, float, float] = (-0.35, 0.65, -0.3, 0.3)
    # watchdog: a wheel count jump faster than this (rad/s) is a glitch, not motion
    max_wheel_rate_rad_s: float = 100.0
    # hands off: |F_h| below this force (N) for hands_off_time_s brakes to a stop; 0 = off
    hands_off_force_n: float = 0.0
    hands_off_time_s: float = 0.5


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


def _obstacles(t: Table) -> tuple[tuple[float, float, float], ...]:
    out = []
    raw = t._get("obstacles", [])
    if not isinstance(raw, list):
        raise t.error("obstacles", raw, "must be a list of [x_m, y_m, radius_m]")
    for k, o in enumerate(raw):
        if (not isinstance(o, list) or len(o) != 3
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in o)
                or not all(math.isfinite(v) for v in o) or not o[2] > 0):
            raise t.error(f"obstacles[{k}]", o, "must be [x_m, y_m, radius_m] with radius > 0")
        out.append((float(o[0]), float(o[1]), float(o[2])))
    return tuple(out)


def parse_scenario(document: dict[str, Any], source: str = "<table>") -> ScenarioConfig:
    """Validate a whole scenario document (already parsed from TOML)."""
    root = Table(document, "")
    sc = root.table("scenario")
    name = sc.string("name")
    description = sc.string("description", "")
    duration = sc.number("duration_s", positive=True, high=3600.0)
    law = sc.string("law", "none", choices=LAWS)
    end_at_goal = sc.boolean("end_at_goal", law == "avoid")
    backend = sc.string("backend", "sim")
    sc.done()

    if root.has("robot"):
        try:
            params = RobotParameters.from_table(root._get("robot", None))
        except ParameterError as exc:
            raise ConfigurationError("config", exc.field, exc.value, exc.reason) from None
    else:
        params = paper_robot()
    n = params.caster_count

    world = root.table("world", {})
    obstacles = _obstacles(world)
    footprint = world.vector("footprint_m", 4, ControllerConfig.footprint_m)
    if not (footprint[0] < footprint[1] and footprint[2] < footprint[3]):
        raise world.error("footprint_m", list(footprint), "must be [x_min, x_max, y_min, y_max]")
    world.done()

    c = root.table("controller", {})
    d = ControllerConfig()
    p = c.table("path", {})
    dp = PathLawConfig()
    path = PathLawConfig(
        period_m=p.number("period_m", dp.period_m, positive=True),
        amplitude_m=p.number("amplitude_m", dp.amplitude_m, low=0.0),
        kp_n_per_m=p.number("kp_n_per_m", dp.kp_n_per_m, low=0.0),
        kd_n_s_per_m=p.number("kd_n_s_per_m", dp.kd_n_s_per_m, low=0.0),
    )
    p.done()
    a = c.table("avoid", {})
    da = AvoidLawConfig()
    avoid = AvoidLawConfig(
        influence_m=a.number("influence_m", da.influence_m, positive=True),
        gain=a.number("gain", da.gain, low=0.0),
        inflation_m=a.number("inflation_m", da.inflation_m, low=0.0),
        stop_rule=a.boolean("stop_rule", da.stop_rule),
        stop_clearance_m=a.number("stop_clearance_m", da.stop_clearance_m, low=0.0),
        brake_lag_s=a.number("brake_lag_s", da.brake_lag_s, low=0.0, high=1.0),
    )
    a.done()
    zero = c._get("pivot_zero_counts", [0] * n)
    if (not isinstance(zero, list) or len(zero) != n
            or any(isinstance(z, bool) or not isinstance(z, int) for z in zero)):
        raise c.error("pivot_zero_counts", zero, f"must be a list of {n} integers")
    start_threshold = c.number("start_threshold_rad_s", d.start_threshold_rad_s, positive=True)
    stop_threshold = c.number("stop_threshold_rad_s", d.stop_threshold_rad_s, positive=True)
    if stop_threshold > start_threshold:
        raise c.error("stop_threshold_rad_s", stop_threshold,
                      f"must be ≤ start_threshold_rad_s = {start_threshold}")
    sim_table = document.get("sim", {})
    if not isinstance(sim_table, dict):
        raise ConfigurationError("config", "sim", sim_table, "must be a table")
    start_pose = sim_table.get("start_pose", [0.0, 0.0, 0.0])
    ctrl = ControllerConfig(
        rate_hz=c.number("rate_hz", d.rate_hz, low=10.0, high=10000.0),
        law=law,
        brakes_enabled=c.boolean("brakes_enabled", True),
        rate_window=c.integer("rate_window", d.rate_window, low=1, high=1000),
        start_threshold_rad_s=start_threshold,
        stop_threshold_rad_s=stop_threshold,
        regularisation=c.number("regularisation", 0.0, low=0.0),
        allocation_weight=(c.vector("allocation_weight", 2) if c.has("allocation_weight")
                           else None),
        handle_m=c.vector("handle_m", 2, d.handle_m),
        ft_mount_yaw_rad=math.radians(c.number("ft_mount_yaw_deg", 0.0, low=-360.0, high=360.0)),
        ft_bias=c.vector("ft_bias", 6, d.ft_bias),
        pivot_zero_counts=tuple(zero),
        start_pose=tuple(float(v) for v in start_pose) if isinstance(start_pose, list) else (0.0,) * 3,
        path=path,
        avoid=avoid,
        obstacles=obstacles,
        footprint_m=footprint,
        max_wheel_rate_rad_s=c.number("max_wheel_rate_rad_s", d.max_wheel_rate_rad_s, positive=True),
        hands_off_force_n=c.number("hands_off_force_n", d.hands_off_force_n, low=0.0),
        hands_off_time_s=c.number("hands_off_time_s", d.hands_off_time_s, low=0.0),
    )
    c.done()

    # The sim world gets the obstacles and footprint of [world], and by default the handle
    # and sensor mounting the controller believes in (a scenario may make them differ).
    options = copy.deepcopy(sim_table)
    options.setdefault("obstacles", [list(o) for o in obstacles])
    options.setdefault("footprint_m", list(footprint))
    options.setdefault("handle_m", list(ctrl.handle_m))
    ft = options.setdefault("ft", {})
    if isinstance(ft, dict):
        ft.setdefault("mount_yaw_deg", math.degrees(ctrl.ft_mount_yaw_rad))
    encoders = options.setdefault("encoders", {})
    if isinstance(encoders, dict):
        encoders.setdefault("pivot_zero_counts", list(ctrl.pivot_zero_counts))
    root._used.add("sim")
    root._used.add("hardware")
    root.done()
    if backend in ("can", "sysfs"):
        # the robot itself: its device options are the [hardware] table (hal/hardware.py)
        hardware = document.get("hardware", {})
        if not isinstance(hardware, dict):
            raise ConfigurationError("config", "hardware", hardware, "must be a table")
        options = copy.deepcopy(hardware)
    if backend == "sim":
        # validate the backend table now, so a bad file fails before anything runs
        from hal.sim.backend import parse_options
        parse_options(params, options)
    return ScenarioConfig(name=name, description=description, duration_s=duration,
                          params=params, controller=ctrl, backend=backend,
                          backend_options=options, end_at_goal=end_at_goal, source=source)


def load_scenario(name_or_path: str) -> ScenarioConfig:
    """A shipped scenario by name (``path``, ``avoid``, ``avoid_dead_ahead``) or a TOML file.

    A missing file or a TOML syntax error raises :class:`ConfigurationError` naming the file.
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
            text = Path(name).read_text("utf-8")
        except OSError as exc:
            raise ConfigurationError("config", field, name,
                                     f"cannot read {name} ({exc.strerror}); shipped: "
                                     f"{', '.join(shipped)}") from None
        source = name
    try:
        return tomllib.loads(text), source
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError("config", field, name, f"not valid TOML: {exc}") from None


# ------------------------------------------------------------------ firmware configuration


@dataclass(frozen=True)
class LoopConfig:
    rate_hz: float = 1000.0
    overrun_policy: str = "skip"        # skip missed cycles | "catch_up": run them at once
    overrun_fault_streak: int = 50      # this many overruns in a row is a fault
    warn_interval_s: float = 1.0        # overrun warnings at most this often


@dataclass(frozen=True)
class SafetyConfig:
    safe_current_a: float | None = None  # default: the amplifiers' safe current
    safe_ramp_s: float = 0.1             # FAULT/STOPPING: ramp to the hold over this time
    selftest_s: float = 0.05             # SELFTEST: read every device for this long
    auto_reset: bool = False             # leave FAULT by itself (no: an explicit reset)


@dataclass(frozen=True)
class TelemetryConfig:
    enabled: bool = True
    folder: str = "out/run"
    capacity: int = 16384                # records in the ring (16 s at 1 kHz)


@dataclass(frozen=True)
class FirmwareConfig:
    scenario: ScenarioConfig          # with the calibration's values applied
    loop: LoopConfig
    realtime: "object"
    safety: SafetyConfig
    telemetry: TelemetryConfig
    source: str
    calibration: Any = None           # control.calibration_file.Calibration, or None
    calibration_file: str | None = None
    lock_file: str | None = None      # see firmware_py/instance_lock.py


FIRMWARE_TABLES = ("firmware", "loop", "realtime", "safety", "telemetry", "calibration")
HARDWARE_BACKENDS = ("can", "sysfs")


def default_lock(backend: str) -> str | None:
    from .instance_lock import DEFAULT_HARDWARE_LOCK
    return DEFAULT_HARDWARE_LOCK if backend in HARDWARE_BACKENDS else None


def apply_calibration(scenario: ScenarioConfig, cal) -> ScenarioConfig:
    """The scenario with the calibration's F/T bias and pivot zeros in the controller's
    config (the brake curves go to the controller itself: :func:`brake_curves`)."""
    changes = {}
    if cal.ft_bias is not None:
        changes["ft_bias"] = tuple(cal.ft_bias)
    if cal.pivot_zero_counts is not None:
        changes["pivot_zero_counts"] = tuple(cal.pivot_zero_counts)
    return dataclasses.replace(scenario,
                               controller=dataclasses.replace(scenario.controller, **changes))


def brake_curves(config: "FirmwareConfig"):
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


def _calibration(root: Table, scenario: ScenarioConfig, base_dir: Path | None):
    """``[calibration] file`` and ``required`` (default: on the hardware backends). A named
    file must exist, be intact and be this robot's; a required one must have every section
    the controller uses."""
    from .calibration_store import check_robot, load
    ct = root.table("calibration", {})
    file = ct.string("file", "") or None
    required = ct.boolean("required", scenario.backend in HARDWARE_BACKENDS)
    ct.done()
    if file is None:
        if required:
            raise ConfigurationError("calibration", "calibration.file", None,
                                     f"missing: backend {scenario.backend!r} needs the robot's "
                                     "calibration (`casterbrake calibrate ...` writes it)")
        return None, None
    path = calibration_path(file, base_dir)
    cal = load(path)
    check_robot(cal, scenario.params.name, scenario.params.caster_count, path)
    if cal.encoders is not None and not cal.encoders["passed"]:
        raise ConfigurationError("calibration", "encoders.passed", False,
                                 f"the last encoder check in {path} failed: fix the wiring "
                                 "and run `casterbrake calibrate encoders` again")
    if required and cal.missing():
        raise ConfigurationError("calibration", "calibration.file", str(path),
                                 f"has no {', '.join(cal.missing())} section(s) yet: run "
                                 "`casterbrake calibrate` for them")
    return cal, str(path)
SHIPPED_CONFIGS = ("robot",)


def parse_firmware(document: dict[str, Any], source: str = "<table>") -> FirmwareConfig:
    """A firmware config: ``[firmware] scenario = NAME|FILE`` names the scenario document
    (robot, controller, world, sim) which the file's own ``[robot]``, ``[controller]``,
    ``[world]``, ``[sim]`` tables override key by key; plus ``[loop]``, ``[realtime]``,
    ``[safety]``, ``[telemetry]``. Every key is checked."""
    from .realtime import RealtimeConfig
    root = Table(document, "")
    fw = root.table("firmware", {})
    base_name = fw.string("scenario", "path")
    lock_file = fw.string("lock_file", "") or None
    fw.done()
    base = _scenario_text(base_name)
    merged = _merge(base, {k: v for k, v in document.items() if k not in FIRMWARE_TABLES})
    scenario = parse_scenario(merged, f"{source} (scenario {base_name})")

    lt = root.table("loop", {})
    dl = LoopConfig()
    loop = LoopConfig(
        rate_hz=lt.number("rate_hz", scenario.controller.rate_hz, low=10.0, high=10000.0),
        overrun_policy=lt.string("overrun_policy", dl.overrun_policy, choices=("skip", "catch_up")),
        overrun_fault_streak=lt.integer("overrun_fault_streak", dl.overrun_fault_streak, low=1),
        warn_interval_s=lt.number("warn_interval_s", dl.warn_interval_s, positive=True),
    )
    lt.done()
    rt = root.table("realtime", {})
    dr = RealtimeConfig()
    affinity = rt._get("cpu_affinity", list(dr.cpu_affinity))
    if not isinstance(affinity, list) or any(isinstance(c, bool) or not isinstance(c, int)
                                             or c < 0 for c in affinity):
        raise rt.error("cpu_affinity", affinity, "must be a list of CPU numbers")
    realtime = RealtimeConfig(
        sched_fifo=rt.boolean("sched_fifo", dr.sched_fifo),
        priority=rt.integer("priority", dr.priority, low=1, high=99),
        cpu_affinity=tuple(affinity),
        mlockall=rt.boolean("mlockall", dr.mlockall),
        timer_slack_ns=rt.integer("timer_slack_ns", dr.timer_slack_ns, low=0),
        gc_freeze=rt.boolean("gc_freeze", dr.gc_freeze),
    )
    rt.done()
    st = root.table("safety", {})
    ds = SafetyConfig()
    safety = SafetyConfig(
        safe_current_a=st.number("safe_current_a", None, low=0.0) if st.has("safe_current_a") else None,
        safe_ramp_s=st.number("safe_ramp_s", ds.safe_ramp_s, low=0.0, high=10.0),
        selftest_s=st.number("selftest_s", ds.selftest_s, positive=True, high=10.0),
        auto_reset=st.boolean("auto_reset", ds.auto_reset),
    )
    st.done()
    tt = root.table("telemetry", {})
    dt = TelemetryConfig()
    telemetry = TelemetryConfig(
        enabled=tt.boolean("enabled", dt.enabled),
        folder=tt.string("folder", dt.folder),
        capacity=tt.integer("capacity", dt.capacity, low=16),
    )
    tt.done()
    calibration, calibration_file = _calibration(root, scenario, config_dir(source))
    if calibration is not None:
        scenario = apply_calibration(scenario, calibration)
    for key in document:
        root._used.add(key)
    return FirmwareConfig(scenario=scenario, loop=loop, realtime=realtime, safety=safety,
                          telemetry=telemetry, source=source, calibration=calibration,
                          calibration_file=calibration_file,
                          lock_file=lock_file or default_lock(scenario.backend))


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
