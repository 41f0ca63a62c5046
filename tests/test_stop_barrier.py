"""The stop barrier (docs/control.md#the-stop-barrier): the control-barrier-function layer
that slows the robot before the stop rule must latch.

``h = c − c_min − d(v)``, ``d(v) = v·τ + v²/(2a)`` (control.laws.braking_distance); the
least deceleration that keeps ``ḣ ≥ −γh`` is ``(v − γh)/(τ + v/a)`` when positive."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.laws import barrier_deceleration_m_s2, barrier_distance_m, braking_distance


def _h(clearance, v, a, lag, ap=0.0, c_min=0.05):
    return clearance - c_min - barrier_distance_m(v, a, lag, ap)


def test_the_barriers_distance_is_the_stop_rules_plus_what_the_lag_lets_the_push_gain():
    for v, a, lag in ((0.5, 1.0, 0.3), (1.2, 0.3, 0.1), (0.0, 0.5, 0.2)):
        assert barrier_distance_m(v, a, lag) == pytest.approx(braking_distance(v, a, lag))
    # accelerating at a_p over τ, then decelerating at a from v + a_p·τ
    v, a, lag, ap = 0.2, 0.8, 0.3, 0.5
    reached = v + ap * lag
    assert barrier_distance_m(v, a, lag, ap) == pytest.approx(
        v * lag + 0.5 * ap * lag ** 2 + reached ** 2 / (2 * a))


@settings(max_examples=300, deadline=None)
@given(clearance=st.floats(0.1, 3.0), v=st.floats(1e-3, 1.5), a=st.floats(0.2, 3.0),
       lag=st.floats(0.0, 0.5), rate=st.floats(0.1, 10.0), ap=st.floats(0.0, 2.0))
def test_the_barriers_deceleration_holds_the_rate_it_asks(clearance, v, a, lag, rate, ap):
    """Moving (v > 0), a step of the asked deceleration (the closing speed v shrinking the
    clearance) changes h at −γh where the barrier acts, and where it asks nothing h falls no
    faster than that anyway (finite differences, 1 µs)."""
    h = _h(clearance, v, a, lag, ap)
    decel = barrier_deceleration_m_s2(h, v, a, lag, rate, ap)
    assert decel >= 0.0
    dt = 1e-6
    h2 = _h(clearance - v * dt, v - decel * dt, a, lag, ap)
    rate_of_h = (h2 - h) / dt
    if decel > 0.0:
        assert rate_of_h == pytest.approx(-rate * h, abs=1e-3 * (1.0 + abs(rate * h)))
    else:
        assert rate_of_h >= -rate * h - 1e-3 * (1.0 + abs(rate * h))


@given(h=st.floats(-1.0, 1.0), a=st.floats(0.2, 3.0), lag=st.floats(0.0, 0.5),
       ap=st.floats(0.0, 2.0))
def test_standing_the_barrier_asks_nothing_even_inside_its_lag_zone(h, a, lag, ap):
    """v = 0: nothing to decelerate (and no division by zero with τ = 0); inside
    d(0) = ½a_pτ² + (a_pτ)²/2a, h < 0 and no braking lifts it: the barrier asks braking
    as soon as the robot moves there (next test), holding it off."""
    assert barrier_deceleration_m_s2(h, 0.0, a, lag, 2.0, ap) == 0.0
    if h < 0.0:
        assert barrier_deceleration_m_s2(h, 1e-3, a, lag, 2.0, ap) > 0.0


def test_the_barrier_asks_nothing_far_away_and_everything_at_the_boundary():
    # 2 m of margin at 0.5 m/s with γ = 2: v − γh < 0, no braking
    assert barrier_deceleration_m_s2(2.0, 0.5, 1.0, 0.3, 2.0) == 0.0
    # at h = 0 it asks v/(τ + v/a): the deceleration that holds h at 0
    assert barrier_deceleration_m_s2(0.0, 0.5, 1.0, 0.3, 2.0) == pytest.approx(0.5 / 0.8)
    # standing still: nothing
    assert barrier_deceleration_m_s2(0.0, 0.0, 1.0, 0.3, 2.0) == 0.0
    # the stop rule's floor on a (a push the brakes cannot beat)
    assert barrier_deceleration_m_s2(0.1, 0.5, -1.0, 0.3, 2.0) == pytest.approx(
        (0.5 - 0.2) / (0.3 + 0.5 / 0.2))


@pytest.mark.parametrize("push_n", [20.0, 40.0, 60.0])
def test_a_lagged_point_mass_under_the_barrier_stops_short_and_close(push_n):
    """1-D: a 50 kg robot 3 m from an obstacle, a person walking it at 0.5 m/s (a
    proportional push, 200 N per m/s, limited to ``push_n``; the robot rolls free), brakes
    of 80 N through a 0.2 s first-order lag. The barrier (γ = 2) asks its force each
    millisecond with the stop rule's deceleration (0.8 of the brakes less the measured
    push, 0.3 s planned lag), and the stop rule's full brake takes over once h < 0. It never
    touches, and ends within 0.15 m of the obstacle (the stop rule alone does too in this
    model, where the push at the trigger is the push at the stop; with the simulated
    person's PI it is not: tests/test_scenarios.py, the dead-ahead scene)."""
    def run(barrier: bool) -> float:
        mass, capacity, lag, c_min, factor = 50.0, 80.0, 0.2, 0.05, 0.8
        x, v, force, latched = 0.0, 0.5, 0.0, False
        dt = 1e-3
        for _ in range(60000):
            clearance = 3.0 - x
            assert clearance > 0.0
            person = min(push_n, max(-push_n, 200.0 * (0.5 - v)))
            decel = (factor * capacity - abs(person)) / mass
            h = clearance - c_min - braking_distance(v, decel, 0.3)
            if h < 0.0:
                latched = True
            wanted = capacity if latched else 0.0
            if barrier and not latched:
                a = barrier_deceleration_m_s2(h, v, decel, 0.3, 2.0)
                wanted = min(capacity, (a + abs(person) / mass) * mass) if a > 0.0 else 0.0
            force += (wanted - force) * dt / lag
            # at rest the brake holds up to its force (static), rolling it opposes the roll
            resist = force if v > 0.0 else min(force, max(person, 0.0))
            v = max(v + (person - resist) / mass * dt, 0.0)
            x += v * dt
            if latched and v == 0.0:
                break
        return 3.0 - x
    assert 0.0 < run(True) <= 0.15
    assert 0.0 < run(False)


# ------------------------------------------------------------- the controller's barrier


def _rule(clearance=1.0, closing=0.5, decel=1.0, push_accel=0.5):
    from types import SimpleNamespace
    return SimpleNamespace(enabled=True, clearance_now_m=clearance, clearance_m=0.05,
                           closing_m_s=closing, deceleration_m_s2=decel,
                           push_accel_m_s2=push_accel)


def _load(mass=50.0, heavy=70.0):
    from types import SimpleNamespace
    return SimpleNamespace(inverse_mass=1.0 / mass, inverse_mass_low=1.0 / heavy)


def _barrier(memory_s=10.0, rate=2.0):
    import dataclasses

    from firmware_py.config import ControllerConfig
    from firmware_py.controller import StopBarrier
    base = ControllerConfig()
    avoid = dataclasses.replace(base.avoid, barrier_rate_per_s=rate,
                                barrier_push_memory_s=memory_s)
    return StopBarrier(dataclasses.replace(base, avoid=avoid))


def test_the_barrier_brakes_against_the_travel_only_near_an_obstacle():
    b = _barrier()
    # far: the law's force, untouched
    assert b.force_along_x(_rule(clearance=3.0), _load(), 0.5, 20.0, 1e-3, 5.0) == 5.0
    assert not b.braking
    # near, rolling forward: braking (negative along x), more than the law asked
    f = b.force_along_x(_rule(clearance=0.4), _load(), 0.5, 20.0, 1e-3, 5.0)
    assert f < 0.0 and b.braking and b.force_n == pytest.approx(-f)
    # … backwards: the same braking, the other sign
    g = b.force_along_x(_rule(clearance=0.4), _load(), -0.5, 20.0, 1e-3, 5.0)
    assert g == pytest.approx(-f) and b.braking
    # a law already braking harder keeps its own
    assert b.force_along_x(_rule(clearance=0.4), _load(), 0.5, 20.0, 1e-3, -500.0) == -500.0
    # rolling past (the clearance not shrinking) at 0.8 m/s, 0.25 m off: the robot's own
    # speed counts, so it is slowed all the same
    assert b.force_along_x(_rule(clearance=0.25, closing=0.0), _load(), 0.8, 20.0, 1e-3,
                           0.0) < 0.0
    # off: the law's force
    off = _barrier(rate=0.0)
    assert off.force_along_x(_rule(clearance=0.4), _load(), 0.5, 20.0, 1e-3, 5.0) == 5.0


def test_the_barrier_remembers_the_strongest_push_for_its_memory():
    b = _barrier(memory_s=10.0)
    b.force_along_x(_rule(clearance=3.0), _load(), 0.5, -40.0, 1e-3, 0.0)
    assert b.peak_push_n == pytest.approx(40.0)
    for _ in range(10000):                      # 10 s of no push at 1 kHz
        b.force_along_x(_rule(clearance=3.0), _load(), 0.5, 0.0, 1e-3, 0.0)
    assert b.peak_push_n == pytest.approx(40.0 * math.exp(-1.0), rel=1e-3)
    # the remembered push makes the same place brake harder than a push of the moment
    near = _rule(clearance=0.5)
    remembered = b.force_along_x(near, _load(), 0.5, 0.0, 1e-3, 0.0)
    b.reset()
    assert b.peak_push_n == 0.0
    fresh = b.force_along_x(near, _load(), 0.5, 0.0, 1e-3, 0.0)
    assert remembered < fresh <= 0.0
    none = _barrier(memory_s=0.0)
    none.force_along_x(_rule(clearance=3.0), _load(), 0.5, 40.0, 1e-3, 0.0)
    none.force_along_x(_rule(clearance=3.0), _load(), 0.5, 5.0, 1e-3, 0.0)
    assert none.peak_push_n == 5.0


def test_safety_braking_is_not_traded_for_the_moment_first_laws_moment():
    """At φ = 0, −200 N and 10 N·m asked: the moment-first weight keeps about half the
    braking; the allocation the controller uses while it brakes on top of the law (the
    barrier, overspeed, brake assist) keeps the full brakes' force."""
    from control import BrakeAllocator, paper_robot
    from firmware_py.controller import MOMENT_FIRST_WEIGHT
    params = paper_robot()
    first = BrakeAllocator(params, weight=MOMENT_FIRST_WEIGHT).allocate(
        [0.0, 0.0], [1, 1], -200.0, 10.0)
    plain = BrakeAllocator(params).allocate([0.0, 0.0], [1, 1], -200.0, 10.0)
    assert first.force_n > -60.0
    assert plain.force_n < -75.0


def test_only_a_law_with_its_own_weight_gets_a_second_allocation_for_safety_braking():
    from firmware_py.config import load_scenario
    from firmware_py.controller import Controller
    path = load_scenario("path")
    avoid = load_scenario("avoid")
    stage = Controller(path.params, path.controller).command_stage
    assert stage.plain is not stage.allocator
    stage = Controller(avoid.params, avoid.controller).command_stage
    assert stage.plain is stage.allocator
