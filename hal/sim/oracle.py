"""The physical-limit oracle: what *any* brake-only controller could achieve in a run.

A sweep's figure means little without the bar physics sets: a run no brake sequence could
win is no failure of the controller, and a run some sequence wins is. The oracle judges a
run from the simulator's truth alone — the drawn parameters, the geometry and the physics
state when it matters — never from the controller (its kinematics, allocation, estimates).
It answers with a :class:`Verdict`: ``feasible`` and, when not, a short reason that says
which bound or search decided it (docs/simulation.md, "The physical-limit oracle").

Slope family (the person lets go on a slope; success: stopped within 0.3 m, then < 1 cm of
creep in 10 s). From the physics at the instant the hands leave (:attr:`SimWorld.let_go_physics`):

1. **The stop bound** (:func:`least_stop_distance_m`), a strict lower bound on the stopping
   distance of every brake sequence: the robot along its heading only, every brake
   commanded the amplifiers' top current at once, its torque rising from where it is by
   its first-order lag (the coil's own lag left out), each at most its τ_max and the
   tyre's μ·N·r, every caster's force along the travel (|cos φ| = 1), the rolling drag and
   the slope's onward pull at the most uphill heading the robot can have turned to, on the
   physics' own step. Each simplification makes the stop shorter, so a bound above 0.3 m
   proves the run out of reach (and each sweep checks that no run stopped shorter).
2. **The hold bound**: at rest, all brakes at their most, with the casters in line, hold at
   most Σ min(τ_i, μ·N·r)/r along the robot's x; a slope pulling harder along x at every
   heading the robot can turn to (across the fall line the rigid wheel takes it) rolls any
   robot away.
3. **The search** (:func:`slope_verdict`): brake sequences run open-loop on the simulator's
   own physics from the let-go state — all brakes at the top current, then, if that fails,
   differential ones (the stronger brake eased to the weaker's torque, or each brake at
   90 % and 80 % with the other full), because unequal brakes turn a robot stopping uphill
   and its casters, leading once it starts back, swing round (the roll-back); then all
   brakes at the top current after a delay (:data:`SEARCH_DELAYS_S`, no current before),
   because the casters' swivel in those milliseconds changes how a slow robot settles (a
   controller that waited 10 ms once held a run every immediate sequence crept in). The
   run is feasible when one of them stops within the limit and creeps less than the limit. When
   the bounds pass but no searched sequence succeeds, the run is called infeasible *by
   search*, and its reason says so: a weaker claim than a bound's, and tested as such.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .physics import RobotPhysics

#: the slope family's criteria (firmware_py.sweep.CRITERIA states the same)
SLOPE_STOP_LIMIT_M = 0.3
SLOPE_CREEP_LIMIT_M = 0.01
SLOPE_HOLD_S = 10.0
STOPPED_SPEED_M_S = 0.005       # as the metrics: stopped below this speed
#: how long a searched sequence may take to stop before it counts as not stopping
SEARCH_STOP_LIMIT_S = 15.0
#: how long a stopped robot must stand in the brakes' rest band before the rest of the
#: hold is stepped COARSE_HOLD_STEPS times coarser (run_open_loop)
HOLD_SETTLE_S = 1.0
COARSE_HOLD_STEPS = 10
#: the delays before the full brake that the search tries too (slope_verdict)
SEARCH_DELAYS_S = (0.005, 0.01, 0.02, 0.05)


@dataclass(frozen=True)
class Verdict:
    """Whether any brake-only controller could meet the run's criterion, and why not."""

    feasible: bool
    reason: str | None = None              # short, when infeasible
    figures: dict[str, Any] = field(default_factory=dict)


def _full_torque_nm(ph: RobotPhysics, i: int, current_a: float) -> float:
    """Brake i's static torque at ``current_a``: residual + gain·I, at most its τ_max."""
    b = ph.brakes[i]
    return min(b.residual_torque_nm + b.gain_nm_per_a * max(current_a, 0.0), b.max_torque_nm)


def _heading_reach_rad(ph: RobotPhysics, max_current_a: float, t_s: float) -> float:
    """How far the heading can have turned ``t_s`` after the let-go, at most: the turn
    rate then, plus all brakes' moment about the rigid wheel (each at its top torque, at
    the larger of its pivot's lever arms) spun up against the yaw inertia alone
    (``|ω₀|·t + ½·(Σ Sᵢ·ℓᵢ/r)/J·t²``; drag, which slows the turn, left out)."""
    lever = max(math.hypot(x, y) for x, y in zip(ph.rel_x, ph.rel_y, strict=True))
    moment = sum(_full_torque_nm(ph, i, max_current_a) for i in range(ph.n)) / ph.r * lever
    return abs(ph.turn_rate_rad_s) * t_s + 0.5 * moment / ph.inertia * t_s * t_s


def _most_along(angle_rad: float, reach_rad: float) -> float:
    """max cos(angle + Δ) over |Δ| ≤ reach."""
    if reach_rad >= math.pi:
        return 1.0
    a = math.atan2(math.sin(angle_rad), math.cos(angle_rad))
    if abs(a) <= reach_rad:
        return 1.0
    return max(math.cos(a - reach_rad), math.cos(a + reach_rad))


def least_stop_distance_m(ph: RobotPhysics, max_current_a: float, dt: float,
                          stopped_speed_m_s: float = STOPPED_SPEED_M_S,
                          limit_s: float = SEARCH_STOP_LIMIT_S) -> float:
    """A strict lower bound on how far the robot in state ``ph`` travels before its speed
    falls below ``stopped_speed_m_s``, whatever its brakes do (the module docstring, 1);
    ``inf`` when even that does not stop it within ``limit_s``.

    It steps the physics' own scheme on its grid ``dt`` (the torque's exact lag over the
    step, the force at the step's end, the drag implicit, the distance at the new speed),
    each part at least what the physics has: the brakes' targets at once (no coil lag),
    every caster's force along the travel, the tyre's cap on the risen torque, and the
    slope's onward pull the least over every heading the robot can have turned to by then
    — so, step by step, its speed is never above the physics'."""
    speed = abs(ph.speed_m_s)
    if speed < stopped_speed_m_s:
        return 0.0
    travel = 0.0 if ph.speed_m_s > 0.0 else math.pi
    # the slope's pull and the angle from the travel to the fall line
    pull = ph.downhill_force_n
    angle = ph.downhill_rad - ph.heading_rad - travel
    grip = ph.grip_torque_nm
    targets = [_full_torque_nm(ph, i, max_current_a) for i in range(ph.n)]
    torque = list(ph.torque_magnitude_nm)
    keep = [1.0 - math.exp(-dt / b.torque_lag_s) if b.torque_lag_s > 0 else 1.0
            for b in ph.brakes]
    t = distance = 0.0
    denominator = ph.mass + dt * ph.damping
    while speed >= stopped_speed_m_s:
        t += dt
        if t > limit_s:
            return math.inf
        force = 0.0
        for i in range(ph.n):
            torque[i] += (targets[i] - torque[i]) * keep[i]
            force += min(torque[i], grip) / ph.r
        # (the least onward pull: the most uphill heading within reach)
        along = -pull * _most_along(angle + math.pi, _heading_reach_rad(ph, max_current_a, t)) \
            if pull else 0.0
        speed += dt * (along - ph.damping * speed - force) / denominator
        if speed <= 0.0:
            break
        distance += speed * dt
    return distance


def hold_capacity_n(ph: RobotPhysics, max_current_a: float) -> float:
    """The most all brakes at their top torque hold along the robot's x at rest with the
    casters in line (the tyres' grip permitting)."""
    grip = ph.grip_torque_nm
    return sum(min(_full_torque_nm(ph, i, max_current_a), grip) for i in range(ph.n)) / ph.r


@dataclass(frozen=True)
class Outcome:
    """What one open-loop brake sequence did from the let-go state."""

    stopped: bool
    stop_distance_m: float | None
    creep_m: float | None


def run_open_loop(ph: RobotPhysics, currents_a: Sequence[float], dt: float,
                  hold_s: float = SLOPE_HOLD_S,
                  stopped_speed_m_s: float = STOPPED_SPEED_M_S,
                  limit_s: float = SEARCH_STOP_LIMIT_S, delay_s: float = 0.0) -> Outcome:
    """Constant coil currents from the state ``ph`` (a copy is stepped; the person's hands
    off), after ``delay_s`` of no current: the distance travelled until the speed first
    fell below ``stopped_speed_m_s`` and how far the robot moved in the ``hold_s`` after
    that — the slope family's two measures, on the simulator's own physics."""
    sim = copy.deepcopy(ph)
    command = tuple(currents_a)
    idle = (0.0,) * len(command)
    delay_steps = int(round(delay_s / dt))
    hx = hy = 0.0
    distance = 0.0
    steps = int(round(limit_s / dt))
    stop_at = None
    for k in range(steps):
        if abs(sim.speed_m_s) < stopped_speed_m_s:
            stop_at = (sim.x_m, sim.y_m)
            break
        sim.step(dt, idle if k < delay_steps else command, 0.0, 0.0, 0.0, hx, hy)
        distance += abs(sim.speed_m_s) * dt
    if stop_at is None:
        return Outcome(False, None, None)
    # the hold: at the run's step while anything can happen (a roll-back starts at once);
    # once the robot has stood HOLD_SETTLE_S inside the brakes' rest band, the rest at a
    # coarser step. Inside the band every wheel creeps at most ω_ε·r, so over the 10 s the
    # casters' swivel can grow by at most exp(ω_ε·r·t/s) (≈ 1.04 here): no roll-back can
    # start, and the slow creep left is a stiff damper's equilibrium, which the linearly
    # implicit step resolves at any step (tested against the fine step)
    band = min(b.rest_band_rad_s for b in sim.brakes) * sim.r
    t = 0.0
    coarse = False
    while t < hold_s - 1e-12:
        step = dt
        if not coarse and t >= HOLD_SETTLE_S and abs(sim.speed_m_s) < band \
                and abs(sim.turn_rate_rad_s) * max(abs(v) for v in sim.rel_x) < band:
            coarse = True
        if coarse:
            step = min(COARSE_HOLD_STEPS * dt, hold_s - t)
        sim.step(step, command, 0.0, 0.0, 0.0, hx, hy)
        t += step
    creep = math.hypot(sim.x_m - stop_at[0], sim.y_m - stop_at[1])
    return Outcome(True, distance, creep)


def searched_sequences(ph: RobotPhysics, max_current_a: float) -> list[tuple[float, ...]]:
    """The open-loop sequences the search tries, the full brake first (the module
    docstring, 3)."""
    n = ph.n
    full = (max_current_a,) * n
    out = [full]
    torques = [_full_torque_nm(ph, i, max_current_a) for i in range(n)]
    weakest = min(torques)
    equal = []
    for i in range(n):
        b = ph.brakes[i]
        need = (weakest - b.residual_torque_nm) / b.gain_nm_per_a if b.gain_nm_per_a > 0 \
            else max_current_a
        equal.append(min(max(need, 0.0), max_current_a))
    if tuple(equal) != full:
        out.append(tuple(equal))
    for share in (0.9, 0.8):
        for i in range(n):
            seq = list(full)
            seq[i] = share * max_current_a
            out.append(tuple(seq))
    return out


def search_plan(ph: RobotPhysics, max_current_a: float
                ) -> list[tuple[tuple[float, ...], float]]:
    """Every (currents, delay before them) the search tries, in its order: the constant
    sequences from the let-go step, then the full brake after each delay."""
    full = (max_current_a,) * ph.n
    return ([(currents, 0.0) for currents in searched_sequences(ph, max_current_a)]
            + [(full, delay) for delay in SEARCH_DELAYS_S])


def slope_verdict(ph: RobotPhysics, max_current_a: float, dt: float,
                  stop_limit_m: float = SLOPE_STOP_LIMIT_M,
                  creep_limit_m: float = SLOPE_CREEP_LIMIT_M,
                  hold_s: float = SLOPE_HOLD_S) -> Verdict:
    """Could any brake-only controller stop the robot let go in state ``ph`` within
    ``stop_limit_m`` and then hold it to less than ``creep_limit_m`` over ``hold_s``?
    (The module docstring.) A bound decides only what it proves; a sequence tried that
    succeeds makes the run feasible whatever else was said."""
    speed = abs(ph.speed_m_s)
    bound = least_stop_distance_m(ph, max_current_a, dt)
    hold = hold_capacity_n(ph, max_current_a)
    # the least pull along x over every heading the robot can reach by the end of the hold
    # (turned across the fall line, the rigid wheel takes the slope, not the brakes)
    reach = _heading_reach_rad(ph, max_current_a, SEARCH_STOP_LIMIT_S + hold_s)
    offset = abs(math.atan2(math.sin(ph.downhill_rad - ph.heading_rad),
                            math.cos(ph.downhill_rad - ph.heading_rad)))
    offset = min(offset, math.pi - offset)            # from the fall line, either way
    least = max(0.0, math.cos(min(offset + reach, 0.5 * math.pi)))
    along = abs(ph.downhill_force_n) * least
    figures: dict[str, float | None] = {
        "let_go_speed_m_s": round(speed, 5),
        "let_go_turn_rate_rad_s": round(ph.turn_rate_rad_s, 5),
        "let_go_heading_rad": round(ph.heading_rad, 5),
        "stop_bound_m": None if not math.isfinite(bound) else round(bound, 5),
        "hold_capacity_n": round(hold, 3), "slope_pull_n": round(abs(ph.gravity_force_n()), 3),
    }
    if bound > stop_limit_m:
        what = ("never stops" if not math.isfinite(bound) else f"needs ≥ {bound:.3f} m")
        return Verdict(False, f"stop bound: from {speed:.2f} m/s it {what} "
                              f"(limit {stop_limit_m:g} m)", figures)
    if along >= hold:
        return Verdict(False, f"hold bound: the slope pulls ≥ {along:.1f} N at any heading "
                              f"it can reach, the brakes hold {hold:.1f} N", figures)
    best: Outcome | None = None
    sequences = search_plan(ph, max_current_a)
    for k, (currents, delay) in enumerate(sequences):
        outcome = run_open_loop(ph, currents, dt, hold_s, delay_s=delay)
        if k == 0:
            figures["full_brake_stop_m"] = (None if outcome.stop_distance_m is None
                                            else round(outcome.stop_distance_m, 5))
            figures["full_brake_creep_m"] = (None if outcome.creep_m is None
                                             else round(outcome.creep_m, 6))
        if (outcome.stopped and outcome.stop_distance_m is not None
                and outcome.creep_m is not None and outcome.stop_distance_m <= stop_limit_m
                and outcome.creep_m < creep_limit_m):
            figures["sequences_tried"] = k + 1
            return Verdict(True, None, figures)
        if best is None or _worse(best, outcome, stop_limit_m):
            best = outcome
    figures["sequences_tried"] = len(sequences)
    assert best is not None
    if not best.stopped or best.stop_distance_m is None:
        return Verdict(False, "search: no brake sequence tried stops it", figures)
    if best.stop_distance_m > stop_limit_m:
        return Verdict(False, f"search: the shortest stop tried is {best.stop_distance_m:.3f} m",
                       figures)
    return Verdict(False, f"search: every sequence tried creeps ≥ {best.creep_m:.3f} m after "
                          "the stop", figures)


def _worse(a: Outcome, b: Outcome, stop_limit_m: float) -> bool:
    """``a`` is further from success than ``b`` (not stopped, then over the stop limit,
    then the creep)."""
    def key(o: Outcome) -> tuple[int, float, float]:
        if not o.stopped or o.stop_distance_m is None:
            return (2, 0.0, 0.0)
        over = o.stop_distance_m > stop_limit_m
        return (1 if over else 0, o.stop_distance_m if over else 0.0, o.creep_m or 0.0)
    return key(a) > key(b)


# ---------------------------------------------------------------------------- path family

#: the path family's criterion on the largest error (firmware_py.sweep.CRITERIA states it)
PATH_MAX_ERROR_M = 0.08
#: the bound's grid (tests/test_oracle.py checks it against cases known in closed form):
#: w's lateral offset and heading relative to where P on the path puts them (half-span,
#: step), the x step and the curvatures tried. Coarse, for a sweep's cost (0.3 s a run):
#: halving every step moves the family's tightest path's bound from 4.8 to 4.3 cm, and
#: again to 3.9 cm (the converged value is lower: the grid overstates, see the margin)
PATH_GRID_OFFSET_M = (0.5, 0.01)
PATH_GRID_HEADING_RAD = (1.2, 0.02)
PATH_STEP_M = 0.04
PATH_CURVATURES = 9
#: a path whose tightest turn at P needs less than this share of the brakes' tightest is
#: feasible without the search (it can be followed exactly, with room for the transients)
PATH_SCREEN_SHARE = 0.8
#: what the bound must exceed the limit by, per metre of path searched, before it proves a
#: run out of reach: the bilinear look-up of a maximum overstates it, more the further the
#: programme runs (going straight past a 0.2 m trough: +0.4 cm after 2 m, +5 cm after 4 m,
#: +14 cm after 6 m of a 4 m path; +12 cm after 8 m of an 8 m one; tests/test_oracle.py)
PATH_GRID_MARGIN_M_PER_M = 0.03


def tightest_turn_per_m(caster_pivots_m: Sequence[Sequence[float]],
                        rigid_wheel_m: Sequence[float]) -> tuple[float, float]:
    """The tightest turns the brakes alone can hold, as the rigid wheel's path curvature
    (1/m): ``(left, right)``, both ≥ 0 (docs/simulation.md, "The path family").

    The rigid wheel ``w`` rolls along the heading at ``u`` with the robot turning at α̇, so a
    caster's pivot, at ``d = c − w`` from it, moves at ``(u − α̇·d_y, α̇·d_x)``; a trailing
    caster's wheel rolls that way, and its brake pushes against it. That force's moment about
    ``w`` is ``−F·(α̇·|d|² − u·d_y)/|v|``: it turns the robot further left (α̇ > 0) only while
    ``α̇/u < d_y/|d|²``. Beyond the largest such ratio every brake's moment opposes the turn,
    so no brake sequence holds a tighter one: ``κ_left = max d_y/|d|²`` over the casters
    left of ``w``, and ``κ_right`` likewise (0.69 1/m, a 1.45 m radius, on the paper robot)."""
    left = right = 0.0
    wx, wy = rigid_wheel_m[0], rigid_wheel_m[1]
    for cx, cy in caster_pivots_m:
        dx, dy = cx - wx, cy - wy
        ratio = dy / (dx * dx + dy * dy)
        if ratio > left:
            left = ratio
        if -ratio > right:
            right = -ratio
    return (left, right)


def _path_shape(x: np.ndarray, period_m: float, amplitude_m: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """The cosine path's ``y`` and slope ``y′`` at ``x`` (eq. 19)."""
    k = 2.0 * math.pi / period_m
    return (amplitude_m * np.cos(k * x) - amplitude_m, -amplitude_m * k * np.sin(k * x))


def least_path_error_m(period_m: float, amplitude_m: float, representative_distance_m: float,
                       curvature_left: float, curvature_right: float,
                       distance_m: float) -> float:
    """The least largest error of P over the path's first ``distance_m`` that any robot whose
    rigid wheel turns no tighter than ``(curvature_left, curvature_right)`` can have: a
    minimax dynamic programme over the rigid wheel's path (state: its lateral position and
    heading at each x, on a grid relative to where following the path exactly puts them;
    control: the curvature, anywhere in the bounds at once, with no inertia, lag or person).
    It starts as the runs do, P on the path's crest at x = 0, heading along it.

    The relaxations are in the robot's favour (the curvature changes instantly, the speed
    plays no part) but one: the curvature bound is the brakes' *steady* tightest turn, and a
    robot braked hard turns tighter for a moment (one full brake from straight at 1 m/s:
    α̇/u up to 0.85–0.88 1/m while it slows, 25 % above the steady 0.69), so its verdicts are
    not proofs (the sweep counts them unproven, :data:`firmware_py.sweep.UNPROVEN`); and
    the bilinear look-up of a maximum overstates it, by up to a few centimetres a metre
    (:data:`PATH_GRID_MARGIN_M_PER_M` covers it; tests/test_oracle.py measures it). A state off
    the grid (w more than ``PATH_GRID_OFFSET_M`` or ``PATH_GRID_HEADING_RAD`` from where the
    path puts it) counts only its own error, in the robot's favour."""
    R = representative_distance_m
    span_y, dy = PATH_GRID_OFFSET_M
    span_a, da = PATH_GRID_HEADING_RAD
    offsets = np.arange(-span_y, span_y + 0.5 * dy, dy)
    headings = np.arange(-span_a, span_a + 0.5 * da, da)
    ny, na = offsets.size, headings.size
    stations = np.arange(-R, distance_m - R + 0.5 * PATH_STEP_M, PATH_STEP_M)

    def reference(xw: float) -> tuple[float, float]:
        # where w is and how it heads when P is on the path, from w's x (fixed point: P's x
        # is w's plus R·cos α, α the path's angle at P)
        xp = xw + R
        for _ in range(4):
            _, s = _path_shape(np.array([xp]), period_m, amplitude_m)
            ang = math.atan(float(s[0]))
            xp = xw + R * math.cos(ang)
        yp, s = _path_shape(np.array([xp]), period_m, amplitude_m)
        ang = math.atan(float(s[0]))
        return (float(yp[0]) - R * math.sin(ang), ang)

    refs = [reference(float(x)) for x in stations]
    Y, A = np.meshgrid(offsets, headings, indexing="ij")

    def error_at(j: int, yw: np.ndarray, al: np.ndarray) -> np.ndarray:
        # P's distance from the path, normal to it to first order
        px = stations[j] + R * np.cos(al)
        py = yw + R * np.sin(al)
        fy, slope = _path_shape(px, period_m, amplitude_m)
        error: np.ndarray = np.abs(py - fy) / np.sqrt(1.0 + slope * slope)
        return error

    kappas = np.linspace(-curvature_right, curvature_left, PATH_CURVATURES)
    value = error_at(len(stations) - 1, refs[-1][0] + Y, refs[-1][1] + A)
    h = PATH_STEP_M
    for j in range(len(stations) - 2, -1, -1):
        yw = refs[j][0] + Y
        al = refs[j][1] + A
        best = np.full((ny, na), np.inf)
        ny_ref, na_ref = refs[j + 1]
        for kappa in kappas:
            # the rigid wheel's arc over h of x: dα/dx = κ/cos α, dy/dx = tan α (midpoint)
            al2 = al + kappa * h / np.cos(al)
            yw2 = yw + h * np.tan(0.5 * (al + al2))
            # bilinear look-up in the next station's value
            gi = (yw2 - ny_ref + span_y) / dy
            gk = (al2 - na_ref + span_a) / da
            i0 = np.floor(gi).astype(int)
            k0 = np.floor(gk).astype(int)
            inside = (i0 >= 0) & (i0 < ny - 1) & (k0 >= 0) & (k0 < na - 1)
            i0 = np.clip(i0, 0, ny - 2)
            k0 = np.clip(k0, 0, na - 2)
            ti = np.clip(gi - i0, 0.0, 1.0)
            tk = np.clip(gk - k0, 0.0, 1.0)
            v = ((1.0 - ti) * ((1.0 - tk) * value[i0, k0] + tk * value[i0, k0 + 1])
                 + ti * ((1.0 - tk) * value[i0 + 1, k0] + tk * value[i0 + 1, k0 + 1]))
            if not inside.all():
                # off the grid: only that state's own error counts (the rest of the path
                # taken as perfect: in the robot's favour, so still a lower bound)
                v = np.where(inside, v, error_at(j + 1, yw2, al2))
            np.minimum(best, v, out=best)
        value = np.maximum(error_at(j, yw, al), best)
    # the start: w at (−R, 0) heading along x, on the grid's node of the first station
    y0, a0 = refs[0]
    gi, gk = (0.0 - y0 + span_y) / dy, (0.0 - a0 + span_a) / da
    i0, k0 = int(math.floor(gi)), int(math.floor(gk))
    ti, tk = gi - i0, gk - k0
    return float((1.0 - ti) * ((1.0 - tk) * value[i0, k0] + tk * value[i0, k0 + 1])
                 + ti * ((1.0 - tk) * value[i0 + 1, k0] + tk * value[i0 + 1, k0 + 1]))


def path_tightest_radius_m(period_m: float, amplitude_m: float) -> float:
    """The cosine path's least radius of curvature, ``a²/(4π²b)`` at its crests (m)."""
    return math.inf if amplitude_m <= 0.0 else period_m * period_m / (
        4.0 * math.pi * math.pi * amplitude_m)


def path_verdict(caster_pivots_m: Sequence[Sequence[float]], rigid_wheel_m: Sequence[float],
                 representative_distance_m: float, period_m: float, amplitude_m: float,
                 walk_m: float, max_error_m: float = PATH_MAX_ERROR_M) -> Verdict:
    """Can any brake-only controller keep P within ``max_error_m`` of the path while the
    robot goes the ``walk_m`` the person walks (at most one period: the path repeats)?

    **Turning authority** (:func:`tightest_turn_per_m`): the brakes alone hold no turn of
    the rigid wheel tighter than ``κ_max``, so P on a circle of radius ρ needs
    ``1/√(ρ² − R²) ≤ κ_max``. A path whose crests are tighter than that (less
    ``PATH_SCREEN_SHARE`` of room) is searched by :func:`least_path_error_m`, and is
    infeasible when even that bound's error exceeds ``max_error_m`` by more than the grid's
    margin. P swings ahead of w as the heading turns, so it can cut a crest far tighter
    than w's turn: on the paper robot the family's tightest path (3 m × 0.3 m, crests of
    0.76 m where the brakes hold 1.48 m at P) has a least error of about 4–5 cm, and the
    bound rules out no run of the family (docs/simulation.md). Not counted, in the
    robot's favour for the path but not a proof against every person: a person who turns
    the robot with their own moment can take it tighter than the brakes (the simulated
    person's hand offset and wander do so in one direction or the other at random), and a
    controller that holds the robot still meets the error criterion by never following the
    path, which the oracle does not count as following it."""
    kl, kr = tightest_turn_per_m(caster_pivots_m, rigid_wheel_m)
    R = representative_distance_m
    rho = path_tightest_radius_m(period_m, amplitude_m)
    need = 0.0 if rho == math.inf else 1.0 / math.sqrt(max(rho * rho - R * R, 1e-12))
    authority = min(kl, kr)
    figures: dict[str, float | None] = {
        "tightest_turn_per_m": round(authority, 6),
        "path_tightest_radius_m": None if rho == math.inf else round(rho, 6),
        "needed_turn_per_m": round(need, 6), "least_error_m": None}
    distance = min(max(walk_m, 0.0), period_m)
    if need <= PATH_SCREEN_SHARE * authority or distance <= 0.0:
        return Verdict(True, None, figures)
    least = least_path_error_m(period_m, amplitude_m, R, kl, kr, distance)
    figures["least_error_m"] = round(least, 6)
    margin = PATH_GRID_MARGIN_M_PER_M * distance
    figures["grid_margin_m"] = round(margin, 6)
    if least > max_error_m + margin:
        return Verdict(False, f"turning authority: the path's {rho:.2f} m crests need the "
                              f"rigid wheel to turn at {need:.2f} 1/m, the brakes hold "
                              f"{authority:.2f} 1/m; the least error is {least:.3f} m "
                              f"(limit {max_error_m:g} m + the grid's {margin:.3f} m)",
                       figures)
    return Verdict(True, None, figures)


# --------------------------------------------------------------------------- avoid family

#: how often the open-loop sequences look for a contact or the goal (the world checks the
#: contact at each time it is advanced to; at ≤ 1.2 m/s the robot moves ≤ 2.4 cm between)
AVOID_LOOK_S = 0.02
#: the search's constant brake currents besides all full, as shares of the top current
#: (one per caster; :func:`avoid_search_shares`)
AVOID_RELEASE_SHARES = (0.0, 0.5)


@dataclass(frozen=True)
class WorldOutcome:
    """What one open-loop brake sequence did in the whole simulated world (the person in
    the loop, walking at the goal)."""

    collided: bool
    reached_goal: bool
    min_clearance_m: float
    rolled_m: float                  # the rigid wheel's rolled distance
    ended_s: float


def run_world_open_loop(world: Any, currents_a: Sequence[float], duration_s: float
                        ) -> WorldOutcome:
    """Hold the amplifiers of a fresh :class:`~hal.sim.backend.SimWorld` at ``currents_a``
    until ``duration_s``, a contact or the goal (the person within its tolerance), the
    person acting as in the run."""
    world.amp_setpoint_a = list(currents_a)
    t = 0.0
    while t < duration_s - 1e-9 and not world.collided and not world.goal_reached:
        t = min(t + AVOID_LOOK_S, duration_s)
        world.advance_to(t)
    return WorldOutcome(bool(world.collided), bool(world.goal_reached),
                        float(world.min_clearance_m), float(world.distance_m), t)


def avoid_search_shares(casters: int) -> list[tuple[float, ...]]:
    """The constant-current sequences the avoid search tries after all brakes full: no
    brake at all (the person alone steers), then each caster's brake released (0) or
    halved with the others full (a turn one way)."""
    shares: list[tuple[float, ...]] = [(0.0,) * casters]
    for release in AVOID_RELEASE_SHARES:
        for i in range(casters):
            shares.append(tuple(release if j == i else 1.0 for j in range(casters)))
    return shares


def _sequence_name(shares: Sequence[float]) -> str:
    return "constant " + "/".join(f"{s:g}" for s in shares)


def avoid_verdict(make_world: Callable[[], Any], max_current_a: float, duration_s: float
                  ) -> Verdict:
    """Can a brake-only controller keep the robot off the obstacles? Exhibits and a search
    on copies of the run's world (``make_world``: the same seed, person, slope and
    obstacles, from the first step).

    All brakes at the top current from the first step, held for the run: if that meets no
    obstacle, no collision was forced on the robot (``collision_preventable`` = "hold").
    Otherwise the first of the constant sequences of :func:`avoid_search_shares` that
    meets none names itself. If none does, the collision is called unpreventable *by
    search* (a weaker claim than a bound's: ``collision_preventable`` = None) and the run
    infeasible, reason "search: …".

    **The goal has no verdict** (``goal_exhibited`` records a sequence that reached it,
    if one did): no goal is proved out of reach. Whether it is reachable in the run's time
    has no bound — the robot is not self-propelled, but a slope moves it (unbraked after the
    hands leave, it rolls on at any speed), so the distance the person walks does not bound
    the distance it goes — and the constant sequences, tried for it on 8 runs, reached no
    goal in any (at 2–3 times the oracle's cost): a goal needs steering, which is the
    controller's job, so every goal counts as reachable (the strict bar)."""
    world = make_world()
    casters = world.n
    figures: dict[str, Any] = {"collision_preventable": None, "goal_exhibited": None}
    hold = run_world_open_loop(world, [max_current_a] * casters, duration_s)
    figures["hold_min_clearance_m"] = round(hold.min_clearance_m, 6)
    figures["hold_rolled_m"] = round(hold.rolled_m, 6)
    tried = 1
    if not hold.collided:
        figures["collision_preventable"] = "hold"
        if hold.reached_goal:
            figures["goal_exhibited"] = "hold"
    else:
        for shares in avoid_search_shares(casters):
            out = run_world_open_loop(make_world(), [s * max_current_a for s in shares],
                                      duration_s)
            tried += 1
            if not out.collided:
                figures["collision_preventable"] = _sequence_name(shares)
                if out.reached_goal:
                    figures["goal_exhibited"] = _sequence_name(shares)
                break
    figures["sequences_tried"] = tried
    if figures["collision_preventable"] is None:
        return Verdict(False, f"search: all brakes held and {tried - 1} other constant "
                              "currents all meet an obstacle", figures)
    return Verdict(True, None, figures)
