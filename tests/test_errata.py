"""One test per erratum of derivations.md: the printed form fails, ours holds.

Each check is against an independent computation: rigid-body kinematics, numerical
determinants and gradients, or numerical differentiation.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from control import caster_rates_from_twist, force_map, paper_robot
from control.kinematics import paper_forward_kinematics
from control.laws import (
    path_reference,
    potential,
    potential_force,
    printed_wrench_eq27_30,
    virtual_force_to_wrench,
)
from control.parameters import RobotParameters

PAPER_THETAS = [math.pi / 2, 3 * math.pi / 2]


def _layout(thetas, L=0.2, B=0.5):
    base = paper_robot().to_table()
    base["caster_pivots_m"] = [[L * math.cos(t), L * math.sin(t)] for t in thetas]
    base["rigid_wheel_m"] = [B, 0.0]
    return RobotParameters.from_table(base)


def _rates(params, twist, phis):
    wheel, pivot = [0.0, 0.0], [0.0, 0.0]
    caster_rates_from_twist(params, twist, phis, wheel, pivot)
    return [wheel[0], pivot[0], wheel[1], pivot[1]]


def _forward(params, thetas, phis, omega, printed):
    L = math.hypot(*params.caster_pivots_m[0])
    return np.array(paper_forward_kinematics(params.wheel_radius_m, params.caster_offset_m, L,
                                             thetas, phis, omega, printed=printed))


def test_eq4_jacobian_sign_erratum():
    """Paper layout: with J(3,2) = −s·cos(θ−φ)/(2L) as printed the turn rate is wrong by O(1)."""
    params = paper_robot()
    twist = np.array([0.5, -0.3 * 0.5, 0.3])
    phis = [0.4, -0.7]
    omega = _rates(params, twist, phis)
    ours = _forward(params, PAPER_THETAS, phis, omega, printed=False)
    printed = _forward(params, PAPER_THETAS, phis, omega, printed=True)
    assert np.allclose(ours, twist, atol=1e-12)
    assert np.max(np.abs(printed - twist)) > 0.05        # O(1) relative to |α̇| = 0.3


def test_eq5_general_layout_erratum():
    """A general layout (θ = 60°, 200°): the printed R lacks the Σ sin θ / Σ cos θ terms."""
    thetas = [math.radians(60), math.radians(200)]
    params = _layout(thetas)
    twist = np.array([0.4, 0.1, -0.5])
    phis = [0.3, 1.1]
    omega = _rates(params, twist, phis)
    ours = _forward(params, thetas, phis, omega, printed=False)
    assert np.allclose(ours, twist, atol=1e-12)
    # Printed R but corrected J: only the eq. (5) erratum is left, and it alone is wrong.
    from control.kinematics import _solve3, paper_jacobian_terms
    L = 0.2
    R_printed, _ = paper_jacobian_terms(params.wheel_radius_m, params.caster_offset_m, L,
                                        thetas, phis, printed=True)
    _, J_ours = paper_jacobian_terms(params.wheel_radius_m, params.caster_offset_m, L,
                                     thetas, phis, printed=False)
    rhs = [sum(J_ours[k][j] * omega[j] for j in range(4)) for k in range(3)]
    only_eq5_wrong = np.array(_solve3(R_printed, rhs))
    assert np.max(np.abs(only_eq5_wrong - twist)) > 0.05
    # ... and for the paper's own layout the extra terms vanish.
    R_ours, _ = paper_jacobian_terms(0.05, 0.03, L, PAPER_THETAS, phis, printed=False)
    R_pr, _ = paper_jacobian_terms(0.05, 0.03, L, PAPER_THETAS, phis, printed=True)
    assert np.allclose(R_ours, R_pr, atol=1e-15)


def test_eq11_force_map_matches_printed_for_paper_layout():
    """Eq. (11) is correct as printed for θ = 90°/270°: the general A reduces to it."""
    params = paper_robot()
    r, B, L = params.wheel_radius_m, params.rigid_wheel_m[0], 0.2
    for phis in ([0.3, -1.2], [2.0, 0.1], [-3.0, 1.5]):
        p1, p2 = phis
        printed = np.array([[math.cos(p1), math.cos(p2)],
                            [-B * math.sin(p1) - L * math.cos(p1),
                             -B * math.sin(p2) + L * math.cos(p2)]]) / r
        assert np.allclose(force_map(params, phis), printed, atol=1e-12)


def test_eq12_determinant_erratum():
    """det A = (1/r²)(B sin(φ1−φ2) + 2L cos φ1 cos φ2): 2L, not L/2 as printed."""
    params = paper_robot()
    r, B, L = params.wheel_radius_m, params.rigid_wheel_m[0], 0.2
    for phis in ([0.3, -1.2], [2.0, 0.1], [0.0, 0.0]):
        p1, p2 = phis
        numeric = np.linalg.det(np.array(force_map(params, phis)))
        ours = (B * math.sin(p1 - p2) + 2 * L * math.cos(p1) * math.cos(p2)) / r**2
        printed = (B * math.sin(p1 - p2) + L / 2 * math.cos(p1) * math.cos(p2)) / r**2
        assert numeric == pytest.approx(ours, rel=1e-12, abs=1e-9)
        assert abs(numeric - printed) > 1.0


def test_eq13_singular_set_is_a_curve():
    """A is singular on the whole curve B sin(φ1−φ2) + 2L cos φ1 cos φ2 = 0, not only at the
    four points of eq. (13); geometrically the force lines meet on the axle line x = B."""
    params = paper_robot()
    B, L = params.rigid_wheel_m[0], 0.2
    assert abs(np.linalg.det(np.array(force_map(params, [math.pi / 2, math.pi / 2])))) < 1e-9
    for phi1 in np.linspace(-1.4, 1.4, 15):
        phi2 = math.atan((B * math.sin(phi1) + 2 * L * math.cos(phi1)) / (B * math.cos(phi1)))
        # not one of eq. (13)'s points
        assert min(abs(abs(phi1) - math.pi / 2), abs(abs(phi2) - math.pi / 2)) > 0.1
        a = np.array(force_map(params, [phi1, phi2]))
        assert np.linalg.svd(a, compute_uv=False)[-1] < 1e-12 * np.linalg.norm(a)
        # both force lines (through each pivot along h_i) cross x = B at the same point
        ys = [cy + (B - cx) * math.tan(p)
              for (cx, cy), p in zip(params.caster_pivots_m, [phi1, phi2], strict=True)]
        assert ys[0] == pytest.approx(ys[1], abs=1e-9)


def test_eq19_path_parameters_swapped():
    """Printed b = 4.0 m, a = 0.25 m gives a path 8 m wide with slopes up to 100: no lab
    path. The defaults a = 4.0 m (period), b = 0.25 m (amplitude) give slope ≤ 0.4."""
    xs = np.linspace(0, 8, 4001)
    def max_slope(a, b):
        y = np.array([path_reference(x, 0.0, period_m=a, amplitude_m=b)[0] for x in xs])
        return np.max(np.abs(np.gradient(y, xs)))
    assert max_slope(4.0, 0.25) == pytest.approx(2 * math.pi * 0.25 / 4.0, rel=1e-3)
    assert max_slope(4.0, 0.25) < 0.5
    assert max_slope(0.25, 4.0) > 90                          # printed values: slope ~100
    y_default = [path_reference(x, 0.0)[0] for x in xs]
    assert min(y_default) == pytest.approx(-0.5, abs=1e-6) and max(y_default) <= 1e-12


def test_eq20_velocity_sign_erratum():
    """ẏ_des = d/dt y_des(x(t)): ours matches numerical differentiation; the printed sign fails."""
    a, b, xdot = 4.0, 0.25, 0.7
    for x in (0.3, 1.1, 2.6, 3.5):
        h = 1e-6
        numeric = (path_reference(x + xdot * h, xdot)[0]
                   - path_reference(x - xdot * h, xdot)[0]) / (2 * h)
        ours = path_reference(x, xdot)[1]
        printed = 2 * math.pi * b * xdot / a * math.sin(2 * math.pi * x / a)
        assert ours == pytest.approx(numeric, rel=1e-6)
        assert printed == pytest.approx(-numeric, rel=1e-6)


def test_eq26_potential_gradient_erratum():
    """F = −∇U = (kπ/ρ0) sin(πρ/ρ0) ∇ρ: matches the numerical gradient; the printed factor ρ
    in place of the unit vector does not."""
    k, rho0 = 8.0, 0.8
    obstacle = (1.5, 0.5, 0.1)
    for point in ((1.9, 0.6), (1.2, 0.1), (1.5, 1.0)):
        def U(p):
            distance = math.hypot(p[0] - obstacle[0], p[1] - obstacle[1]) - obstacle[2]
            return potential(distance, rho0, k)
        h = 1e-6
        grad = np.array([(U((point[0] + h, point[1])) - U((point[0] - h, point[1]))) / (2 * h),
                         (U((point[0], point[1] + h)) - U((point[0], point[1] - h))) / (2 * h)])
        ours = np.array(potential_force(point, [obstacle], rho0, k))
        assert np.allclose(ours, -grad, rtol=1e-6, atol=1e-8)
        rho = math.hypot(point[0] - obstacle[0], point[1] - obstacle[1]) - obstacle[2]
        printed_magnitude = k * math.pi / rho0 * rho * math.sin(math.pi * rho / rho0)
        assert abs(printed_magnitude - np.linalg.norm(grad)) > 0.1 * np.linalg.norm(grad)


def test_eq27_30_mapping_erratum():
    """The printed atan(F_x/F_y) mapping does not reproduce eq. (22)–(23) for F = (0, f_p)
    and cannot tell F from −F; F_d = [F·e_x, R·F·e_y] does both."""
    R = 0.3
    for alpha in (0.2, 1.0, -0.6):
        for f_p in (3.0, -3.0):
            ours = virtual_force_to_wrench((0.0, f_p), alpha, R)
            assert ours == pytest.approx((f_p * math.sin(alpha), R * f_p * math.cos(alpha)))
            printed = printed_wrench_eq27_30((0.0, f_p), alpha, R)
            assert not np.allclose(printed, ours, atol=1e-3)
    F = (2.0, 1.5)
    neg = (-2.0, -1.5)
    assert printed_wrench_eq27_30(F, 0.4, R) == pytest.approx(printed_wrench_eq27_30(neg, 0.4, R))
    ours_f, ours_neg = virtual_force_to_wrench(F, 0.4, R), virtual_force_to_wrench(neg, 0.4, R)
    assert ours_neg == pytest.approx((-ours_f[0], -ours_f[1]))


def test_virtual_force_mapping_is_the_moment_about_the_rigid_wheel():
    """Independent check: a force F at P = w + R e_x has moment (P − w) × F about w, and its
    e_x component is the force the rigid wheel does not take."""
    rng = np.random.default_rng(0)
    R = 0.3
    for _ in range(20):
        alpha = rng.uniform(-3, 3)
        F = rng.normal(size=2)
        ex = np.array([math.cos(alpha), math.sin(alpha)])
        arm = R * ex
        moment = arm[0] * F[1] - arm[1] * F[0]
        assert virtual_force_to_wrench(F, alpha, R) == pytest.approx((F @ ex, moment))


def test_potential_weakness_needs_a_stop_rule():
    """The potential's force peaks at ρ = ρ0/2 and is zero at contact (ρ = 0): it cannot by
    itself prevent a collision. The independent stop rule measures the footprint's clearance."""
    from control.laws import footprint_clearance
    k, rho0 = 8.0, 0.8
    obstacle = (2.0, 0.0, 0.3)
    magnitude = [math.hypot(*potential_force((2.0 - 0.3 - rho, 0.0), [obstacle], rho0, k))
                 for rho in np.linspace(0, rho0, 81)]
    assert magnitude[0] == pytest.approx(0.0, abs=1e-12)          # contact: no force at all
    assert int(np.argmax(magnitude)) == 40                         # peak at ρ0/2
    assert max(magnitude) == pytest.approx(k * math.pi / rho0)
    footprint = (-0.35, 0.65, -0.3, 0.3)
    # robot origin 1.0 m before the obstacle centre: front edge at 0.65, surface at 1.7
    assert footprint_clearance((0.05, 0.0, 0.0), footprint, [obstacle]) == pytest.approx(1.0)
    assert footprint_clearance((1.2, 0.0, 0.0), footprint, [obstacle]) < 0      # overlapping
    # heading −90°: the side y = +0.3 faces +x, at world x = 1.3; the surface is at 1.7
    assert (footprint_clearance((1.0, 0.0, -math.pi / 2), footprint, [obstacle])
            == pytest.approx(0.4))
    assert footprint_clearance((0, 0, 0), footprint, []) == math.inf


def test_stopping_distance():
    from control.laws import stopping_distance
    # 0.5 m/s closing, 40 N push against 80 N of brakes on 30 kg: a = 4/3 m/s²
    assert stopping_distance(0.5, 40.0, 80.0, 30.0, 0.1) == pytest.approx(0.05 + 0.25 / (8 / 3))
    assert stopping_distance(-0.3, 40.0, 80.0, 30.0, 0.1) == 0.0          # moving away
    assert stopping_distance(0.5, 100.0, 80.0, 30.0, 0.0) == pytest.approx(0.25 / 0.4)  # floor
