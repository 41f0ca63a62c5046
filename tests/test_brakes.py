"""Brake model (eq. 7): constraint, motion classifier with hysteresis, motion types, feasible
box and the current ↔ torque map."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from conftest import finite
from control import (
    AT_REST,
    MOVING_BACKWARD,
    MOVING_FORWARD,
    BrakeCurve,
    MotionClassifier,
    ParameterError,
    brake_constraint_holds,
    feasible_box,
    motion_type,
)


def test_constraint_basic_cases():
    assert brake_constraint_holds(-1.0, 2.0, MOVING_FORWARD, 2.0)
    assert not brake_constraint_holds(1.0, 2.0, MOVING_FORWARD, 2.0)     # would drive the wheel
    assert not brake_constraint_holds(-2.5, 2.0, MOVING_FORWARD, 2.0)    # beyond τ_max
    assert brake_constraint_holds(1.5, -3.0, MOVING_BACKWARD, 2.0)
    assert brake_constraint_holds(1.5, 0.01, AT_REST, 2.0)               # holding, either sign
    assert brake_constraint_holds(-1.5, 0.01, AT_REST, 2.0)
    assert not brake_constraint_holds(math.nan, 1.0, MOVING_FORWARD, 2.0)
    assert not brake_constraint_holds(-1.0, math.inf, MOVING_FORWARD, 2.0)


def test_classifier_hysteresis():
    c = MotionClassifier(1, start_threshold_rad_s=0.2, stop_threshold_rad_s=0.1)
    seq = [0.0, 0.15, 0.25, 0.15, 0.11, 0.09, 0.15, -0.15, -0.3, -0.12, -0.05, 0.5, -0.5]
    want = [0, 0, 1, 1, 1, 0, 0, 0, -1, -1, 0, 1, -1]
    got = [c.update([w])[0] for w in seq]
    assert got == want


def test_classifier_keeps_state_on_non_finite_rate():
    c = MotionClassifier(2)
    c.update([1.0, -1.0])
    assert c.update([math.nan, math.inf]) == [1, -1]
    c.reset()
    assert c.signs == [0, 0]


@given(st.lists(st.floats(-5, 5, **finite), min_size=1, max_size=200),
       st.floats(0.01, 1.0, **finite), st.floats(1.0, 3.0, **finite))
def test_classifier_sign_matches_rate_when_moving(rates, stop, ratio):
    """Whatever the history, a wheel reported moving turns in the reported direction, and
    one reported at rest turns slower than the start threshold."""
    c = MotionClassifier(1, start_threshold_rad_s=stop * ratio, stop_threshold_rad_s=stop)
    for w in rates:
        sign = c.update([w])[0]
        if sign != AT_REST:
            assert sign * w >= stop
        else:
            assert abs(w) <= stop * ratio


def test_classifier_rejects_bad_thresholds():
    with pytest.raises(ParameterError, match="stop_threshold_rad_s"):
        MotionClassifier(2, start_threshold_rad_s=0.2, stop_threshold_rad_s=0.0)
    with pytest.raises(ParameterError, match="start_threshold_rad_s"):
        MotionClassifier(2, start_threshold_rad_s=0.05, stop_threshold_rad_s=0.1)
    with pytest.raises(ParameterError, match="wheel_count"):
        MotionClassifier(0)


def test_nine_motion_types():
    """Table I's four types keep their numbers; with rest there are 9 distinct types."""
    assert motion_type(1, 1) == 1 and motion_type(1, -1) == 2
    assert motion_type(-1, 1) == 3 and motion_type(-1, -1) == 4
    types = {motion_type(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)}
    assert types == set(range(1, 10))


def test_feasible_box_per_motion():
    lo, hi = [0.0] * 3, [0.0] * 3
    feasible_box([1, 0, -1], 2.0, 0.05, lo, hi)
    assert lo == [-2.0, -2.0, 0.05] and hi == [-0.05, 2.0, 2.0]


@given(st.floats(0.0, 0.5, **finite), st.floats(0.6, 5.0, **finite), st.floats(0.1, 3.0, **finite),
       st.floats(-1.0, 10.0, **finite), st.floats(-1.0, 10.0, **finite))
def test_linear_curve_is_monotone_and_inverts(residual, tau_max, rated, i1, i2):
    curve = BrakeCurve.linear(residual, tau_max, rated)
    t1, t2 = curve.torque_from_current(i1), curve.torque_from_current(i2)
    assert residual <= t1 <= tau_max
    if i1 <= i2:
        assert t1 <= t2
    if 0.0 <= i1 <= rated:
        assert curve.current_from_torque(t1) == pytest.approx(i1, abs=1e-9)
    assert curve.current_from_torque(-t1) == curve.current_from_torque(t1)


@given(st.lists(st.floats(0.01, 1.0, **finite), min_size=1, max_size=8),
       st.lists(st.floats(0.01, 1.0, **finite), min_size=1, max_size=8), st.data())
def test_table_curve_round_trip(di, dt, data):
    k = min(len(di), len(dt))
    currents = [0.0]
    torques = [0.03]
    for a, b in zip(di[:k], dt[:k], strict=True):
        currents.append(currents[-1] + a)
        torques.append(torques[-1] + b)
    curve = BrakeCurve(currents, torques)
    tau = data.draw(st.floats(torques[0], torques[-1], **finite))
    assert curve.torque_from_current(curve.current_from_torque(tau)) == pytest.approx(tau, abs=1e-9)
    assert curve.current_from_torque(0.0) == 0.0                     # below residual: no current
    assert curve.current_from_torque(torques[-1] * 2) == currents[-1]
    assert curve.current_from_torque(math.nan) == currents[-1]       # unknown: hold


@pytest.mark.parametrize("currents, torques, field", [
    ([0.0, 0.5], [0.1], "brake_curve.torque_nm"),
    ([0.0], [0.1], "brake_curve.current_a"),
    ([0.0, 0.5, 0.4], [0.1, 1.0, 2.0], "brake_curve.current_a[2]"),
    ([0.0, 0.5], [0.1, 0.1], "brake_curve.torque_nm[1]"),
    ([0.1, 0.5], [0.1, 2.0], "brake_curve.current_a[0]"),
    ([0.0, math.nan], [0.1, 2.0], "brake_curve.current_a[1]"),
    ([0.0, 0.5], [-0.1, 2.0], "brake_curve.torque_nm[0]"),
])
def test_bad_curve_tables_name_the_field(currents, torques, field):
    with pytest.raises(ParameterError) as info:
        BrakeCurve(currents, torques)
    assert info.value.field == field
