"""Calibration maths (control/calibration.py) on synthetic and recorded raw data, the file
format (control/calibration_file.py: checksum, migration, validation) and the atomic store."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from control import BrakeCurve, ParameterError, paper_robot
from control.calibration import (
    CalibrationError,
    brake_torques,
    check_encoders,
    fit_brake_curve,
    fit_damping,
    ft_bias,
    pivot_zero,
    wrench_about_wheel,
)
from control.calibration_file import (
    VERSION,
    BrakeCalibration,
    Calibration,
    checksum,
    format_calibration,
    migrate,
    parse_calibration,
)
from control.config import ConfigError
from firmware_py import calibration_store as store

DATA = json.loads((Path(__file__).parent / "data" / "calibration_run.json").read_text())
P = paper_robot()
X = (-0.5, -0.5)            # caster pivots relative to the rigid wheel
Y = (0.2, -0.2)
NOMINAL_GAIN = (2.0 - 0.04) / 0.5


# --------------------------------------------------------------------------- F/T bias

def test_ft_bias_is_the_mean_and_a_touch_is_refused():
    import random
    rng = random.Random(1)
    bias = [1.0, -2.0, 3.0, 0.1, -0.2, 0.05]
    rest = [[b + rng.gauss(0, 0.1 if k < 3 else 0.005) for k, b in enumerate(bias)]
            for _ in range(2000)]
    r = ft_bias(rest)
    assert all(abs(a - b) < 0.01 for a, b in zip(r.bias, bias, strict=True))
    touched = [[v + (3.0 * math.sin(0.01 * j) if k == 1 else 0.0) for k, v in enumerate(s)]
               for j, s in enumerate(rest)]
    with pytest.raises(CalibrationError, match="handle was touched: fy varied by"):
        ft_bias(touched)
    with pytest.raises(CalibrationError, match="only 10 samples"):
        ft_bias(rest[:10])


def test_ft_bias_on_recorded_data():
    r = ft_bias(DATA["ft_samples"])
    for got, true in zip(r.bias[:3], DATA["truth"]["ft"]["bias"][:3], strict=True):
        assert abs(got - true) < 0.05                     # 200 recorded samples at 0.1 N noise


def test_wrench_about_wheel_is_the_controllers_transform():
    """The calibration reads the push exactly as the controller does each cycle: the
    controller runs on the simulated robot with a biased, yawed sensor, and its reported
    push equals the pure function on the sample it read."""
    import dataclasses

    from firmware_py.config import ControllerConfig
    from firmware_py.controller import Controller
    from hal.registry import create_io
    bias = (0.3, -0.2, 0.1, 0.0, 0.0, 0.01)
    yaw = math.radians(25.0)
    io = create_io("sim", P, {"ft": {"bias": list(bias), "mount_yaw_deg": 25.0},
                              "handle_m": [-0.3, 0.05]})
    io.ft_sensor.set_calibration(bias=bias, mount_yaw_rad=yaw)   # as the firmware does
    io.configure()
    io.activate()
    config = dataclasses.replace(ControllerConfig(), handle_m=(-0.3, 0.05), ft_bias=bias,
                                 ft_mount_yaw_rad=yaw)
    ctl = Controller(P, config)
    seen = 0
    for k in range(1, 1500):
        io.clock.sleep_until(k * 0.001)
        ctl.update(io.read(io.clock.now()), io.clock.now())
        rep = ctl.report
        s = io.ft_sensor.sample                  # what the sensor sent, bias and yaw in it
        fx, _, m = wrench_about_wheel(s.raw_force_n, s.raw_torque_nm, bias, yaw, (-0.3, 0.05),
                                      P.rigid_wheel_m)
        if rep.human_force_n != 0.0:
            seen += 1
            assert (rep.human_force_n, rep.human_moment_nm) == pytest.approx((fx, m), abs=1e-12)
    assert seen > 1000
    io.shutdown()


# --------------------------------------------------------------------------- pivots

def _push(samples=200, length=1.2, turn_rad=0.0, zero=(1234, -50), swing_counts=0.0):
    travel, pivots = [], []
    for k in range(samples):
        d = length * (k + 1) / samples
        dt = turn_rad * (k + 1) / samples * (Y[0] - Y[1])
        travel.append([d - dt / 2, d + dt / 2])
        wobble = swing_counts * math.sin(0.3 * k)
        # the casters trail into line over the first 10 % of the push
        settle = max(0.0, 1.0 - k / (0.1 * samples)) * 800
        pivots.append([zero[0] + int(settle + wobble), zero[1] - int(settle - wobble)])
    return travel, pivots


def test_pivot_zero_from_a_straight_push():
    r = pivot_zero(*_push(), 10000, Y)
    assert r.zero_counts == (1234, -50) and r.travel_m == pytest.approx(1.2)


@pytest.mark.parametrize("push, needle", [
    (dict(turn_rad=math.radians(8)), "not straight: the robot turned"),
    (dict(swing_counts=40), "not straight: caster 0 swung"),
    (dict(length=0.4), "pushed only 0.40 m"),
])
def test_pivot_zero_refuses_bad_pushes(push, needle):
    with pytest.raises(CalibrationError, match=needle):
        pivot_zero(*_push(**push), 10000, Y)


def test_pivot_zero_refuses_a_pull():
    travel, pivots = _push()
    with pytest.raises(CalibrationError, match="push the robot forwards"):
        pivot_zero([[-a for a in row] for row in travel], pivots, 10000, Y)


def test_pivot_zero_on_recorded_data():
    push = DATA["pivot_push"]
    r = pivot_zero(push["travel_m"], push["pivot_counts"], 10000, Y)
    pivot_truth = DATA["truth"]["encoders"]["pivot_zero_counts"]
    for got, true in zip(r.zero_counts, pivot_truth, strict=True):
        # raw counter values (32-bit) against the signed truth, within 0.5°
        d = (got - true + 2 ** 31) % 2 ** 32 - 2 ** 31
        assert abs(d) * 360 / 10000 < 0.5


# --------------------------------------------------------------------------- encoders

def _encoder_args(wheel=(1, 1), cpr=10000.0, pivot=(1, 1)):
    revs = 1.0 / (2 * math.pi * 0.05)
    straight = [int(s * revs * cpr) for s in wheel]
    # a left turn: the right wheel (y < 0) rolls further; trailing casters swing negative
    turn_wheels = [int(w * c) for w, c in zip(wheel, (1500, 20000), strict=True)]
    return dict(straight_wheel_counts=straight, distance_m=1.0,
                turn_wheel_counts=turn_wheels, turn_pivot_counts=[-300 * p for p in pivot],
                wheel_radius_m=0.05, wheel_counts_per_rev=10000, pivot_counts_per_rev=10000,
                caster_x_m=X, caster_y_m=Y)


def test_check_encoders_passes_a_good_robot():
    r = check_encoders(**_encoder_args())
    assert r.passed and r.wheel_direction == (1, 1) and r.pivot_direction == (1, 1)
    assert r.turn_deg > 20 and all(abs(e) < 1e-3 for e in r.wheel_error)


@pytest.mark.parametrize("kwargs, needle", [
    (dict(wheel=(1, -1)), "wheel encoder 1 counts backwards"),
    (dict(cpr=9000.0), "wheel encoder 0: 9000 counts/rev measured, 10000 configured"),
    (dict(pivot=(-1, 1)), "pivot encoder 0 counts backwards"),
])
def test_check_encoders_names_the_fault(kwargs, needle):
    r = check_encoders(**_encoder_args(**kwargs))
    assert not r.passed and any(needle in p for p in r.problems)


# --------------------------------------------------------------------------- brakes

@given(st.floats(0.0, 2.0), st.floats(0.0, 2.0), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05),
       st.floats(0.1, 1.0), st.floats(-0.5, 0.5), st.floats(-0.3, 0.3), st.floats(-1, 1))
def test_brake_torques_invert_the_balance(t0, t1, phi0, phi1, u, a, w, wdot):
    """Forward: the push a person needs for given brake torques (eq. 8 with the brakes
    pulling along the wheel headings); the calibration recovers the torques."""
    r, D, m, J, Dr = 0.05, 5.0, 30.0, 2.5, 1.0
    phis = (phi0, phi1)
    force = D * u + m * a + sum(t * math.cos(p) / r for t, p in zip((t0, t1), phis, strict=True))
    moment = Dr * w + J * wdot + sum(t * (x * math.sin(p) - y * math.cos(p)) / r
                                     for t, p, x, y in zip((t0, t1), phis, X, Y, strict=True))
    got = brake_torques(force, moment, u, a, phis, D, m, r, X, Y, w, wdot, J, Dr)
    assert got == pytest.approx((t0, t1), abs=1e-9)


def test_fit_damping_needs_two_speeds():
    assert fit_damping([0.3, 0.6], [5 * 0.3 + 2.0, 5 * 0.6 + 2.0]) == pytest.approx((5.0, 2.0))
    with pytest.raises(CalibrationError, match="walk slowly, then briskly"):
        fit_damping([0.4, 0.45], [4.0, 4.2])


def _play_sweep(residual, gain, h, levels=6, top=0.5, tau_max=2.0):
    """What a brake with a play-type hysteresis of width h gives on a sweep up and down."""
    currents = [top * k / (levels - 1) for k in range(levels)]
    sweep = [(c, True) for c in currents] + [(c, False) for c in reversed(currents[:-1])]
    state = residual
    out = []
    for c, up in sweep:
        static = min(residual + gain * c, tau_max)
        if static > state + h / 2:
            state = static - h / 2
        elif static < state - h / 2:
            state = static + h / 2
        out.append((c, up, max(state, residual)))
    return out


@given(st.floats(0.0, 0.15), st.floats(0.8, 1.2), st.floats(0.0, 0.12))
def test_fit_brake_curve_recovers_a_play_brake(residual, scale, h):
    gain = NOMINAL_GAIN * scale
    fit = fit_brake_curve(_play_sweep(residual, gain, h), 0, NOMINAL_GAIN, 2.0)
    assert fit.gain_nm_per_a == pytest.approx(gain, rel=1e-9)
    assert fit.residual_torque_nm == pytest.approx(residual, abs=1e-9)
    assert fit.hysteresis_nm == pytest.approx(h, abs=1e-9)
    curve = BrakeCurve(fit.current_a, fit.torque_nm)           # a valid, monotone table
    assert curve.torque_from_current(0.2) == pytest.approx(min(residual + gain * 0.2, 2.0),
                                                           abs=1e-9)


def test_fit_brake_curve_refuses_a_dead_brake():
    with pytest.raises(CalibrationError, match="brake 1 does not respond"):
        fit_brake_curve(_play_sweep(0.05, 0.0, 0.0), 1, NOMINAL_GAIN, 2.0)


def test_brake_curve_on_recorded_data():
    """The recorded sweep (person's force and moment, speeds, accelerations) through the
    pure functions: gains within 3 %, residuals within 0.02 N·m of the truth."""
    rec = DATA["brake_curve"]
    base = rec["baseline"]
    damping, _ = fit_damping([b["speed_m_s"] for b in base],
                             [b["force_n"] - P.mass_kg * b["accel_m_s2"] for b in base])
    truth = DATA["truth"]["brakes"]
    for brake in (0, 1):
        points = []
        for lv in rec["levels"]:
            if lv["brake"] != brake:
                continue
            t = brake_torques(lv["force_n"], lv["moment_nm"], lv["speed_m_s"], lv["accel_m_s2"],
                              lv["pivot_rad"], damping, P.mass_kg, 0.05, X, Y,
                              lv["turn_rate_rad_s"], lv["turn_accel_rad_s2"], P.inertia_kgm2,
                              P.damping_n_m_s_per_rad)
            points.append((lv["current_a"], lv["rising"], t[brake]))
        fit = fit_brake_curve(points, brake, NOMINAL_GAIN, 2.0)
        assert fit.gain_nm_per_a == pytest.approx(NOMINAL_GAIN * truth["gain_scale"][brake],
                                                  rel=0.03)
        assert abs(fit.residual_torque_nm - truth["residual_torque_nm"][brake]) < 0.02


# --------------------------------------------------------------------------- file

def _calibration(**changes) -> Calibration:
    brake = BrakeCalibration(date="2026-12-13", residual_torque_nm=0.05, gain_nm_per_a=3.9,
                             hysteresis_nm=0.04, current_a=(0.0, 0.25, 0.5),
                             torque_nm=(0.05, 1.0, 2.0), rising_nm=(0.98, float("nan")),
                             falling_nm=(1.02, 1.9))
    base = dict(robot_id="paper-robot", caster_count=2, created="2026-12-13T10:00:00+00:00",
                updated="2026-12-13T11:00:00+00:00", ft_bias=(1.0, 2.0, 3.0, 0.1, 0.2, 0.3),
                ft_bias_std=(0.1,) * 6, ft_bias_date="2026-12-13", pivot_zero_counts=(-2763, 814),
                pivot_zero_spread_deg=(0.05, 0.05), pivot_zero_date="2026-12-13",
                encoders={"date": "d", "passed": True, "wheel_direction": (1, 1),
                          "wheel_counts_per_rev": (9999.5, 10001.0), "pivot_direction": (1, 1)},
                brakes=(brake, brake))
    base.update(changes)
    return Calibration(**base)


def test_file_round_trips_and_is_checksummed():
    cal = _calibration()
    text = format_calibration(cal)
    back = parse_calibration(text)
    assert back.ft_bias == cal.ft_bias and back.pivot_zero_counts == cal.pivot_zero_counts
    assert back.brakes[1].torque_nm == cal.brakes[1].torque_nm and back.encoders["passed"]
    assert back.missing() == [] and f"version = {VERSION}" in text
    assert parse_calibration(format_calibration(_calibration(brakes=None))).missing() == ["brake"]


@pytest.mark.parametrize("damage, field", [
    (lambda t: t.replace("values = [1.0", "values = [1.5"), "calibration.checksum"),
    (lambda t: t[:len(t) // 2], "calibration.integrity"),
    (lambda t: t.replace("[calibration]", "[calibration"), "calibration"),
])
def test_a_damaged_file_is_refused_naming_the_field(damage, field):
    with pytest.raises(ParameterError) as info:
        parse_calibration(damage(format_calibration(_calibration())))
    assert info.value.field == field


def test_nothing_may_follow_the_checksum():
    """A table appended after [integrity] would be parsed but not covered by the checksum."""
    text = format_calibration(_calibration())
    appended = text + "\n[[brake]]\ncurrent_a = [0.0, 0.001]\ntorque_nm = [0.0, 2.0]\n"
    with pytest.raises(ParameterError) as info:
        parse_calibration(appended)
    assert info.value.field == "calibration.integrity"
    with pytest.raises(ParameterError):
        parse_calibration(text.replace('checksum = "', 'extra = 1\nchecksum = "'))


@pytest.mark.parametrize("old, new, field", [
    ("rising_nm = [0.98, nan]", 'rising_nm = ["abc"]', "brake[0].rising_nm"),
    ("rising_nm = [0.98, nan]", "rising_nm = 3", "brake[0].rising_nm"),
    ("wheel_direction = [1, 1]", "wheel_direction = [7, 0]", "encoders.wheel_direction"),
    ('[ft_bias]\ndate = "2026-12-13"', "[ft_bias]\ndate = 5", "ft_bias.date"),
])
def test_wrong_types_name_the_field(old, new, field):
    text = format_calibration(_calibration())
    assert old in text
    with pytest.raises(ParameterError) as info:
        parse_calibration(_resign(text.replace(old, new, 1)))
    assert info.value.field == field


def test_a_section_that_is_not_a_table_is_named():
    text = format_calibration(_calibration(encoders=None))
    with pytest.raises(ParameterError) as info:                 # (top-level keys come first)
        parse_calibration(_resign("encoders = 3\n" + text))
    assert info.value.field == "encoders"
    v1 = "ft = 3\n" + V1.replace("[ft]\nbias = [0.5, 0.0, 0.0, 0.0, 0.0, 0.01]\n", "")
    with pytest.raises(ParameterError) as info:
        parse_calibration(_resign(v1 + "\n[integrity]\nchecksum = \"x\"\n"))
    assert info.value.field == "ft"


def _resign(text: str) -> str:
    body = text[:text.rfind("\n[integrity]\n") + 1]
    return body + f'[integrity]\nchecksum = "{checksum(body)}"\n'


def test_bad_values_name_the_field_even_with_a_good_checksum():
    text = format_calibration(_calibration()).replace("counts = [-2763, 814]", "counts = [1, 2, 3]")
    with pytest.raises(ParameterError) as info:
        parse_calibration(_resign(text))
    assert info.value.field == "pivot_zero.counts"
    text = format_calibration(_calibration()).replace("torque_nm = [0.05, 1.0, 2.0]",
                                                      "torque_nm = [0.05, 2.0, 1.0]", 1)
    with pytest.raises(ParameterError) as info:
        parse_calibration(_resign(text))
    assert info.value.field.startswith("brake[0].torque_nm")
    newer = format_calibration(_calibration()).replace("version = 2", "version = 9")
    with pytest.raises(ParameterError, match="newer than this firmware"):
        parse_calibration(_resign(newer))


V1 = """[calibration]
version = 1
robot = "paper-robot"
date = "2026-06-01"

[ft]
bias = [0.5, 0.0, 0.0, 0.0, 0.0, 0.01]

[pivots]
zero_counts = [120, -40]

[brake_curve]
current_a = [0.0, 0.5]
torque_nm = [0.04, 2.0]
"""


def test_version_1_migrates():
    doc, original = migrate(__import__("tomllib").loads(V1))
    assert original == 1 and doc["calibration"]["version"] == VERSION
    cal = parse_calibration(_resign(V1 + "\n[integrity]\nchecksum = \"x\"\n"))
    assert cal.migrated_from == 1 and cal.robot_id == "paper-robot" and cal.caster_count == 2
    assert cal.pivot_zero_counts == (120, -40) and cal.ft_bias[0] == 0.5
    assert [b.current_a for b in cal.brakes] == [(0.0, 0.5)] * 2
    assert cal.brakes[0].gain_nm_per_a == pytest.approx(3.92) and cal.missing() == []
    # and it is written back as the current version
    assert parse_calibration(format_calibration(cal)).migrated_from is None


# --------------------------------------------------------------------------- store

def test_save_is_atomic_and_a_failed_write_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "cal.toml"
    store.save(path, _calibration())
    before = path.read_bytes()

    def boom(src, dst):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        store.save(path, _calibration(ft_bias=(9.0,) * 6))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["cal.toml"]          # no temporary left


def test_store_errors_name_the_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file: calibrate the robot first"):
        store.load(tmp_path / "none.toml")
    path = tmp_path / "cal.toml"
    store.save(path, _calibration())
    path.write_text(path.read_text().replace("0.05", "0.06", 1))
    with pytest.raises(ConfigError, match=r"calibration.checksum.*edited or damaged.*cal.toml"):
        store.load(path)
    with pytest.raises(ConfigError, match="existing file was left as it is"):
        store.updated(path, "paper-robot", 2, "now", ft_bias=(0.0,) * 6)
    other = tmp_path / "other.toml"
    store.save(other, _calibration(robot_id="robot-7"))
    with pytest.raises(ConfigError, match="is for robot 'robot-7'"):
        store.check_robot(store.load(other), "paper-robot", 2, other)


_finite = st.floats(-1e6, 1e6, allow_nan=False)


@given(bias=st.lists(_finite, min_size=6, max_size=6),
       zero=st.lists(st.integers(-2 ** 31, 2 ** 31 - 1), min_size=2, max_size=2),
       robot=st.text(st.characters(blacklist_categories=("Cs",)), min_size=1, max_size=20),
       steps=st.lists(st.floats(1e-3, 1.0), min_size=1, max_size=8))
def test_any_calibration_round_trips(bias, zero, robot, steps):
    """Whatever the numbers and the robot's name (quotes, backslashes, unicode), the file
    reads back exactly as written, checksum included."""
    current = [0.0]
    torque = [0.01]
    for s in steps:
        current.append(current[-1] + s)
        torque.append(torque[-1] + s)
    brake = BrakeCalibration(date="d", residual_torque_nm=0.01, gain_nm_per_a=1.0,
                             hysteresis_nm=0.0, current_a=tuple(current), torque_nm=tuple(torque))
    cal = _calibration(robot_id=robot, ft_bias=tuple(bias), pivot_zero_counts=tuple(zero),
                       brakes=(brake, brake))
    back = parse_calibration(format_calibration(cal))
    assert back.robot_id == robot and back.ft_bias == tuple(bias)
    assert back.pivot_zero_counts == tuple(zero) and back.brakes[1].current_a == tuple(current)
