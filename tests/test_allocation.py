"""Brake allocation (eq. 10–18): property tests of the constraint, exactness, optimality,
continuity across the singular set, and the behaviour on bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, note
from hypothesis import strategies as st

import reference_solvers as ref
from conftest import angles, finite, near_singular_angles, robot_layouts
from control import (
    CLIPPED,
    FEASIBLE,
    INVALID_INPUT,
    NEAR_SINGULAR,
    BrakeAllocator,
    MotionClassifier,
    ParameterError,
    brake_constraint_holds,
    feasible_box,
    paper_robot,
)

signs = st.sampled_from([-1, 0, 1])
forces = st.floats(-300.0, 300.0, **finite)
moments = st.floats(-150.0, 150.0, **finite)
regularisations = st.sampled_from([0.0, 0.0, 1e-6, 1e-2])
wild = st.one_of(
    st.floats(-1e-3, 1e-3, **finite),
    st.floats(-1e6, 1e6, **finite),
    st.sampled_from([0.0, -0.0, 5e-324, -5e-324, math.nan, math.inf, -math.inf, 1e300, -1e300]),
)


def _box(params, motion_signs):
    n = params.caster_count
    lo, hi = [0.0] * n, [0.0] * n
    feasible_box(motion_signs, params.brake_max_torque_nm, params.brake_residual_torque_nm, lo, hi)
    return lo, hi


def _scale(alloc, phis, lo, hi, force, moment) -> float:
    """Size of the problem in objective units: (|U F_d| + Σ|U A_i|·τ_max)²."""
    A = ref.force_matrix(alloc.params, phis)
    U = ref.weight_factor(alloc.weight)
    G = U @ A
    size = np.linalg.norm(U @ [force, moment]) + sum(
        np.linalg.norm(G[:, i]) * max(abs(lo[i]), abs(hi[i])) for i in range(G.shape[1]))
    return size * size + 1e-300


@st.composite
def problems(draw, min_casters=2, max_casters=4):
    params = draw(robot_layouts(min_casters, max_casters))
    n = params.caster_count
    if draw(st.integers(0, 2)) == 0:       # a third of the cases at or near the singular set
        phis = draw(near_singular_angles(params))
    else:
        phis = [draw(angles) for _ in range(n)]
    motion = [draw(signs) for _ in range(n)]
    lam = draw(regularisations)
    weight_kind = draw(st.sampled_from(["inertia", "diag", "full"]))
    if weight_kind == "inertia":
        weight = None
    elif weight_kind == "diag":
        weight = (draw(st.floats(0.01, 10.0, **finite)), draw(st.floats(0.01, 10.0, **finite)))
    else:
        a = draw(st.floats(0.1, 5.0, **finite))
        c = draw(st.floats(0.1, 5.0, **finite))
        b = draw(st.floats(-0.9, 0.9, **finite)) * math.sqrt(a * c)
        weight = ((a, b), (b, c))
    return params, phis, motion, lam, weight


# --------------------------------------------------------------------- the constraint


@given(robot_layouts(), st.data())
def test_brake_constraint_holds_for_every_output(params, data):
    """τ·ω ≤ 0 for every moving wheel, |τ| ≤ τ_max for all, for any geometry, angles, rate
    histories (near zero, huge, non-finite) and any F_d (huge, non-finite)."""
    n = params.caster_count
    classifier = MotionClassifier(n)
    alloc = BrakeAllocator(params, regularisation=data.draw(regularisations))
    for _ in range(data.draw(st.integers(1, 4))):
        rates = [data.draw(wild) for _ in range(n)]
        motion = classifier.update(rates)
        phis = [data.draw(st.one_of(angles, wild)) for _ in range(n)]
        force, moment = data.draw(st.one_of(forces, wild)), data.draw(st.one_of(moments, wild))
        res = alloc.allocate(phis, motion, force, moment)
        note(f"rates={rates} motion={motion} phis={phis} F_d=({force}, {moment}) "
             f"tau={res.brake_torque_nm} flags={res.flags}")
        for i in range(n):
            tau, cmd = res.brake_torque_nm[i], res.command_torque_nm[i]
            assert math.isfinite(tau) and math.isfinite(cmd)
            assert abs(tau) <= params.brake_max_torque_nm
            assert 0.0 <= cmd <= params.brake_max_torque_nm
            assert tau * motion[i] <= 0.0
            if math.isfinite(rates[i]):
                assert brake_constraint_holds(tau, rates[i], motion[i], params.brake_max_torque_nm)
                if motion[i] != 0:
                    assert tau * rates[i] <= 0.0
                else:
                    # at rest the classifier's band bounds the rate
                    assert abs(rates[i]) <= classifier.start_threshold_rad_s
        for value in (res.force_n, res.moment_nm, res.residual_force_n,
                      res.residual_moment_nm, res.objective):
            assert math.isfinite(value)


@given(problems())
def test_feasible_desired_wrench_is_realised_exactly(problem):
    """F_d = A·τ₀ for a τ₀ in the box ⇒ F_w = F_d to 1e-9 relative (λ → 0⁺ limit)."""
    params, phis, motion, _, weight = problem
    alloc = BrakeAllocator(params, weight=weight)
    lo, hi = _box(params, motion)
    rng = np.random.default_rng(abs(hash((tuple(phis), tuple(motion)))) % 2**32)
    tau0 = rng.uniform(lo, hi)
    A = ref.force_matrix(params, phis)
    force, moment = A @ tau0
    res = alloc.allocate(phis, motion, force, moment)
    U = ref.weight_factor(alloc.weight)
    err = np.linalg.norm(U @ [res.force_n - force, res.moment_nm - moment])
    target = np.linalg.norm(U @ [force, moment])
    note(f"tau0={tau0} tau={res.brake_torque_nm} err={err} target={target}")
    assert err <= 1e-9 * target + 1e-12 * math.sqrt(_scale(alloc, phis, lo, hi, 0, 0))
    assert res.flags & FEASIBLE or target < 1e-300


def _check_optimal(problem, other) -> None:
    params, phis, motion, lam, weight = problem
    method = "closed_form" if params.caster_count == 2 else "auto"
    alloc = BrakeAllocator(params, weight=weight, regularisation=lam, method=method)
    lo, hi = _box(params, motion)
    force, moment = other["fd"]
    res = alloc.allocate(phis, motion, force, moment)
    ours = ref.objective(params, alloc.weight, lam, phis, res.brake_torque_nm, force, moment)
    assert ours == pytest.approx(res.objective, rel=1e-7,
                                 abs=1e-12 * _scale(alloc, phis, lo, hi, force, moment))
    theirs = other["solve"](params, alloc.weight, lam, phis, lo, hi, force, moment)
    value = ref.objective(params, alloc.weight, lam, phis, theirs, force, moment)
    note(f"ours={ours} theirs={value} tau={res.brake_torque_nm} ref_tau={theirs}")
    # relative to the optimum, with an absolute floor at rounding level of the problem size;
    # λ > 0 goes through normal equations whose conditioning grows with 1/λ (docs/control.md)
    rel = 1e-9 if lam == 0.0 else 1e-6
    assert ours <= value * (1 + rel) + 1e-13 * _scale(alloc, phis, lo, hi, force, moment)


@given(problems(), forces, moments)
def test_never_worse_than_lsq_linear(problem, force, moment):
    _check_optimal(problem, {"fd": (force, moment), "solve": ref.solve_lsq_linear})


@given(problems(), forces, moments)
def test_never_worse_than_osqp(problem, force, moment):
    solver = ref.OsqpSolver(problem[0].caster_count)
    _check_optimal(problem, {"fd": (force, moment), "solve": solver.solve})


@given(problems(max_casters=4), forces, moments)
def test_never_worse_than_a_fine_grid(problem, force, moment):
    points = {2: 301, 3: 61, 4: 21}[problem[0].caster_count]
    _check_optimal(problem, {
        "fd": (force, moment),
        "solve": lambda *a: _grid_argmin(*a, points=points),
    })


def _grid_argmin(params, weight, lam, phis, lo, hi, force, moment, points):
    A = ref.force_matrix(params, phis)
    U = ref.weight_factor(weight)
    G, g = U @ A, U @ np.array([force, moment])
    axes = [np.linspace(a, b, points) for a, b in zip(lo, hi, strict=True)]
    mesh = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(lo))
    e = mesh @ G.T - g
    values = np.einsum("ij,ij->i", e, e) + lam * np.einsum("ij,ij->i", mesh, mesh)
    return mesh[int(np.argmin(values))]


@given(problems(min_casters=2, max_casters=2), forces, moments)
def test_closed_form_agrees_with_active_set(problem, force, moment):
    """Two casters: the closed form and the generic N-caster method give the same F_w and
    objective (and, when λ > 0 makes the solution unique, the same torques)."""
    params, phis, motion, lam, weight = problem
    closed = BrakeAllocator(params, weight=weight, regularisation=lam, method="closed_form")
    active = BrakeAllocator(params, weight=weight, regularisation=lam, method="active_set")
    a = closed.allocate(phis, motion, force, moment)
    b = active.allocate(phis, motion, force, moment)
    lo, hi = _box(params, motion)
    scale = _scale(closed, phis, lo, hi, force, moment)
    assert a.objective == pytest.approx(b.objective, rel=1e-9, abs=1e-13 * scale)
    U = ref.weight_factor(closed.weight)
    # F_w is unique (the projection onto the feasible set) whatever the method; with λ > 0
    # both solve a normal-equation system whose rounding grows with 1/λ
    tol = 1e-8 if lam == 0.0 else 1e-6
    fw_gap = U @ [a.force_n - b.force_n, a.moment_nm - b.moment_nm]
    assert np.linalg.norm(fw_gap) <= tol * math.sqrt(scale)
    if lam >= 1e-2:
        assert a.brake_torque_nm == pytest.approx(b.brake_torque_nm,
                                                  abs=1e-6 * params.brake_max_torque_nm)


# ------------------------------------------------------------------- singular set


def _singular_partner(params, phi1):
    """φ2 with det A(φ1, φ2) = 0: cos φ1·m2(φ2) = cos φ2·m1(φ1), m_i the moment arm term."""
    (c1x, c1y), (c2x, c2y) = params.caster_pivots_m
    wx, wy = params.rigid_wheel_m
    m1 = (c1x - wx) * math.sin(phi1) - (c1y - wy) * math.cos(phi1)
    return math.atan2(m1 + math.cos(phi1) * (c2y - wy), math.cos(phi1) * (c2x - wx))


@given(robot_layouts(2, 2), st.floats(-1.5, 1.5, **finite), st.lists(signs, min_size=2, max_size=2),
       forces, moments, st.sampled_from([0.0, 1e-6]), st.data())
def test_continuity_across_the_singular_set(params, phi1, motion, force, moment, lam, data):
    """Moving δ off the singular curve moves F_w no more than the feasible set moves (the
    projection bound below): F_w has no jump there. The torques may jump: exactly realising a
    feasible F_d just off the curve can need other torques than the least-braking ones on it."""
    phi2 = _singular_partner(params, phi1) + data.draw(st.sampled_from([0.0, math.pi]))
    A = ref.force_matrix(params, [phi1, phi2])
    sv = np.linalg.svd(A, compute_uv=False)
    assert sv[-1] <= 1e-9 * sv[0] + 1e-12
    alloc = BrakeAllocator(params, regularisation=lam)
    at = alloc.allocate([phi1, phi2], motion, force, moment)
    assert at.flags & NEAR_SINGULAR
    lo, hi = _box(params, motion)
    U = ref.weight_factor(alloc.weight)
    G = U @ A
    g = U @ np.array([force, moment])
    fw0 = U @ np.array([at.force_n, at.moment_nm])
    direction = np.array([data.draw(st.floats(-1, 1, **finite)),
                          data.draw(st.floats(-1, 1, **finite))])
    direction /= max(np.linalg.norm(direction), 1e-9)
    reach = np.maximum(np.abs(lo), np.abs(hi))
    for delta in (1e-3, 1e-5, 1e-7, 1e-9):
        phis = [phi1 + delta * direction[0], phi2 + delta * direction[1]]
        res = alloc.allocate(phis, motion, force, moment)
        fw = U @ np.array([res.force_n, res.moment_nm])
        # The feasible set moves by at most d (Hausdorff) when φ moves; the projection of g
        # then moves by at most d + √(2d(dist₁ + dist₂)) (projections onto convex sets). A
        # jump in F_w at the singular set would break this as δ → 0.
        Gd = U @ ref.force_matrix(params, phis)
        d = float(np.sum(np.linalg.norm(Gd - G, axis=0) * reach))
        dist = np.linalg.norm(g - fw0) + np.linalg.norm(g - fw)
        bound = d + math.sqrt(2 * d * dist)
        note(f"delta={delta} change={np.linalg.norm(fw - fw0)} bound={bound}")
        assert np.linalg.norm(fw - fw0) <= 1.01 * bound + 1e-12 * (np.linalg.norm(g) + 1)


def test_singular_set_least_braking():
    """Paper layout, both casters sideways (φ = 90°, a point of eq. 13): the brakes cannot
    make any force along x and the allocator brakes as little as possible."""
    params = paper_robot()
    alloc = BrakeAllocator(params)
    res = alloc.allocate([math.pi / 2, math.pi / 2], [0, 0], 10.0, 0.0)
    assert res.flags & NEAR_SINGULAR and res.flags & CLIPPED
    assert res.brake_torque_nm == pytest.approx([0.0, 0.0], abs=1e-9)
    assert res.residual_force_n == pytest.approx(10.0, abs=1e-9)


# --------------------------------------------------------------------- flags, input


def test_flags_feasible_and_clipped():
    params = paper_robot()
    alloc = BrakeAllocator(params)
    res = alloc.allocate([0.0, 0.0], [1, 1], -20.0, 0.0)       # pure braking, feasible
    assert res.flags & FEASIBLE and not res.flags & CLIPPED
    assert res.brake_torque_nm == pytest.approx([-0.5, -0.5])
    res = alloc.allocate([0.0, 0.0], [1, 1], +20.0, 0.0)       # cannot push: clipped
    assert res.flags & CLIPPED and not res.flags & FEASIBLE
    assert res.brake_torque_nm == pytest.approx([-params.brake_residual_torque_nm] * 2)
    assert res.residual_force_n == pytest.approx(
        20.0 + 2 * params.brake_residual_torque_nm / params.wheel_radius_m)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("where", ["force", "moment", "angle"])
def test_non_finite_input_returns_safe_command(bad, where):
    params = paper_robot()
    alloc = BrakeAllocator(params, safe_torque_nm=1.5)
    phis = [0.1, bad] if where == "angle" else [0.1, -0.2]
    force = bad if where == "force" else 3.0
    moment = bad if where == "moment" else 1.0
    res = alloc.allocate(phis, [1, -1], force, moment)
    assert res.flags == INVALID_INPUT
    assert res.command_torque_nm == [1.5, 1.5]
    assert res.brake_torque_nm == [-1.5, 1.5]           # opposing each wheel's motion
    for v in (res.force_n, res.moment_nm, res.residual_force_n, res.residual_moment_nm):
        assert math.isfinite(v)
    # and the next good call is unaffected
    good = alloc.allocate([0.0, 0.0], [1, 1], -20.0, 0.0)
    assert good.flags & FEASIBLE


@pytest.mark.parametrize("kwargs, field", [
    ({"method": "simplex"}, "allocation.method"),
    ({"regularisation": -1.0}, "allocation.regularisation"),
    ({"regularisation": math.nan}, "allocation.regularisation"),
    ({"weight": ((1.0, 2.0), (2.0, 1.0))}, "allocation.weight"),
    ({"weight": ((1.0, 0.1), (0.2, 1.0))}, "allocation.weight"),
    ({"weight": (1.0, math.nan)}, "allocation.weight"),
    ({"safe_torque_nm": 3.0}, "allocation.safe_torque_nm"),
    ({"near_singular_ratio": 2.0}, "allocation.near_singular_ratio"),
])
def test_bad_options_are_rejected_by_name(kwargs, field):
    with pytest.raises(ParameterError) as info:
        BrakeAllocator(paper_robot(), **kwargs)
    assert info.value.field == field


def test_closed_form_needs_two_casters():
    table = paper_robot().to_table()
    table["caster_pivots_m"] = [[0, 0.2], [0, -0.2], [-0.3, 0.0]]
    from control import RobotParameters
    with pytest.raises(ParameterError, match="needs 2 casters"):
        BrakeAllocator(RobotParameters.from_table(table), method="closed_form")


# ------------------------------------------------------- regressions (review of issue #2)


def _robot(**changes):
    from control import RobotParameters
    t = paper_robot().to_table()
    t.update(changes)
    return RobotParameters.from_table(t)


def test_three_casters_near_singular_feasible_is_exact():
    """Force lines nearly meeting on the axle line; F_d = A·τ₀ feasible. An earlier
    active-set version returned τ = (−2, −2, −2) with objective 828 here."""
    params = _robot(caster_pivots_m=[[0, 0.2], [0, -0.2], [-0.4, 0]])
    phis = [1.01219701138139, 1.176005207085203, 0.83798122500839]
    force, moment = -19.64265492648672, 19.64265492777827
    res = BrakeAllocator(params).allocate(phis, [0, 0, 0], force, moment)
    assert res.flags & FEASIBLE
    assert abs(res.residual_force_n) + abs(res.residual_moment_nm) < 1e-9 * 28
    lo, hi = [-2.0] * 3, [2.0] * 3
    theirs = ref.solve_lsq_linear(params, BrakeAllocator(params).weight, 0.0, phis, lo, hi,
                                  force, moment)
    assert res.objective <= ref.objective(params, BrakeAllocator(params).weight, 0.0, phis,
                                          theirs, force, moment) + 1e-20


def test_n_caster_near_singular_flag():
    params = _robot(caster_pivots_m=[[0, 0.2], [0, -0.2], [-0.4, 0]])
    res = BrakeAllocator(params).allocate([math.pi / 2] * 3, [0, 0, 0], 1.0, 0.0)
    assert res.flags & NEAR_SINGULAR and res.singular_ratio < 1e-9


def test_closed_form_exact_just_off_the_singular_curve():
    """σ_min/σ_max ≈ 1e-10: Cramer's rule alone left a 1.6e-5 N residual on a feasible F_d."""
    params = paper_robot()
    phis = [0.3, 0.8371862485802973]
    force, moment = 16.42850809652434, -5.826668159845342      # = A·(1, −0.2)
    res = BrakeAllocator(params).allocate(phis, [0, 0], force, moment)
    assert res.flags & FEASIBLE
    residual = math.hypot(res.residual_force_n, res.residual_moment_nm)
    assert residual < 1e-9 * math.hypot(force, moment)


def test_huge_finite_wrench_is_not_invalid():
    for params in (paper_robot(), _robot(caster_pivots_m=[[0, 0.2], [0, -0.2], [-0.4, 0]])):
        n = params.caster_count
        res = BrakeAllocator(params).allocate([0.0] * n, [1] * n, 1e308, 0.0)
        assert not res.flags & INVALID_INPUT
        assert all(math.isfinite(v) for v in res.brake_torque_nm)
        # pushing forward as hard as possible: the brakes can only take the residual
        assert res.brake_torque_nm == pytest.approx([-params.brake_residual_torque_nm] * n)
