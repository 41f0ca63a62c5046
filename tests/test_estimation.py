"""The load estimate (control.estimation): the carried mass and the slope from free
rolling, its two-sigma band, when the band opens again, what it skips, and its bounds."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.errors import ParameterError
from control.estimation import GRAVITY_M_S2, LoadEstimator

ROBOT_KG = 30.0
LOAD_KG = 40.0


def walk(est: LoadEstimator, mass_kg: float, slope_x: float, slope_y: float, drag: float,
         seconds: float = 20.0, start_s: float = 0.0, max_force_n: float = 80.0,
         seed: int = 1, braking: bool = False, noise: bool = True, turn_rad_s: float = 0.0,
         force_scale: float = 1.0) -> list[tuple[float, float, float]]:
    """A person walking the robot at 0.8 m/s with a PI, pausing 1.5 s every 6 s, turning at
    ``turn_rad_s``; the true dynamics m·u̇ = F + m·(s_x cos α + s_y sin α) − c·u; the
    estimate sees the speed with encoder-like noise and the force times ``force_scale``.
    Returns (mass, heavy end, light end) each second."""
    rng = random.Random(seed)
    u = integral = 0.0
    dt = 0.001
    history = []
    for k in range(int(seconds / dt)):
        t = start_s + k * dt
        heading = turn_rad_s * t
        target = 0.8 if (t % 6.0) < 4.5 else 0.0
        error = target - u
        integral += error * dt
        force = max(-max_force_n, min(max_force_n, 80.0 * error + 150.0 * integral))
        if noise:
            force += rng.gauss(0.0, 0.5)
        gravity = mass_kg * (slope_x * math.cos(heading) + slope_y * math.sin(heading))
        u += (force + gravity - drag * u) / mass_kg * dt
        est.update(t, u + (rng.gauss(0.0, 0.002) if noise else 0.0), force * force_scale,
                   heading, braking)
        if k % 1000 == 999:
            history.append((est.mass_kg, 1.0 / est.inverse_mass_low,
                            1.0 / est.inverse_mass_high))
    return history


@pytest.mark.parametrize("mass, slope_x, drag", [
    (30.0, 0.0, 5.0), (55.0, -0.15, 15.0), (70.0, 0.35, 2.0), (40.0, -0.8, 10.0),
    (50.0, 0.2, 8.0)])
def test_it_finds_the_mass_the_slope_along_the_axis_and_the_drag(mass, slope_x, drag):
    est = LoadEstimator(ROBOT_KG, LOAD_KG)
    walk(est, mass, slope_x, 0.0, drag)
    assert est.mass_kg == pytest.approx(mass, rel=0.03)
    assert est.accel_bias_m_s2 == pytest.approx(slope_x, abs=0.04)
    assert est.disturbance_n == pytest.approx(mass * slope_x, abs=2.0)
    assert est.drag_n_s_per_m == pytest.approx(drag, abs=2.0)
    # and the band holds the truth, narrowed from the prior's [30, 70] kg
    heavy, light = 1.0 / est.inverse_mass_low, 1.0 / est.inverse_mass_high
    assert light <= mass * 1.03 and heavy >= mass * 0.97
    assert heavy - light < 20.0


def test_turning_on_a_slope_it_finds_the_slope_in_the_world_and_carries_it_across_headings():
    """A 3° slope falling towards +y; the robot turns 0.3 rad/s. The slope's share along
    the axis changes with the heading; the world components do not."""
    g = GRAVITY_M_S2 * math.sin(math.radians(3.0))
    est = LoadEstimator(ROBOT_KG, LOAD_KG)
    walk(est, 50.0, 0.0, g, 8.0, seconds=30.0, turn_rad_s=0.3)
    assert est.slope_x_m_s2 == pytest.approx(0.0, abs=0.05)
    assert est.slope_y_m_s2 == pytest.approx(g, abs=0.05)
    # facing downhill now (α = 90°), though no window was seen there since
    est.update(31.0, 0.0, 0.0, math.pi / 2, True)
    assert est.accel_bias_m_s2 == pytest.approx(g, abs=0.05)
    est.update(31.001, 0.0, 0.0, -math.pi / 2, True)
    assert est.accel_bias_m_s2 == pytest.approx(-g, abs=0.05)


def test_before_anything_is_learnt_it_is_the_rated_load_on_a_level_floor():
    est = LoadEstimator(ROBOT_KG, LOAD_KG)
    assert est.mass_kg == ROBOT_KG + LOAD_KG
    assert est.disturbance_n == 0.0 and est.accel_bias_m_s2 == 0.0
    # the band spans both masses: the stop rule brakes the heavy end, 70 kg
    assert 1.0 / est.inverse_mass_low == pytest.approx(70.0)
    assert 1.0 / est.inverse_mass_high == pytest.approx(30.0)


def test_a_constant_push_does_not_tell_the_mass_and_the_band_stays_wide():
    """The person pushes at their force limit all the way (the regressors ∫F dt and the
    slope's are collinear): the sum of push and slope is learnt, the mass's band stays
    open."""
    est = LoadEstimator(ROBOT_KG, LOAD_KG, settle_s=0.0)
    u = 0.0
    for k in range(3000):
        t = k * 0.001
        u += (43.0 - 25.0) / 57.0 * 0.001
        est.update(t, u, 43.0, 0.0, False)
    assert est.updates > 10
    heavy, light = 1.0 / est.inverse_mass_low, 1.0 / est.inverse_mass_high
    assert heavy - light > 15.0
    # what it does know: the robot's free acceleration under this push
    th = est.theta
    accel = th[0] * 43.0 + th[1] - th[3] * u
    assert accel == pytest.approx(18.0 / 57.0, rel=0.05)


def test_a_load_put_on_while_rolling_opens_the_band_at_once():
    """Trained on the bare robot, then 40 kg more without a stop: the first windows that
    disagree open the band again, so the heavy end covers the new mass within 2 s."""
    est = LoadEstimator(ROBOT_KG, LOAD_KG)
    walk(est, 30.0, 0.0, 0.0, 5.0, seconds=12.0)
    assert 1.0 / est.inverse_mass_low < 35.0
    before = est.reopened
    history = walk(est, 70.0, 0.0, 0.0, 5.0, seconds=6.0, start_s=12.0)
    assert est.reopened > before
    assert history[1][1] >= 69.0                 # the heavy end, 2 s after the change
    assert est.mass_kg == pytest.approx(70.0, rel=0.05)


def test_braked_windows_teach_nothing_and_the_band_grows_while_blind():
    est = LoadEstimator(ROBOT_KG, LOAD_KG)
    walk(est, 40.0, 0.0, 0.0, 5.0, braking=True)
    assert est.updates == 0 and est.mass_kg == ROBOT_KG + LOAD_KG
    # learnt, then held 60 s: nothing changes while held, and the first window after it
    # carries 60 s of random walk (an estimator held 1 s is surer after its first window)
    def first_window_after(held_s):
        est = LoadEstimator(ROBOT_KG, LOAD_KG)
        walk(est, 40.0, 0.1, 0.0, 5.0, seconds=9.0)
        var = est.P[1][1]
        for k in range(int(held_s * 1000)):
            est.update(9.0 + k * 0.001, 0.5, 10.0, 0.0, True)
        assert est.P[1][1] == var
        count, t = est.updates, 9.0 + held_s
        while est.updates == count:
            est.update(t, 0.5, 10.0, 0.0, False)
            t += 0.001
        return est.P[1][1]
    assert first_window_after(60.0) > 2.0 * first_window_after(1.0)


def test_the_brakes_torque_decaying_after_release_is_waited_out():
    est = LoadEstimator(ROBOT_KG, LOAD_KG, settle_s=0.5)
    est.update(0.0, 0.0, 0.0, 0.0, True)
    for k in range(1, 700):
        est.update(k * 0.001, 0.1, 10.0, 0.0, False)
    # free from 1 ms on; nothing counted before 0.5 s, one 0.2 s window after it
    assert est.updates == 0
    est.update(0.702, 0.1, 10.0, 0.0, False)
    assert est.updates == 1


def test_a_non_finite_sample_breaks_the_window_not_the_estimate():
    est = LoadEstimator(ROBOT_KG, LOAD_KG, settle_s=0.0)
    walk(est, 45.0, 0.0, 0.0, 5.0, seconds=8.0)
    before = est.mass_kg
    for bad in (math.nan, math.inf):
        est.update(9.0, bad, 10.0, 0.0, False)
        est.update(9.001, 0.3, bad, 0.0, False)
        est.update(9.002, 0.3, 10.0, bad, False)
    assert est.mass_kg == before and math.isfinite(est.disturbance_n)


def test_standing_still_long_enough_opens_the_mass_again():
    """A load goes on or comes off while the robot stands: after rest_s the band widens."""
    est = LoadEstimator(ROBOT_KG, LOAD_KG, rest_s=3.0)
    walk(est, 40.0, 0.0, 0.0, 5.0, seconds=12.0)
    narrow = 1.0 / est.inverse_mass_low - 1.0 / est.inverse_mass_high
    for k in range(3500):
        est.update(12.0 + k * 0.001, 0.0, 0.0, 0.0, True)
    wide = 1.0 / est.inverse_mass_low - 1.0 / est.inverse_mass_high
    assert narrow < 10.0 and wide > 35.0


def test_reset_goes_back_to_the_prior():
    est = LoadEstimator(ROBOT_KG, LOAD_KG)
    walk(est, 40.0, 0.2, 0.0, 5.0, seconds=8.0)
    est.reset()
    assert est.mass_kg == 70.0 and est.disturbance_n == 0.0 and est.updates == 0


@pytest.mark.parametrize("kwargs, field", [
    ({"robot_mass_kg": 0.0}, "robot_mass_kg"), ({"robot_mass_kg": math.nan}, "robot_mass_kg"),
    ({"max_load_kg": -1.0}, "max_load_kg"), ({"window_s": 0.0}, "window_s"),
    ({"settle_s": -0.1}, "settle_s"), ({"speed_noise_m_s": 0.0}, "speed_noise_m_s"),
    ({"max_slope_deg": math.inf}, "max_slope_deg"), ({"reopen_sigma": 0.0}, "reopen_sigma"),
    ({"mass_walk": -1.0}, "mass_walk")])
def test_bad_parameters_are_refused_by_name(kwargs, field):
    args = {"robot_mass_kg": ROBOT_KG, "max_load_kg": LOAD_KG} | kwargs
    with pytest.raises(ParameterError) as err:
        LoadEstimator(**args)
    assert err.value.field == field


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-5.0, 5.0), st.floats(-500.0, 500.0),
                          st.floats(-10.0, 10.0), st.booleans()), min_size=1, max_size=400))
def test_whatever_it_is_fed_the_estimates_stay_in_their_bounds(samples):
    est = LoadEstimator(ROBOT_KG, LOAD_KG, settle_s=0.0, window_s=0.005)
    cap = GRAVITY_M_S2 * math.sin(math.radians(10.0))
    for k, (u, f, heading, braking) in enumerate(samples):
        est.update(k * 0.001, u, f, heading, braking)
        assert ROBOT_KG <= est.mass_kg <= ROBOT_KG + LOAD_KG
        assert 1 / 70.0 - 1e-12 <= est.inverse_mass_low <= est.inverse_mass <= \
            est.inverse_mass_high <= 1 / 30.0 + 1e-12
        assert abs(est.slope_x_m_s2) <= cap and abs(est.slope_y_m_s2) <= cap
        assert abs(est.accel_bias_m_s2) <= math.sqrt(2.0) * cap + 1e-9
        assert 0.0 <= est.drag_n_s_per_m <= 50.0
        assert all(math.isfinite(v) for row in est.P for v in row)
