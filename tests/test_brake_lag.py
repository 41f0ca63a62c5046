"""Brake-lag identification (issue #22): the fit's maths against data of known lag, the
calibration file's [brake_lag] table, the step end to end through the firmware on the
simulated robot against its true lag, and the stop rule planning with what was measured."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.calibration import CalibrationError, fit_brake_lag
from control.calibration_file import Calibration, format_calibration, parse_calibration
from control.errors import ParameterError
from firmware_py import calibration_store as store
from firmware_py.config import BRAKE_LAG_MARGIN, apply_calibration, parse_firmware
from hal.sim.backend import DEFAULT_COIL_LAG_S
from tests.test_calibrate_cli import _args
from tools import calibrate

DT = 0.001


def _walk(lag_s, mass=30.0, damping=5.0, step_n=40.0, n=2300, step=300, seed=1,
          noise_m=1e-5, noise_n=0.2):
    """A person walking the robot, reacting to the braking as a PI would (their push
    rises with the speed lost), a brake force stepping up with a first-order lag."""
    rng = random.Random(seed)
    x, u, integral = 0.0, 0.6, 0.0
    travel, push = [], []
    for k in range(n):
        integral += (0.6 - u) * DT
        f = damping * 0.6 + 2.0 + 80.0 * (0.6 - u) + 200.0 * integral
        b = 2.0 + (step_n * (1.0 - math.exp(-(k - step) * DT / lag_s)) if k >= step else 0.0)
        travel.append(x + rng.gauss(0.0, noise_m))
        push.append(f + rng.gauss(0.0, noise_n))
        u += DT / mass * (f - damping * u - b)
        x += DT * u
    return travel, push, step


@settings(max_examples=20, deadline=None)
@given(lag=st.floats(0.025, 0.3), mass=st.floats(20.0, 80.0), step_n=st.floats(15.0, 80.0),
       seed=st.integers(0, 1000))
def test_the_fit_finds_the_lag_of_data_made_with_it(lag, mass, step_n, seed):
    """To 3 % plus two loop periods (when in its cycle a sample was taken is known to one;
    a small step on a fast brake, 15 N in 30 ms, is measured to about another), over the
    lags a powder brake of this size has, in the step's 2 s."""
    travel, push, step = _walk(lag, mass=mass, step_n=step_n, seed=seed)
    fit = fit_brake_lag(DT, travel, push, step, 5.0)
    assert abs(fit.lag_s - lag) <= 0.03 * lag + 2 * DT
    assert fit.force_step_n == pytest.approx(step_n, rel=0.03)
    assert fit.mass_kg == pytest.approx(mass, rel=0.03)


def test_a_record_too_short_for_the_lag_fits_looser():
    """The step's 2 s hold the lags a powder brake has to 3 %; a record of only four
    lags fits a slow brake to some 10 % (why the step records 2 s)."""
    travel, push, step = _walk(0.3, step_n=15.0, n=1500, seed=3)
    assert fit_brake_lag(DT, travel, push, step, 5.0).lag_s == pytest.approx(0.3, rel=0.12)


def test_the_mass_is_fitted_and_a_wrong_damping_moves_the_lag_little():
    """A loaded robot: its mass found with the lag, no prior; the damping given 5 N·s/m
    wrong (the robot file's, on another floor) moves the lag by about 10 % (2 % per
    N·s/m on a 70 kg robot: the robot file's damping should be the floor's)."""
    travel, push, step = _walk(0.15, mass=70.0, damping=10.0)
    fit = fit_brake_lag(DT, travel, push, step, 10.0)
    assert fit.lag_s == pytest.approx(0.15, rel=0.03)
    assert fit.mass_kg == pytest.approx(70.0, rel=0.03)
    for wrong in (5.0, 15.0):
        assert fit_brake_lag(DT, travel, push, step, wrong).lag_s == \
            pytest.approx(0.15, rel=0.12)


def test_a_brake_that_gives_nothing_is_refused():
    travel, push, step = _walk(0.1, step_n=0.5)
    with pytest.raises(CalibrationError, match="is the brake wired"):
        fit_brake_lag(DT, travel, push, step, 5.0)


def test_too_few_samples_are_refused():
    with pytest.raises(CalibrationError, match="too few samples"):
        fit_brake_lag(DT, [0.0] * 20, [0.0] * 20, 15, 5.0)


def _cal(**kw):
    return Calibration(robot_id="paper-robot", caster_count=2, created="t", updated="t", **kw)


def test_the_file_keeps_the_lag_and_refuses_a_bad_one():
    cal = _cal(brake_lag_s=(0.12, 0.15), brake_lag_date="d", brake_lag_fit_rms_m=(1e-5, 2e-5))
    assert parse_calibration(format_calibration(cal)) == cal
    # (1e-6: a hand-edited file would have the stop rule brake late)
    for bad in ((0.0, 0.1), (1e-6, 1e-6), (0.1, 0.9), (0.1,)):
        text = format_calibration(cal).replace("lag_s = [0.12, 0.15]",
                                               f"lag_s = {list(bad)}")
        body = text[:text.index("[integrity]")]
        from control.calibration_file import checksum
        text = body + f'[integrity]\nchecksum = "{checksum(body)}"\n'
        with pytest.raises(ParameterError, match=r"brake_lag\.lag_s"):
            parse_calibration(text)


def test_the_stop_rule_plans_with_the_measured_lag():
    sc = parse_firmware({"firmware": {"scenario": "avoid"}}).scenario
    assert sc.controller.avoid.brake_lag_s == 0.3                  # assumed without
    planned = apply_calibration(sc, _cal(brake_lag_s=(0.08, 0.1))).controller.avoid
    assert planned.brake_lag_s == pytest.approx(0.1 * BRAKE_LAG_MARGIN)
    slow = apply_calibration(sc, _cal(brake_lag_s=(0.8, 0.8))).controller.avoid
    assert slow.brake_lag_s == 1.0                                   # the config's bound


@pytest.mark.parametrize("seed", [1, 3])        # (brakes 0.03 / 0.15 s and 0.20 / 0.07 s)
def test_the_step_measures_the_simulated_brakes_lag(tmp_path, seed, capsys):
    """Through the firmware on the simulated robot with random true parameters: each
    brake's lag within 5 % and 4 ms of the truth's (its torque lag plus the coil's 5 ms:
    the coil is a second lag in series, which a first-order fit reads a few ms long on a
    fast brake), written, shown, and the firmware's stop rule planning with it."""
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("brake-lag", path, sim_truth_seed=seed)) == 0
    cal = store.load(path)
    # each brake its own (the simulator draws one per brake: a step filed under the wrong
    # brake would read the other's)
    lags = calibrate.random_truth(seed, 2)["brakes"]["torque_lag_s"]
    assert abs(lags[0] - lags[1]) > 0.02
    for lag, torque_lag in zip(cal.brake_lag_s, lags, strict=True):
        true_lag = torque_lag + DEFAULT_COIL_LAG_S
        assert abs(lag - true_lag) <= 0.05 * true_lag + 0.004
    out = capsys.readouterr().out
    assert "brake-lag: brake 1" in out and "written" in out
    assert calibrate.run_step(_args("show", path)) == 0
    assert "brake-lag" in capsys.readouterr().out
    config = parse_firmware({"firmware": {"scenario": "avoid"},
                             "calibration": {"file": str(path)}})
    assert config.scenario.controller.avoid.brake_lag_s == pytest.approx(
        max(cal.brake_lag_s) * BRAKE_LAG_MARGIN)


def test_a_person_who_stops_pushing_during_brake_lag_changes_nothing(tmp_path, monkeypatch,
                                                                      capsys):
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("ft-bias", path, sim_truth_seed=3)) == 0
    before = path.read_bytes()
    monkeypatch.setitem(calibrate.SIM_PEOPLE, "brake-lag", [
        {"until_s": 1.0, "action": "off"}, {"until_s": 6.0, "action": "walk", "speed_m_s": 0.5},
        {"until_s": 120.0, "action": "touch"}])      # (a hand left on: the grip closed)
    assert calibrate.run_step(_args("brake-lag", path, sim_truth_seed=3)) == 1
    out = capsys.readouterr().out
    assert "the person stopped pushing" in out and "not changed" in out
    assert path.read_bytes() == before


def test_bad_repeats_name_the_field(tmp_path, capsys):
    from control.config import ConfigError
    with pytest.raises(ConfigError, match="--repeats"):
        calibrate.run_step(_args("brake-lag", tmp_path / "c.toml", repeats=0))
