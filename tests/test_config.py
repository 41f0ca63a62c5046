"""The one config module (control/config.py) and the backend registry's specs: one error
type, one table reader, ranges declared beside the fields, every shipped file parsing on
every backend, and the start pose in [controller]."""

from __future__ import annotations

import copy
import dataclasses
import importlib
import math
import pickle
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from control import ParameterError, paper_robot
from control.config import ConfigError, Table, describe, field_spec, from_table, spec
from firmware_py.config import (
    SHIPPED_CONFIGS,
    SHIPPED_SCENARIOS,
    AvoidLawConfig,
    ControllerConfig,
    LoopConfig,
    PathLawConfig,
    SafetyConfig,
    TelemetryConfig,
    parse_firmware,
    parse_scenario,
    read_document,
)
from firmware_py.controller import Controller
from firmware_py.realtime import RealtimeConfig
from hal.errors import HalError
from hal.registry import (
    BACKENDS,
    HARDWARE_LOCK_FILE,
    available_backends,
    backend_spec,
    create_io,
    options_tables,
)

ROOT = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------ the error type

def test_config_error_is_one_type_and_not_a_hal_error():
    assert ParameterError is ConfigError
    assert issubclass(ConfigError, ValueError)
    assert not issubclass(ConfigError, HalError)
    import hal.errors
    assert not hasattr(hal.errors, "ConfigurationError")      # the old name is gone


def test_config_error_names_field_value_and_source():
    e = ConfigError("controller.rate_hz", 1.0, "must be ≥ 10.0", source="robot.toml")
    assert str(e) == "robot.toml: controller.rate_hz = 1.0: must be ≥ 10.0"
    assert str(ConfigError("robot.mass_kg", None, "missing")) == "robot.mass_kg: missing"
    assert e.located("other") is e                       # keeps the first source
    assert str(ConfigError("x", 2, "bad").located("f.toml")) == "f.toml: x = 2: bad"
    back = pickle.loads(pickle.dumps(e))                  # crosses process boundaries intact
    assert (back.field, back.value, back.reason, back.source) == (
        e.field, e.value, e.reason, e.source)


# ------------------------------------------------------------------ the table reader

def test_table_accessors_name_the_dotted_field():
    t = Table({"zeros": [1, 2.0], "dirs": [1, 0], "names": ["a", 3], "obstacles": [[0, 0, 0]],
               "box": [1, 0, 0, 1]}, "sim.encoders", source="sim")
    cases = [(lambda: t.int_list("zeros", 2), "sim.encoders.zeros"),
             (lambda: t.int_list("dirs", 2, choices=(1, -1)), "sim.encoders.dirs"),
             (lambda: t.string_list("names", 2), "sim.encoders.names"),
             (lambda: t.obstacles(), "sim.encoders.obstacles[0]"),
             (lambda: t.rectangle("box"), "sim.encoders.box"),
             (lambda: t.value("absent"), "sim.encoders.absent")]
    for read, name in cases:
        with pytest.raises(ConfigError) as info:
            read()
        assert info.value.field == name and info.value.source == "sim"
        assert str(info.value).startswith(f"sim: {name}")


def test_table_value_and_mark_used_satisfy_done():
    t = Table({"raw": {"any": "shape"}, "other": 1, "typo": 2}, "x")
    assert t.value("raw") == {"any": "shape"}
    assert t.value("missing", 7) == 7
    t.mark_used("other")
    with pytest.raises(ConfigError) as info:
        t.done()
    assert info.value.field == "x.typo" and info.value.reason == "unknown key"
    assert t.int_list("absent", None, [3, 4], low=0) == (3, 4)


def test_no_private_table_access_outside_the_config_module():
    needle = "._" + "get("          # spelt apart so this file does not match itself
    offenders = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*.py")
                 if ".venv" not in p.parts and p != ROOT / "control" / "config.py"
                 and needle in p.read_text("utf-8")]
    assert offenders == []
    assert not (ROOT / "hal" / "tables.py").exists()


def test_the_old_error_name_is_used_nowhere():
    users = {str(p.relative_to(ROOT)) for p in ROOT.rglob("*.py")
             if ".venv" not in p.parts and p.name != "test_config.py"
             and "ConfigurationError" in p.read_text("utf-8")}
    assert users == set()


# ------------------------------------------------------- fields declare their ranges

@dataclass(frozen=True)
class _Inner:
    gain: float = field(default=2.0, metadata=spec(low=0.0, unit="N/m"))


@dataclass(frozen=True)
class _Example:
    count: int = field(default=3, metadata=spec(low=1, high=9))
    mode: str = field(default="a", metadata=spec(choices=("a", "b")))
    limit_a: float | None = field(default=None, metadata=spec(positive=True, unit="A"))
    yaw_rad: float = field(default=0.0, metadata=spec(key="yaw_deg", convert=math.radians))
    pair: tuple[float, float] = (1.0, 2.0)
    ids: tuple[int, ...] = field(default=(), metadata=spec(low=0))
    inner: _Inner = field(default_factory=_Inner)
    law: str = field(default="none", metadata=spec(elsewhere="scenario.law"))


def test_from_table_reads_every_declared_field():
    e = from_table(_Example, Table({}, "ex"), law="path")
    assert e == _Example(law="path")
    e = from_table(_Example, Table({"count": 9, "mode": "b", "limit_a": 2, "yaw_deg": 90,
                                    "pair": [3, 4], "ids": [0, 5], "inner": {"gain": 1}}, "ex"),
                   law="path")
    assert e == _Example(9, "b", 2.0, math.pi / 2, (3.0, 4.0), (0, 5), _Inner(1.0), "path")
    assert from_table(_Example, Table({}, "ex"), defaults={"count": 5}, law="x").count == 5


@pytest.mark.parametrize("table, name", [
    ({"count": 0}, "ex.count"), ({"count": 2.0}, "ex.count"), ({"mode": "c"}, "ex.mode"),
    ({"limit_a": 0.0}, "ex.limit_a"), ({"pair": [1]}, "ex.pair"), ({"ids": [-1]}, "ex.ids"),
    ({"inner": {"gain": -1.0}}, "ex.inner.gain"), ({"inner": {"k": 1}}, "ex.inner.k"),
    ({"law": "path"}, "ex.law"),           # not in this table: an unknown key here
])
def test_from_table_errors_name_the_field(table, name):
    with pytest.raises(ConfigError) as info:
        from_table(_Example, Table(table, "ex"), law="none")
    assert info.value.field == name


def test_from_table_insists_on_values_read_elsewhere():
    with pytest.raises(TypeError, match="scenario.law"):
        from_table(_Example, Table({}, "ex"))
    with pytest.raises(TypeError, match="no fields"):
        from_table(_Example, Table({}, "ex"), law="x", colour="red")


def test_describe_lists_units_and_ranges():
    lines = describe(_Example, "ex")
    assert "ex.inner.gain = 2.0 N/m (≥ 0.0)" in lines
    assert "ex.limit_a = None A (> 0)" in lines
    assert not any(line.startswith("ex.law") for line in lines)
    assert any(line.startswith("controller.path.kp_n_per_m = 3000.0 N/m")
               for line in describe(ControllerConfig, "controller"))


def _violations():
    """(table path, config class) → one out-of-range value per declared bound."""
    tables = [("controller", ControllerConfig), ("controller.path", PathLawConfig),
              ("controller.avoid", AvoidLawConfig), ("loop", LoopConfig),
              ("realtime", RealtimeConfig), ("safety", SafetyConfig),
              ("telemetry", TelemetryConfig)]
    for path, cls in tables:
        hints = {f.name: f for f in dataclasses.fields(cls)}
        for f in hints.values():
            s = field_spec(f)
            if s.elsewhere is not None:
                continue
            key = s.key or f.name
            integer = f.type in ("int", "tuple[int, ...]")
            bad = []
            if s.low is not None:
                bad.append(int(s.low) - 1 if integer else s.low - 1.0)
            if s.high is not None:
                bad.append(int(s.high) + 1 if integer else s.high + 1.0)
            if s.positive:
                bad.append(0.0)
            if s.choices is not None:
                bad.append("none of them")
            for value in bad:
                if f.type == "tuple[int, ...]":
                    value = [value]
                yield pytest.param(path, key, value, id=f"{path}.{key}={value}")


@pytest.mark.parametrize("path, key, value", list(_violations()))
def test_every_declared_range_is_enforced_and_names_the_field(path, key, value):
    document = {}
    node = document
    for part in path.split("."):
        node = node.setdefault(part, {})
    node[key] = value
    with pytest.raises(ConfigError) as info:
        if path.startswith("controller"):
            document["scenario"] = {"name": "x", "duration_s": 1.0}
            parse_scenario(document)
        else:
            parse_firmware(document)
    assert info.value.field == f"{path}.{key}"
    assert f"{path}.{key} = {value!r}" in str(info.value)


def test_cross_field_threshold_check_stays():
    with pytest.raises(ConfigError) as info:
        parse_scenario({"scenario": {"name": "x", "duration_s": 1.0},
                        "controller": {"start_threshold_rad_s": 0.1,
                                       "stop_threshold_rad_s": 0.2}})
    assert info.value.field == "controller.stop_threshold_rad_s"
    assert "start_threshold_rad_s = 0.1" in info.value.reason


# ---------------------------------------------------------- every shipped file parses

@pytest.mark.parametrize("backend", available_backends())
@pytest.mark.parametrize("name", SHIPPED_SCENARIOS)
def test_every_shipped_scenario_parses_on_every_backend(name, backend):
    document, source = read_document(name, SHIPPED_SCENARIOS, "scenarios")
    document.setdefault("scenario", {})["backend"] = backend
    if backend == "sysfs":
        # the board's wiring of the grip switch (no default: a wrong line is no switch)
        document.setdefault("hardware", {}).update(
            grip_gpios=[20, 21], reset_gpio=22,
            imu_iio_device="/sys/bus/iio/devices/iio:device0")
    sc = parse_scenario(document, source)                   # runs the backend's validator
    spec_ = backend_spec(backend)
    assert sc.backend == backend
    assert sc.controller.start_pose == (-0.8, 0.0, 0.0)
    assert (sc.backend_options.get("start_pose") == [-0.8, 0.0, 0.0]) == (
        not spec_.drives_hardware)


@pytest.mark.parametrize("backend", available_backends())
@pytest.mark.parametrize("name", SHIPPED_CONFIGS)
def test_every_shipped_firmware_config_parses_on_every_backend(name, backend):
    document, source = read_document(name, SHIPPED_CONFIGS, "configs")
    document.setdefault("scenario", {})["backend"] = backend
    if backend == "sysfs":
        document.setdefault("hardware", {}).update(
            grip_gpios=[20, 21], reset_gpio=22,
            imu_iio_device="/sys/bus/iio/devices/iio:device0")
    document["calibration"] = {"required": False}          # no robot here to calibrate
    config = parse_firmware(document, source)
    assert config.lock_file == backend_spec(backend).default_lock_file


def test_a_bad_scenario_error_names_its_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nname = "b"\nduration_s = 1.0\n[controller.path]\n'
                   'kp_n_per_m = -3.0\n')
    from firmware_py.config import load_scenario
    with pytest.raises(ConfigError) as info:
        load_scenario(str(bad))
    assert info.value.source == str(bad)
    assert str(info.value) == f"{bad}: controller.path.kp_n_per_m = -3.0: must be ≥ 0.0"


# ------------------------------------------------------------ start pose in [controller]

def _scenario(**tables):
    document = {"scenario": {"name": "pose", "duration_s": 1.0, "law": "none"},
                "sim": {"person": {"behaviour": "follower", "start_delay_s": 5.0}}}
    for name, table in tables.items():
        document.setdefault(name, {}).update(copy.deepcopy(table))
    return parse_scenario(document)


def _first_pose(sc):
    io = create_io(sc.backend, sc.params, sc.backend_options)
    io.configure()
    io.activate()
    try:
        ctl = Controller(sc.params, sc.controller)
        ctl.update(io.read(io.clock.now()), io.clock.now())
        rep = ctl.report
        ph = io.truth.physics
        return tuple(rep.pose), (ph.x_m, ph.y_m, ph.heading_rad)
    finally:
        io.shutdown()


def test_controller_start_pose_starts_odometry_and_the_simulated_robot():
    sc = _scenario(controller={"start_pose": [1.5, -0.5, 0.25]})
    assert sc.controller.start_pose == (1.5, -0.5, 0.25)
    estimate, truth = _first_pose(sc)
    assert estimate == pytest.approx((1.5, -0.5, 0.25), abs=1e-9)
    assert truth == pytest.approx((1.5, -0.5, 0.25), abs=1e-9)


def test_sim_start_pose_may_differ_from_the_controllers_belief():
    sc = _scenario(controller={"start_pose": [1.5, -0.5, 0.25]},
                   sim={"start_pose": [0.0, 0.0, 0.0]})
    estimate, truth = _first_pose(sc)
    assert estimate == pytest.approx((1.5, -0.5, 0.25), abs=1e-9)
    assert truth == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_start_pose_is_checked_where_it_is_read():
    for tables, name in (({"controller": {"start_pose": [1.0, 2.0]}}, "controller.start_pose"),
                         ({"sim": {"start_pose": [0, 0, "north"]}}, "sim.start_pose")):
        with pytest.raises(ConfigError) as info:
            _scenario(**tables)
        assert info.value.field == name


# ------------------------------------------------------------------ registry specs

@pytest.mark.parametrize("name", available_backends())
def test_registry_specs_are_consistent(name):
    spec_ = BACKENDS[name]
    assert spec_.name == name and backend_spec(name) is spec_
    for target in (spec_.factory, spec_.validator):       # "module:function", importable
        module, _, function = target.partition(":")
        assert callable(getattr(importlib.import_module(module), function))
    assert options_tables() == ("hardware", "sim")
    assert spec_.options_table in options_tables()
    # real brakes: the robot's calibration and one program at a time; a simulated robot
    # is every process's own
    assert spec_.needs_calibration == spec_.drives_hardware
    assert spec_.default_lock_file == (HARDWARE_LOCK_FILE if spec_.drives_hardware else None)
    assert (spec_.options_table == "hardware") == spec_.drives_hardware
    # the validator accepts the defaults (an empty table; on sysfs with the grip switch's
    # GPIO lines, which have no default: a guessed line is no switch) and names a misspelt
    # key
    params = paper_robot()
    wiring = {"grip_gpios": [20, 21], "reset_gpio": 22,
              "imu_iio_device": "/sys/bus/iio/devices/iio:device0"} if name == "sysfs" else {}
    spec_.validate(params, wiring)
    if wiring:
        with pytest.raises(ConfigError) as info:
            spec_.validate(params, {})
        assert info.value.field == "hardware.grip_gpios"
        spec_.validate(dataclasses.replace(params, grip_switch=False, reset_button=False,
                                           imu=False), {})
    with pytest.raises(ConfigError) as info:
        spec_.validate(params, {**wiring, "no_such_option": 1})
    assert info.value.field == f"{spec_.options_table}.no_such_option"


def test_unknown_backend_in_a_scenario_names_the_field():
    with pytest.raises(ConfigError) as info:
        parse_scenario({"scenario": {"name": "x", "duration_s": 1.0, "backend": "vcan0"}})
    assert info.value.field == "scenario.backend"
    assert "unknown backend; known: can, can-sim, sim, sysfs" in str(info.value)


def test_a_bad_hardware_table_fails_at_parse_time_not_at_open():
    with pytest.raises(ConfigError) as info:
        parse_scenario({"scenario": {"name": "x", "duration_s": 1.0, "backend": "can"},
                        "hardware": {"can_bitrate": 5}})
    assert info.value.field == "hardware.can_bitrate"


def test_a_bad_device_setting_is_a_config_error_naming_the_device():
    from hal.interfaces import AmplifierLimits, BrakeAmplifiers

    class Amplifiers(BrakeAmplifiers):
        def _write(self, currents_a):
            pass

        def _read(self, status):
            pass

    with pytest.raises(ConfigError) as info:
        Amplifiers(2, AmplifierLimits(max_current_a=0.0, safe_current_a=0.0))
    assert not isinstance(info.value, HalError)
    assert info.value.field == "max_current_a" and info.value.source == "brakes"
    assert str(info.value) == "brakes: max_current_a = 0.0: must be > 0"


def test_numbers_keep_their_fraction_and_integers_stay_integers():
    t = Table({"age": 0.02, "whole": 3, "count": 7}, "x")
    assert t.number("age") == 0.02 and isinstance(t.number("whole"), float)
    assert t.integer("count") == 7 and type(t.integer("count")) is int


# ------------------------------------------------------- bounded safety limits (#12)


@pytest.mark.parametrize("tables, name", [
    ({"safety": {"safe_current_a": 0.0}}, "safety.safe_current_a"),
    ({"safety": {"safe_current_a": 0.1}}, "safety.safe_current_a"),      # under half rated
    ({"safety": {"safe_ramp_s": 30.0}}, "safety.safe_ramp_s"),
    ({"safety": {"auto_reset": True}}, "safety.auto_reset"),             # removed: unknown
    ({"safety": {"max_cycle_gap_s": 1e308}}, "safety.max_cycle_gap_s"),
    ({"sim": {"amplifiers": {"safe_current_a": 0.0}}}, "sim.amplifiers.safe_current_a"),
    ({"sim": {"encoders": {"max_age_s": 1e308}}}, "sim.encoders.max_age_s"),
    ({"sim": {"ft": {"max_age_s": 0.5}}}, "sim.ft.max_age_s"),
    ({"controller": {"max_wheel_rate_rad_s": 1e308}}, "controller.max_wheel_rate_rad_s"),
    ({"controller": {"max_pivot_rate_rad_s": 1e308}}, "controller.max_pivot_rate_rad_s"),
    ({"loop": {"overrun_fault_streak": 10 ** 9}}, "loop.overrun_fault_streak"),
    # issue #23: values that switched a check off, accepted with exit 0
    ({"controller": {"kinematic_band_m_s": 1e308}}, "controller.kinematic_band_m_s"),
    ({"controller": {"kinematic_band_ratio": 1.0}}, "controller.kinematic_band_ratio"),
    ({"controller": {"kinematic_hold_s": 5.0}}, "controller.kinematic_hold_s"),
    ({"controller": {"hands_off_force_n": 0.0}}, "controller.hands_off_force_n"),
    ({"controller": {"hands_off_force_n": 1e-9}}, "controller.hands_off_force_n"),  # < noise
    ({"controller": {"hands_off_force_n": 1e308}}, "controller.hands_off_force_n"),
    ({"controller": {"hands_off_time_s": 5.0}}, "controller.hands_off_time_s"),
    ({"realtime": {"cpu_affinity": [4096]}}, "realtime.cpu_affinity"),
])
def test_safety_limits_out_of_their_range_are_refused(tables, name):
    """Limits that would let the robot run unsafely (a hold of 0 A, a silent node never
    stale, any wheel jump plausible) are refused, the field named."""
    with pytest.raises(ConfigError) as info:
        parse_firmware({"firmware": {"scenario": "path"}, **tables}, "test")
    assert info.value.field == name, str(info.value)


def test_hardware_limits_are_bounded_too():
    from hal.serial_devices import read_device_options
    for key, value in (("encoder_max_age_s", 1e308), ("ft_max_age_s", 1.0),
                       ("safe_current_a", 0.0), ("ft_max_force_n", 1e308),
                       ("ft_max_torque_nm", 1e308)):
        with pytest.raises(ConfigError) as info:
            read_device_options(Table({key: value}, "hardware"), 0.5)
        assert info.value.field == f"hardware.{key}"


@pytest.mark.parametrize("backend", [b for b in available_backends()
                                     if backend_spec(b).drives_hardware])
@pytest.mark.parametrize("key, table", [("controller.kinematic_check", {"kinematic_check": False}),
                                        ("controller.brakes_enabled", {"brakes_enabled": False}),
                                        ("controller.avoid.stop_rule",
                                         {"avoid": {"stop_rule": False}}),
                                        ("controller.overspeed_gain_n_s_per_m",
                                         {"overspeed_gain_n_s_per_m": 0.0})])
def test_no_safety_function_is_switched_off_on_hardware(backend, key, table):
    """``kinematic_check = false`` (and the brakes or the stop rule off) is a bench's or a
    simulation's: on a backend that drives the robot it is refused, the field named; the
    same table on the simulator is taken."""
    wiring = {"grip_gpios": [20, 21], "reset_gpio": 22,
              "imu_iio_device": "/sys/bus/iio/devices/iio:device0"} if backend == "sysfs" else {}
    doc = {"firmware": {"scenario": "avoid"}, "controller": table,
           "calibration": {"required": False}, "hardware": wiring}
    with pytest.raises(ConfigError) as info:
        parse_firmware({**doc, "scenario": {"backend": backend}}, "test")
    assert info.value.field == key and "simulated" in str(info.value), str(info.value)
    doc.pop("hardware")
    parse_firmware({**doc, "scenario": {"backend": "sim"}}, "test")


def test_calibration_values_are_bounded_by_the_robot(tmp_path):
    """A brake table of 20 N·m for a 2 N·m brake, an F/T bias beyond the sensor's range, a
    pivot zero outside the counter: refused, the field named."""
    from control.calibration_file import format_calibration
    from firmware_py import calibration_store as store
    from firmware_py.firmware import Firmware
    from hal.registry import create_io
    from tools import calibrate
    args = dict(config=None, backend=None, yes=True, replace=False, distance=1.0, levels=6,
                average=0.5, duration=6.0, max_rms=0.05, sim_truth_seed=None, realtime=False)
    import argparse
    path = tmp_path / "cal.toml"
    for step in ("ft-bias", "pivot-zero", "brake-curve"):
        assert calibrate.run_step(argparse.Namespace(step=step, file=str(path), **args)) == 0
    good = store.load(path)
    doc = {"firmware": {"scenario": "path"}, "sim": {"realtime": False},
           "telemetry": {"enabled": False}, "calibration": {"file": str(path)}}
    brake = dataclasses.replace(good.brakes[0], torque_nm=tuple(t * 10 for t in
                                                                good.brakes[0].torque_nm))
    path.write_text(format_calibration(dataclasses.replace(good, brakes=(brake,
                                                                         good.brakes[1]))))
    with pytest.raises(ConfigError) as info:
        parse_firmware(doc, "test")
    assert info.value.field == "brake[0].torque_nm"
    # the same torques at a tenth of the current: ten times the rated gain (issue #23)
    brake = dataclasses.replace(good.brakes[1], current_a=tuple(
        c / 10 for c in good.brakes[1].current_a))
    path.write_text(format_calibration(dataclasses.replace(good, brakes=(good.brakes[0],
                                                                         brake))))
    with pytest.raises(ConfigError) as info:
        parse_firmware(doc, "test")
    assert info.value.field == "brake[1].torque_nm" and "gain" in str(info.value)
    # a table that jumps to the top torque at a tenth of the current, then creeps on: its
    # end points' gain is in range, its first step is not (the review's case)
    brake = dataclasses.replace(good.brakes[1], current_a=(0.0, 0.05, 0.5),
                                torque_nm=(0.04, 2.0, 2.5))
    path.write_text(format_calibration(dataclasses.replace(good, brakes=(good.brakes[0],
                                                                         brake))))
    with pytest.raises(ConfigError) as info:
        parse_firmware(doc, "test")
    assert info.value.field == "brake[1].torque_nm" and "0.05 A" in str(info.value)
    # … and a weak one (half the rated rise at the top)
    brake = dataclasses.replace(good.brakes[1], torque_nm=tuple(
        0.04 + 0.5 * (t - 0.04) for t in good.brakes[1].torque_nm))
    path.write_text(format_calibration(dataclasses.replace(good, brakes=(good.brakes[0],
                                                                         brake))))
    with pytest.raises(ConfigError) as info:
        parse_firmware(doc, "test")
    assert info.value.field == "brake[1].torque_nm"
    for changed, field_name in (({"ft_bias": (5000.0, 0, 0, 0, 0, 0)}, "ft_bias"),
                                ({"pivot_zero_counts": (2 ** 40, 0)}, "pivot_zero_counts")):
        path.write_text(format_calibration(dataclasses.replace(good, **changed)))
        config = parse_firmware(doc, "test")
        io = create_io(config.scenario.backend, config.scenario.params,
                       config.scenario.backend_options)
        try:
            with pytest.raises(ConfigError) as info:
                Firmware(config, io)
            assert info.value.field == field_name
        finally:
            io.shutdown()
