"""Caster kinematics (eq. 1–6 corrected) and odometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from conftest import angles, finite, robot_layouts
from control import (
    Odometry,
    caster_rates_from_twist,
    integrate_twist,
    paper_forward_kinematics,
    paper_robot,
    twist_from_caster_rates,
)
from control.kinematics import wrap_angle

speeds = st.floats(-3.0, 3.0, **finite)
turn_rates = st.floats(-4.0, 4.0, **finite)


def _contact_velocity(params, twist, phi, i, wheel_rate, pivot_rate):
    """Velocity of caster i's contact point computed from rigid-body motion (independent of
    the library): pivot velocity plus the caster's rotation about the pivot."""
    vx, vy, wz = twist
    cx, cy = params.caster_pivots_m[i]
    s = params.caster_offset_m
    vc = np.array([vx - wz * cy, vy + wz * cx])
    h = np.array([math.cos(phi), math.sin(phi)])
    caster_rate_world = wz + pivot_rate
    # contact = c − s·h; d/dt(−s·h) = −s·(caster rate)·n
    n = np.array([-h[1], h[0]])
    return vc - s * caster_rate_world * n, h, n


@given(robot_layouts(), speeds, speeds, turn_rates, st.data())
def test_inverse_kinematics_is_rolling_without_slip(params, vx, vy, wz, data):
    phis = [data.draw(angles) for _ in range(params.caster_count)]
    wheel = [0.0] * params.caster_count
    pivot = [0.0] * params.caster_count
    caster_rates_from_twist(params, (vx, vy, wz), phis, wheel, pivot)
    for i, phi in enumerate(phis):
        v_contact, h, n = _contact_velocity(params, (vx, vy, wz), phi, i, wheel[i], pivot[i])
        # no lateral slip at the contact, and the wheel's rolling speed r·ω along h
        assert abs(v_contact @ n) < 1e-9 * (1 + abs(vx) + abs(vy) + abs(wz))
        assert v_contact @ h == pytest.approx(params.wheel_radius_m * wheel[i], abs=1e-9)


@given(robot_layouts(), speeds, speeds, turn_rates, st.data())
def test_round_trip_without_constraint(params, vx, vy, wz, data):
    phis = [data.draw(angles) for _ in range(params.caster_count)]
    wheel = [0.0] * params.caster_count
    pivot = [0.0] * params.caster_count
    caster_rates_from_twist(params, (vx, vy, wz), phis, wheel, pivot)
    # Contact points must be distinct for the twist to be observable (module docstring).
    offset = params.caster_offset_m
    contacts = [(cx - offset * math.cos(p), cy - offset * math.sin(p))
                for (cx, cy), p in zip(params.caster_pivots_m, phis, strict=True)]
    assume(max(math.dist(contacts[0], c) for c in contacts[1:]) > 1e-3)
    got = twist_from_caster_rates(params, phis, wheel, pivot, rigid_wheel_constraint=False)
    scale = 1 + abs(vx) + abs(vy) + abs(wz)
    assert got == pytest.approx((vx, vy, wz), abs=1e-8 * scale)


@given(robot_layouts(), speeds, turn_rates, st.data())
def test_round_trip_with_rigid_wheel_constraint(params, vx, wz, data):
    phis = [data.draw(angles) for _ in range(params.caster_count)]
    vy = -wz * params.rigid_wheel_m[0]     # a twist the rigid wheel allows
    wheel = [0.0] * params.caster_count
    pivot = [0.0] * params.caster_count
    caster_rates_from_twist(params, (vx, vy, wz), phis, wheel, pivot)
    got = twist_from_caster_rates(params, phis, wheel, pivot, rigid_wheel_constraint=True)
    scale = 1 + abs(vx) + abs(vy) + abs(wz)
    assert got == pytest.approx((vx, vy, wz), abs=1e-8 * scale)


def test_least_squares_uses_all_casters():
    """With noisy rates, the 2N-row least squares is the numpy lstsq solution."""
    params = paper_robot()
    rng = np.random.default_rng(3)
    phis = list(rng.uniform(-3, 3, 2))
    wheel = list(rng.normal(size=2))
    pivot = list(rng.normal(size=2))
    rows, rhs = [], []
    for i, ((cx, cy), p) in enumerate(zip(params.caster_pivots_m, phis, strict=True)):
        c, s = math.cos(p), math.sin(p)
        rows.append([c, s, cx * s - cy * c])
        rhs.append(params.wheel_radius_m * wheel[i])
        rows.append([-s, c, cx * c + cy * s - params.caster_offset_m])
        rhs.append(params.caster_offset_m * pivot[i])
    expected = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)[0]
    got = twist_from_caster_rates(params, phis, wheel, pivot, rigid_wheel_constraint=False)
    assert np.allclose(got, expected, atol=1e-12)


@given(speeds, turn_rates, st.lists(angles, min_size=2, max_size=2))
def test_paper_closed_form_matches_least_squares(vx, wz, phis):
    """The corrected eq. (1)–(6) closed form agrees with the least-squares forward map."""
    params = paper_robot()
    vy = -wz * params.rigid_wheel_m[0]
    wheel, pivot = [0.0, 0.0], [0.0, 0.0]
    caster_rates_from_twist(params, (vx, vy, wz), phis, wheel, pivot)
    L = params.caster_pivots_m[0][1]
    omega = [wheel[0], pivot[0], wheel[1], pivot[1]]
    got = paper_forward_kinematics(params.wheel_radius_m, params.caster_offset_m, L,
                                   [math.pi / 2, 3 * math.pi / 2], phis, omega)
    assert got == pytest.approx((vx, vy, wz), abs=1e-9 * (1 + abs(vx) + abs(wz)))


# ------------------------------------------------------------------------- odometry


def _steady_pivot_angles(params, twist):
    """Pivot angles at which each trailing caster is aligned for a constant twist: the
    caster heading is the pivot velocity direction rotated so that n·v_c = s·α̇."""
    vx, vy, wz = twist
    out = []
    for cx, cy in params.caster_pivots_m:
        vcx, vcy = vx - wz * cy, vy + wz * cx
        speed = math.hypot(vcx, vcy)
        # n·v_c = s·wz with |v_c| = speed: angle between h and v_c is asin(s·wz/speed)
        out.append(math.atan2(vcy, vcx) - math.asin(params.caster_offset_m * wz / speed))
    return out


# The reference below goes through the centre of rotation at distance v/ω, which loses
# precision for |ω| ≪ 1e-3; straight motion (ω = 0) is checked exactly.
@given(st.floats(0.2, 1.5, **finite),
       st.one_of(st.just(0.0), st.floats(1e-3, 1.0, **finite), st.floats(-1.0, -1e-3, **finite)),
       st.floats(0.001, 2.0, **finite))
def test_odometry_is_exact_over_a_step(speed, turn, dt):
    """Constant twist with aligned casters: one odometry step of any length lands on the arc."""
    params = paper_robot()
    twist = (speed, -turn * params.rigid_wheel_m[0], turn)
    phis = _steady_pivot_angles(params, twist)
    wheel, pivot = [0.0, 0.0], [0.0, 0.0]
    caster_rates_from_twist(params, twist, phis, wheel, pivot)
    assert max(abs(p) for p in pivot) < 1e-9        # aligned: no swivel
    odo = Odometry(params, pose=(1.0, -2.0, 0.3))
    pose = odo.update([w * dt for w in wheel], phis, phis, dt)
    # Analytic pose of the origin after rotating about the instantaneous centre.
    x0, y0, a0 = 1.0, -2.0, 0.3
    vx_w = math.cos(a0) * twist[0] - math.sin(a0) * twist[1]
    vy_w = math.sin(a0) * twist[0] + math.cos(a0) * twist[1]
    if abs(turn) < 1e-12:
        expected = (x0 + vx_w * dt, y0 + vy_w * dt, a0)
    else:
        # centre of rotation in the world: p0 + ẑ×v / ω
        cx, cy = x0 - vy_w / turn, y0 + vx_w / turn
        th = turn * dt
        rx, ry = x0 - cx, y0 - cy
        expected = (cx + math.cos(th) * rx - math.sin(th) * ry,
                    cy + math.sin(th) * rx + math.cos(th) * ry, wrap_angle(a0 + th))
    assert pose[:2] == pytest.approx(expected[:2], abs=1e-9)
    assert wrap_angle(pose[2] - expected[2]) == pytest.approx(0.0, abs=1e-12)


def test_odometry_many_small_steps_equal_one_large_step():
    params = paper_robot()
    twist = (0.8, -0.4 * params.rigid_wheel_m[0], 0.4)
    phis = _steady_pivot_angles(params, twist)
    wheel, pivot = [0.0, 0.0], [0.0, 0.0]
    caster_rates_from_twist(params, twist, phis, wheel, pivot)
    one = Odometry(params)
    one.update([w * 3.0 for w in wheel], phis, phis, 3.0)
    many = Odometry(params)
    for _ in range(3000):
        many.update([w * 1e-3 for w in wheel], phis, phis, 1e-3)
    assert (many.x_m, many.y_m) == pytest.approx((one.x_m, one.y_m), abs=1e-9)
    assert many.heading_rad == pytest.approx(one.heading_rad, abs=1e-9)


def test_odometry_ignores_bad_dt_and_bad_samples():
    odo = Odometry(paper_robot(), pose=(1.0, 2.0, 0.5))
    for dt in (0.0, -1e-3, math.nan, math.inf):
        assert odo.update([1.0, 1.0], [0.0, 0.0], [0.1, 0.1], dt) == (1.0, 2.0, 0.5)
    assert odo.update([math.nan, 1.0], [0.0, 0.0], [0.1, 0.1], 1e-3) == (1.0, 2.0, 0.5)
    assert odo.update([0.0, 0.0], [0.0, math.inf], [0.1, 0.1], 1e-3) == (1.0, 2.0, 0.5)
    # and the next good sample moves it again
    assert odo.update([1.0, 1.0], [0.0, 0.0], [0.0, 0.0], 1e-3) != (1.0, 2.0, 0.5)


def test_integrate_twist_small_rotation_series_is_accurate():
    """Below the series switch-over the result equals the closed-form arc."""
    for wz in (0.99e-4, 3e-5, 1e-8, 0.0):
        got = integrate_twist((0.5, -0.2, 0.3), (1.0, 0.2, wz), 1.0)
        if wz == 0.0:
            a, b = 1.0, 0.0
        else:
            # 1 − cos θ = 2 sin²(θ/2), free of cancellation
            a, b = math.sin(wz) / wz, 2 * math.sin(wz / 2) ** 2 / wz
        dx, dy = a * 1.0 - b * 0.2, b * 1.0 + a * 0.2
        c, s = math.cos(0.3), math.sin(0.3)
        assert got == pytest.approx((0.5 + c * dx - s * dy, -0.2 + s * dx + c * dy, 0.3 + wz),
                                    abs=1e-12)


def test_representative_point_velocity_is_the_derivative_of_its_position():
    """P's world velocity (control.laws) equals the time derivative of P's position when the
    frame origin moves with a constant twist (central difference of integrate_twist)."""
    import math

    from control import integrate_twist, paper_robot
    from control.laws import representative_point, representative_point_velocity
    p = paper_robot()
    twist, pose, h = (0.7, -0.05, 0.4), (1.0, -2.0, 0.6), 1e-6
    ahead = integrate_twist(pose, twist, h)
    behind = integrate_twist(pose, (-twist[0], -twist[1], -twist[2]), h)
    pa = representative_point(ahead, p.rigid_wheel_m, p.representative_distance_m)
    pb = representative_point(behind, p.rigid_wheel_m, p.representative_distance_m)
    vx, vy = representative_point_velocity(twist, pose[2], p.rigid_wheel_m,
                                           p.representative_distance_m)
    assert math.isclose(vx, (pa[0] - pb[0]) / (2 * h), abs_tol=1e-6)
    assert math.isclose(vy, (pa[1] - pb[1]) / (2 * h), abs_tol=1e-6)
