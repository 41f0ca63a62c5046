"""The moment-first path law (control/laws.py, firmware_py/controller.py): its equations
against finite differences and the rigid-wheel kinematics they come from, a closed loop on
the ideal kinematics that tracks the path, and the allocation's moment priority.

The law's derivation is in docs/control.md ("The moment-first path law")."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control.allocation import BrakeAllocator
from control.laws import (
    cosine_path_shape,
    path_error_state,
    path_reference,
    path_yaw_acceleration,
)
from control.parameters import paper_robot
from firmware_py.controller import MOMENT_FIRST_WEIGHT

periods = st.floats(2.0, 8.0)
amplitudes = st.floats(0.0, 0.4)


@settings(max_examples=200, deadline=None)
@given(x=st.floats(-10.0, 10.0), period=periods, amplitude=amplitudes)
def test_the_paths_angle_curvature_and_its_rate_are_the_derivatives(x, period, amplitude):
    """θ = atan(y′), κ = y″/(1 + y′²)^{3/2} and dκ/ds against central differences of the
    path's own y(x) (eq. 19)."""
    h = 1e-4

    def y(v: float) -> float:
        return path_reference(v, 0.0, period, amplitude)[0]

    y1 = (y(x + h) - y(x - h)) / (2 * h)
    y2 = (y(x + h) - 2 * y(x) + y(x - h)) / (h * h)
    theta, kappa, rate = cosine_path_shape(x, period, amplitude)
    assert theta == pytest.approx(math.atan(y1), abs=1e-7)
    assert kappa == pytest.approx(y2 / (1 + y1 * y1) ** 1.5, abs=1e-4)
    k_plus = cosine_path_shape(x + h, period, amplitude)[1]
    k_minus = cosine_path_shape(x - h, period, amplitude)[1]
    ds = 2 * h * math.sqrt(1 + y1 * y1)
    assert rate == pytest.approx((k_plus - k_minus) / ds, abs=1e-4)


@settings(max_examples=300, deadline=None)
@given(e=st.floats(-0.3, 0.3), rate=st.floats(-0.5, 0.5), beta=st.floats(-1.3, 1.3),
       u=st.floats(0.0, 1.5), wz=st.floats(-1.5, 1.5), vt=st.floats(0.0, 1.5),
       kappa=st.floats(-1.5, 1.5), kp=st.floats(0.0, 50.0), kd=st.floats(0.1, 20.0),
       clip=st.floats(0.01, 1.0))
def test_the_yaw_acceleration_gives_the_error_the_dynamics_asked(e, rate, beta, u, wz, vt,
                                                                 kappa, kp, kd, clip):
    """Put the law's α̈ into P's normal acceleration,
    ``a_n = −Rα̇²·sin β + (uα̇ + Rα̈)·cos β`` (u̇ = 0), less the path's ``κ·v_t²``: the error's
    second derivative is ``−k_d·(ė − ė_d)``, ``ė_d`` the clipped ``−(k_p/k_d)·e`` — wherever
    cos β is above the law's 0.2 floor."""
    R = 0.3
    accel = path_yaw_acceleration(e, rate, beta, u, wz, vt, kappa, R, kp, kd, clip)
    if math.cos(beta) < 0.2:
        return
    a_n = -R * wz * wz * math.sin(beta) + (u * wz + R * accel) * math.cos(beta)
    wanted = -kp / kd * e
    wanted = max(-clip, min(clip, wanted))
    assert a_n - kappa * vt * vt == pytest.approx(-kd * (rate - wanted), abs=1e-9)


def _ideal_loop(period, amplitude, speed, feedforward=True, approach=True):
    """The rigid wheel rolling at a steady speed along its heading, the yaw acceleration
    exactly the law's (no brake limits, no lag), from P on the crest for two periods, the
    errors as the firmware computes them (path_error_state): P's largest normal error."""
    R = 0.3
    w = 3.0
    xw, yw, alpha, wz = -R, 0.0, 0.0, 0.0
    dt = 0.001
    worst = 0.0
    for _ in range(int(2.0 * period / speed / dt)):
        c, s = math.cos(alpha), math.sin(alpha)
        px, py = xw + R * c, yw + R * s
        pvx, pvy = speed * c - R * wz * s, speed * s + R * wz * c
        e, rate, theta, vt = path_error_state(px, py, pvx, pvy, period, amplitude)
        kappa = cosine_path_shape(px, period, amplitude)[1] if feedforward else 0.0
        limit = 0.02 + vt * math.tan(math.radians(20)) if approach else math.inf
        accel = path_yaw_acceleration(e, rate, alpha - theta, speed, wz, vt, kappa, R,
                                      w * w, 2 * w, limit)
        worst = max(worst, abs(e))
        wz += accel * dt
        alpha += wz * dt
        xw += speed * math.cos(alpha) * dt
        yw += speed * math.sin(alpha) * dt
    return worst


@pytest.mark.parametrize("period,amplitude,speed", [(4.0, 0.25, 0.6), (3.0, 0.3, 0.5),
                                                    (6.0, 0.1, 1.0)])
def test_on_the_ideal_kinematics_the_law_keeps_p_on_the_path(period, amplitude, speed):
    """With the curvature fed forward and the approach clipped as the firmware does, P
    stays within a millimetre of the path."""
    assert _ideal_loop(period, amplitude, speed) < 1e-3


def test_without_the_curvature_fed_forward_it_does_not():
    """The same loop with κ = 0 in the law (and no clip) lags the path by centimetres: the
    feedforward is what keeps it on."""
    assert _ideal_loop(4.0, 0.25, 0.6, feedforward=False, approach=False) > 0.01


@settings(max_examples=200, deadline=None)
@given(phi0=st.floats(-0.6, 0.6), phi1=st.floats(-0.6, 0.6), moment=st.floats(-12.0, 12.0))
def test_the_moment_first_weight_meets_the_moment_with_the_least_braking(phi0, phi1, moment):
    """Both wheels rolling forward, F_d = (0, n): the allocation gives the moment whenever
    some torques give it, and among them the least braking (f nearest 0); beyond the brakes'
    reach, the most moment there is in that direction. The default W = M⁻¹ trades the
    moment for the force."""
    params = paper_robot()
    alloc = BrakeAllocator(params, weight=MOMENT_FIRST_WEIGHT)
    res = alloc.allocate([phi0, phi1], [1, 1], 0.0, moment)
    r = params.wheel_radius_m
    tmax, tres = params.brake_max_torque_nm, params.brake_residual_torque_nm
    wx, wy = params.rigid_wheel_m
    arms = [((cx - wx) * math.sin(p) - (cy - wy) * math.cos(p)) / r
            for (cx, cy), p in zip(params.caster_pivots_m, (phi0, phi1), strict=True)]
    heads = [math.cos(p) / r for p in (phi0, phi1)]
    # the reachable moments (each τ in [−τ_max, −τ_res] on a forward-rolling wheel)
    lo = sum(min(-tmax * a, -tres * a) for a in arms)
    hi = sum(max(-tmax * a, -tres * a) for a in arms)
    if lo + 1e-6 <= moment <= hi - 1e-6:
        # (to 0.01 N·m: W trades a moment error that small for the force, 1e-6 N⁻² to
        # 1 (N·m)⁻², where the brakes' residual torques need some braking either way)
        assert res.moment_nm == pytest.approx(moment, abs=1e-2)
        # the least braking that gives it: a grid over the box finds no |f| smaller
        best = math.inf
        steps = 200
        for i in range(steps + 1):
            t0 = -tres - (tmax - tres) * i / steps
            # t1 from the moment, if in its box
            if abs(arms[1]) < 1e-9:
                continue
            t1 = (moment - arms[0] * t0) / arms[1]
            if -tmax - 1e-9 <= t1 <= -tres + 1e-9:
                best = min(best, abs(heads[0] * t0 + heads[1] * t1))
        if best < math.inf:
            assert abs(res.force_n) <= best + 0.05 * (tmax / r)
    else:
        target = hi if moment > hi else lo
        assert res.moment_nm == pytest.approx(target, abs=2e-2)
