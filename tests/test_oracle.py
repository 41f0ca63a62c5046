"""The physical-limit oracle (hal/sim/oracle.py): its equations, its verdicts on hand-built
cases, and its claims checked against the simulator's physics under brake sequences the
oracle itself did not try.

* the stop bound against the closed form it reduces to (no drag, no lag, level floor);
* the bound is below what every brake sequence does on the full physics (hypothesis,
  random states, random constant currents and the searched ones): it is a bound;
* 20 hand-built cases, each with its verdict and reason;
* every run called infeasible fails under the searched sequences and under random others;
  every run called feasible is met by the sequence the search names."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from control.parameters import paper_robot
from hal.sim import oracle
from hal.sim.physics import BrakeTruth, Floor, RobotPhysics

GAIN = (2.0 - 0.04) / 0.5          # the paper robot's nominal N·m per A
DT = 0.001                          # the sweeps' physics step


def state(speed=0.5, load=20.0, slope_deg=0.0, uphill=False, lag=0.1, scales=(1.0, 1.0),
          torque0=0.04, friction=0.7, phi=(0.0, 0.0), turn=0.0, damping=None,
          downhill_deg=None):
    """The robot as the person lets go: heading +x at ``speed``, the floor falling away
    behind it (``uphill``) or ahead (or towards ``downhill_deg``), each brake at
    ``torque0`` with its coil at the current that holds it there."""
    base = paper_robot()
    params = dataclasses.replace(base, mass_kg=base.mass_kg + load,
                                 inertia_kgm2=base.inertia_kgm2 + load * 0.3 ** 2,
                                 **({} if damping is None else {"damping_n_s_per_m": damping}))
    brakes = tuple(BrakeTruth(0.04, GAIN * s, 2.0, 0.005, lag, 0.0, 0.005) for s in scales)
    downhill = (math.radians(downhill_deg) if downhill_deg is not None
                else (math.pi if uphill else 0.0))
    floor = Floor(math.radians(slope_deg), downhill, friction, 0.02)
    ph = RobotPhysics(params, brakes, (0.0, 0.0, 0.0), list(phi), floor)
    ph.speed_m_s = speed
    ph.turn_rate_rad_s = turn
    ph.torque_magnitude_nm = [torque0] * len(scales)
    ph.coil_current_a = [min(max((torque0 - b.residual_torque_nm) / b.gain_nm_per_a, 0.0), 0.5)
                         for b in brakes]
    ph._update_wheel_rates()
    return ph


def test_the_stop_bound_is_the_closed_form_without_drag_and_lag():
    """m·v̇ = −F with F = Σ τ_max/r from the first instant: the distance to the stopped
    speed is m·(v₀² − v_s²)/(2F)."""
    ph = state(speed=0.8, load=40.0, lag=0.0, torque0=2.0, damping=0.0)
    force = 2 * 2.0 / ph.r
    expected = ph.mass * (0.8 ** 2 - oracle.STOPPED_SPEED_M_S ** 2) / (2 * force)
    assert oracle.least_stop_distance_m(ph, 0.5, DT) == pytest.approx(expected, rel=5e-3)


def test_the_lag_costs_what_a_first_order_lag_costs():
    """With a lag τ from zero torque and no drag, the bound exceeds the lag-free stop by
    about v₀·τ (a constant speed through the lag, less the braking during it): between
    the lag-free stop and that plus v₀·τ."""
    free = oracle.least_stop_distance_m(state(speed=0.6, lag=0.0, torque0=2.0, damping=0.0),
                                        0.5, DT)
    lagged = oracle.least_stop_distance_m(state(speed=0.6, lag=0.2, torque0=0.0, damping=0.0),
                                          0.5, DT)
    assert free < lagged < free + 0.6 * 0.2


def _outcomes(ph, sequences, hold_s=0.0):
    return [oracle.run_open_loop(ph, seq, DT, hold_s) for seq in sequences]


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(speed=st.floats(0.05, 1.2), load=st.floats(0.0, 40.0), slope=st.floats(0.0, 5.0),
       downhill=st.floats(-180.0, 180.0), lag=st.floats(0.0, 0.3), s1=st.floats(0.85, 1.15),
       s2=st.floats(0.85, 1.15), torque0=st.floats(0.04, 2.0), friction=st.floats(0.05, 0.9),
       phi1=st.floats(-0.3, 0.3), phi2=st.floats(-0.3, 0.3), turn=st.floats(-0.5, 0.5),
       seed=st.integers(0, 2 ** 16))
def test_the_stop_bound_is_below_every_brake_sequence(speed, load, slope, downhill, lag, s1,
                                                      s2, torque0, friction, phi1, phi2, turn,
                                                      seed):
    """Any floor direction, a turning robot, slick floors that cap the brakes, coils at the
    current of their torque: every sequence's stop is at least the bound (no slack)."""
    ph = state(speed=speed, load=load, slope_deg=slope, downhill_deg=downhill, lag=lag,
               scales=(s1, s2), torque0=torque0, friction=friction, phi=(phi1, phi2),
               turn=turn)
    bound = oracle.least_stop_distance_m(ph, 0.5, DT)
    rng = random.Random(seed)
    sequences = oracle.searched_sequences(ph, 0.5)[:2] + [
        (rng.uniform(0.0, 0.5), rng.uniform(0.0, 0.5)) for _ in range(2)]
    for seq, out in zip(sequences, _outcomes(ph, sequences), strict=True):
        if out.stopped:
            assert bound <= out.stop_distance_m + 1e-9, (seq, bound, out)


# (state kwargs, feasible, reason's start)
CASES = [
    # level floors: only the speed and the lag decide
    (dict(speed=0.3), True, None),
    (dict(speed=0.6, lag=0.05), True, None),
    (dict(speed=0.0), True, None),
    (dict(speed=0.01, lag=0.3), True, None),
    (dict(speed=1.0, lag=0.3, load=40.0), False, "stop bound"),
    (dict(speed=1.2, lag=0.1, load=40.0), False, "stop bound"),
    (dict(speed=0.8, lag=0.3, load=40.0, torque0=2.0), True, None),   # already braking
    # a slick floor: the tyres, not the brakes, set the force
    (dict(speed=0.6, friction=0.05), False, "stop bound"),
    (dict(speed=0.3, friction=0.3), True, None),
    # downhill
    (dict(speed=0.5, slope_deg=3.0, load=20.0), True, None),
    (dict(speed=0.9, slope_deg=5.0, load=40.0, lag=0.2), False, "stop bound"),
    (dict(speed=0.3, slope_deg=12.0, load=40.0), False, "stop bound"),          # never stops
    # (weak brakes on a long stop: the bound, which lets the robot turn as fast as all its
    # brakes' moment could spin it, proves nothing here; no sequence tried stops in time)
    (dict(speed=0.3, slope_deg=5.0, load=40.0, scales=(0.85, 0.85)), False, "search"),
    (dict(speed=0.05, slope_deg=5.0, load=40.0, scales=(0.6, 0.6), torque0=1.2),
     False, "search"),
    # uphill: gravity helps the stop, then pulls back
    (dict(speed=0.5, slope_deg=3.0, uphill=True), True, None),
    (dict(speed=0.8, slope_deg=5.0, uphill=True, load=40.0, lag=0.1), True, None),
    (dict(speed=0.2, slope_deg=12.0, uphill=True, load=40.0), False, "search"),   # rolls away
    (dict(speed=0.2, slope_deg=5.0, uphill=True, load=40.0, lag=0.3, scales=(0.85, 0.9)),
     False, "search"),                                  # stops before the brakes hold
    (dict(speed=0.2, slope_deg=5.0, uphill=True, load=40.0, lag=0.3, scales=(0.85, 0.9),
          torque0=1.7), True, None),                    # … unless they were on already
    (dict(speed=0.6, slope_deg=2.0, uphill=True, load=10.0, lag=0.2), True, None),
]


@pytest.mark.parametrize("kwargs, feasible, reason", CASES)
def test_hand_built_cases(kwargs, feasible, reason):
    ph = state(**kwargs)
    verdict = oracle.slope_verdict(ph, 0.5, DT)
    assert verdict.feasible is feasible, verdict
    if reason is None:
        assert verdict.reason is None
    else:
        assert verdict.reason.startswith(reason), verdict.reason


@pytest.mark.parametrize("kwargs, feasible, reason", [c for c in CASES if not c[1]])
def test_what_the_oracle_calls_infeasible_fails_under_every_sequence_tried_and_others(
        kwargs, feasible, reason):
    """Out of reach for the searched sequences (full, eased, 90 % and 80 % on either side,
    the full brake after each delay) and for random constant currents, after random
    delays, too."""
    ph = state(**kwargs)
    rng = random.Random(1)
    plan = oracle.search_plan(ph, 0.5) + [
        ((rng.uniform(0.3, 0.5), rng.uniform(0.3, 0.5)), rng.choice((0.0, 0.003, 0.03)))
        for _ in range(3)]
    for seq, delay in plan:
        out = oracle.run_open_loop(ph, seq, DT, oracle.SLOPE_HOLD_S, delay_s=delay)
        met = (out.stopped and out.stop_distance_m <= oracle.SLOPE_STOP_LIMIT_M
               and out.creep_m < oracle.SLOPE_CREEP_LIMIT_M)
        assert not met, (seq, delay, out)


@pytest.mark.parametrize("kwargs, feasible, reason", [c for c in CASES if c[1]])
def test_what_the_oracle_calls_feasible_a_brake_sequence_achieves(kwargs, feasible, reason):
    ph = state(**kwargs)
    verdict = oracle.slope_verdict(ph, 0.5, DT)
    seq, delay = oracle.search_plan(ph, 0.5)[int(verdict.figures.get("sequences_tried", 1)) - 1]
    out = oracle.run_open_loop(ph, seq, DT, oracle.SLOPE_HOLD_S, delay_s=delay)
    assert out.stopped and out.stop_distance_m <= oracle.SLOPE_STOP_LIMIT_M
    assert out.creep_m < oracle.SLOPE_CREEP_LIMIT_M


def test_the_oracle_starts_from_the_physics_as_the_hands_left():
    """The world keeps a copy of its physics at the step the person lets go; the run
    itself goes on (the copy is not the running physics)."""
    import tomllib

    from firmware_py.config import parse_scenario
    from firmware_py.simulation import run_scenario
    from firmware_py.sweep import generate, toml_text
    doc = generate("slope", 3)
    doc["scenario"]["duration_s"] = doc["sim"]["person"]["let_go_s"] + 0.5
    scenario = parse_scenario(tomllib.loads(toml_text(doc)), "test")
    result = run_scenario(scenario, lean=True)
    physics, current, step = result.let_go_state
    assert current == pytest.approx(0.5) and step == pytest.approx(0.001)
    t = result.telemetry[:, result.columns.index("t_s")]
    speed = result.telemetry[:, result.columns.index("true_speed_m_s")]
    k = int((t >= doc["sim"]["person"]["let_go_s"]).nonzero()[0][0])
    assert physics.speed_m_s == pytest.approx(speed[k], abs=0.02)
    assert "feasible" not in result.metrics        # (the sweep judges, not run_scenario)


def _judged_sweep(family, count, seed, folder):
    """A small sweep's summary and runs, every run with a verdict and a reason exactly when
    infeasible."""
    import json

    from firmware_py import sweep
    summary = sweep.run_sweep(family, count, folder, jobs=1, seed=seed, figures=False)
    runs = json.loads((folder / "runs.json").read_text())
    for r in runs:
        m = r["metrics"]
        assert isinstance(m["feasible"], bool)
        assert (m["infeasible_reason"] is None) is m["feasible"]
    return summary, runs


def test_a_slope_sweep_records_each_verdict_and_counts_the_feasible_runs(tmp_path):
    summary, runs = _judged_sweep("slope", 3, 4, tmp_path)
    for r in runs:
        m = r["metrics"]
        assert m["oracle"]["let_go_speed_m_s"] == pytest.approx(m["let_go_speed_m_s"], abs=0.02)
    feasible = [r for r in runs if r["metrics"]["feasible"]]
    assert summary["oracle_judged_runs"] == 3
    assert summary["feasible_runs"] == len(feasible)
    assert summary["feasible_succeeded"] == sum(r["success"] for r in feasible)
    assert summary["succeeded_though_infeasible"] == sum(
        r["success"] for r in runs if not r["metrics"]["feasible"])
    assert summary["runs_below_the_stop_bound"] == 0       # the bound held for the controller


def test_a_run_with_nothing_to_judge_says_so(tmp_path):
    from firmware_py import sweep
    assert sweep.oracle_metrics("avoid", None) == {"feasible": None, "infeasible_reason": None,
                                                   "oracle": None}
    assert sweep.feasibility_summary([{"success": True, "metrics": {"feasible": None}}]) \
        ["feasible_runs"] is None


@pytest.mark.parametrize("kwargs", [c[0] for c in CASES if c[1]] + [CASES[17][0]])
def test_the_coarse_hold_creeps_as_the_fine_one(kwargs, monkeypatch):
    """Once the robot has stood HOLD_SETTLE_S in the rest band, the hold's coarser step gives
    the creep of the run's own step (within 0.3 mm or 5 %)."""
    ph = state(**kwargs)
    coarse = oracle.run_open_loop(ph, (0.5, 0.5), DT, oracle.SLOPE_HOLD_S)
    monkeypatch.setattr(oracle, "COARSE_HOLD_STEPS", 1)
    fine = oracle.run_open_loop(ph, (0.5, 0.5), DT, oracle.SLOPE_HOLD_S)
    assert coarse.stop_distance_m == fine.stop_distance_m
    assert coarse.creep_m == pytest.approx(fine.creep_m, abs=3e-4, rel=0.05)


def test_a_delay_before_the_full_brake_is_that_long_with_no_current():
    """The delayed sequences: no current for the delay, then the full brake — the robot
    goes further than braking at once, by about the speed times the delay."""
    ph = state(speed=0.8)
    now = oracle.run_open_loop(ph, (0.5, 0.5), DT, 0.5)
    later = oracle.run_open_loop(ph, (0.5, 0.5), DT, 0.5, delay_s=0.05)
    assert now.stopped and later.stopped
    extra = later.stop_distance_m - now.stop_distance_m
    assert 0.5 * 0.8 * 0.05 < extra < 1.5 * 0.8 * 0.05
    assert oracle.search_plan(ph, 0.5)[-len(oracle.SEARCH_DELAYS_S):] == [
        ((0.5, 0.5), d) for d in oracle.SEARCH_DELAYS_S]


# ------------------------------------------------------------------------ the path family

PAPER = paper_robot()
PIVOTS, WHEEL, R = PAPER.caster_pivots_m, PAPER.rigid_wheel_m, PAPER.representative_distance_m


def test_the_brakes_tightest_turn_is_where_a_casters_force_passes_through_the_rigid_wheel():
    """κ = d_y/|d|² for the pivot d = c − w: (0.2)/(0.5² + 0.2²) = 0.690 1/m on the paper
    robot, both ways; and at that turn the caster's velocity is perpendicular to d."""
    left, right = oracle.tightest_turn_per_m(PIVOTS, WHEEL)
    assert left == pytest.approx(0.2 / 0.29) and right == pytest.approx(0.2 / 0.29)
    dx, dy = PIVOTS[0][0] - WHEEL[0], PIVOTS[0][1] - WHEEL[1]
    u, wz = 1.0, left
    vx, vy = u - wz * dy, wz * dx          # the pivot's velocity: along the wheel
    assert dx * vy - dy * vx == pytest.approx(0.0, abs=1e-12) or \
        (dx * vx + dy * vy) == pytest.approx(0.0, abs=1e-12)
    # its moment about w, −F·(α̇|d|² − u·d_y)/|v|, changes sign there
    for ratio, sign in ((0.9 * left, 1.0), (1.1 * left, -1.0)):
        assert sign * -(ratio * (dx * dx + dy * dy) - dy) > 0.0
    # an asymmetric layout: each side its own
    assert oracle.tightest_turn_per_m([(0.0, 0.3), (0.0, -0.1)], (0.5, 0.0)) == \
        pytest.approx((0.3 / 0.34, 0.1 / 0.26))


@pytest.mark.parametrize("brake", [0, 1])
def test_no_constant_brake_turns_the_simulated_robot_tighter(brake):
    """On the simulator's own physics, a person pushing straight along the robot and one
    brake at any constant current: the rigid wheel's steady curvature α̇/u stays below the
    oracle's tightest turn, and the full brake comes close to it (from below, ever more
    slowly: the brake's moment vanishes as the turn nears it)."""
    left, right = oracle.tightest_turn_per_m(PIVOTS, WHEEL)
    limit = left if brake == 0 else right
    tightest = 0.0
    for current in (0.1, 0.25, 0.5):
        ph = state(speed=0.5, load=10.0, lag=0.05, torque0=0.04)
        ph.damping_rot = 0.0                    # no yaw drag: the turn is the brakes' alone
        command = [0.0, 0.0]
        command[brake] = current
        curvature = []
        for k in range(8000):
            ph.step(DT, command, 60.0, 0.0, 0.0, -0.3, 0.0)
            if k > 6000:
                curvature.append(abs(ph.turn_rate_rad_s / ph.speed_m_s))
        assert max(curvature) <= limit * 1.001
        tightest = max(tightest, max(curvature))
    assert tightest > 0.85 * limit


def test_the_least_path_error_going_straight_is_the_paths_own_depth():
    """No turn at all: P goes straight along x from the crest, and the least largest error
    is the path's depth below the crest line, 2b, to the grid's margin (above it, never
    below: the grid overstates)."""
    b = 0.1
    for period, distance, depth in ((4.0, 1.0, b), (4.0, 2.0, 2 * b), (4.0, 4.0, 2 * b),
                                    (4.0, 6.0, 2 * b), (8.0, 8.0, 2 * b), (3.0, 3.0, 2 * b)):
        least = oracle.least_path_error_m(period, b, R, 0.0, 0.0, distance)
        # (the normal distance: at the crest-to-trough midpoint the path slopes)
        assert depth * 0.97 <= least <= depth + oracle.PATH_GRID_MARGIN_M_PER_M * distance


def test_with_no_limit_on_the_turn_the_least_path_error_is_within_the_margin():
    """A robot that may turn as tight as these paths need follows them: the bound is the
    grid's overstatement alone, and the margin covers it."""
    for period, amplitude in ((3.0, 0.3), (4.0, 0.25), (6.0, 0.1)):
        # (3 1/m, a 0.33 m turn: tighter than any of these paths needs of the rigid wheel)
        least = oracle.least_path_error_m(period, amplitude, R, 3.0, 3.0, period)
        assert 0.0 <= least < oracle.PATH_GRID_MARGIN_M_PER_M * period


def test_a_tighter_path_needs_no_less_error():
    """The bound grows as the path tightens (period down, amplitude up) and as the brakes'
    tightest turn loosens (a turn limit down)."""
    k = 0.2 / 0.29
    a = oracle.least_path_error_m(3.0, 0.2, R, k, k, 3.0)
    b = oracle.least_path_error_m(3.0, 0.3, R, k, k, 3.0)
    c = oracle.least_path_error_m(2.0, 0.3, R, k, k, 2.0)
    d = oracle.least_path_error_m(2.0, 0.3, R, 0.5 * k, 0.5 * k, 2.0)
    assert a <= b <= c <= d


#: (period, amplitude, walked, feasible, reason starts with): the paper robot's tightest
#: turn is 0.69 1/m (1.45 m at w, 1.48 m at P); the family's paths are 3–6 m × 0.1–0.3 m
PATH_CASES = [
    ((4.0, 0.25, 20.0), True, None),           # the paper's path
    ((4.0, 0.0, 20.0), True, None),            # straight (the slope family's)
    ((6.0, 0.1, 20.0), True, None),            # the family's gentlest
    ((3.0, 0.3, 20.0), True, None),            # the family's tightest: crests of 0.76 m
    ((3.0, 0.1, 20.0), True, None),
    ((5.0, 0.3, 20.0), True, None),
    ((3.5, 0.2, 20.0), True, None),
    ((4.0, 0.3, 20.0), True, None),
    ((3.39, 0.283, 20.0), True, None),
    ((6.0, 0.3, 20.0), True, None),
    ((2.0, 0.3, 20.0), True, None),            # least error 13 cm: within the grid's margin
    ((1.5, 0.3, 20.0), False, "turning authority"),
    ((2.0, 0.5, 20.0), False, "turning authority"),
    ((2.0, 0.8, 20.0), False, "turning authority"),
    ((2.5, 0.5, 20.0), False, "turning authority"),
    ((2.0, 0.3, 0.0), True, None),             # a person who never walks: nothing to follow
    ((1.0, 0.05, 20.0), True, None),           # tight, but so shallow that cutting it is close
    ((1.5, 0.15, 20.0), True, None),          # least error 8 cm: within the margin
    ((3.0, 0.8, 20.0), False, "turning authority"),
    ((1.2, 0.3, 20.0), False, "turning authority"),
]


@pytest.mark.parametrize("case,feasible,reason", PATH_CASES)
def test_path_hand_built_cases(case, feasible, reason):
    period, amplitude, walked = case
    verdict = oracle.path_verdict(PIVOTS, WHEEL, R, period, amplitude, walked)
    assert verdict.feasible is feasible, verdict
    if reason is None:
        assert verdict.reason is None
    else:
        assert verdict.reason.startswith(reason)
        assert verdict.figures["least_error_m"] > oracle.PATH_MAX_ERROR_M + \
            verdict.figures["grid_margin_m"]


def test_a_path_the_oracle_calls_out_of_reach_the_firmware_cannot_follow():
    """The firmware on the simulated robot, with the best laws and gains we have (the
    moment-first law at three bandwidths, the paper's PD), a steady person pushing straight
    with no hand offset or wander: on a path the oracle calls infeasible the error exceeds
    the limit every time."""
    from firmware_py.config import parse_scenario
    from firmware_py.simulation import run_scenario
    period, amplitude = 1.5, 0.3
    assert not oracle.path_verdict(PIVOTS, WHEEL, R, period, amplitude, 20.0).feasible
    for path in ({"form": "moment_first", "bandwidth_rad_s": 2.0},
                 {"form": "moment_first", "bandwidth_rad_s": 4.0},
                 {"form": "moment_first", "bandwidth_rad_s": 8.0}, {"form": "pd"}):
        doc = {"scenario": {"name": "tight", "duration_s": 8.0, "law": "path"},
               "controller": {"start_pose": [-0.8, 0.0, 0.0],
                              "path": {"period_m": period, "amplitude_m": amplitude, **path}},
               "sim": {"brakes": {"torque_lag_s": 0.03},
                       "person": {"walking_speed_m_s": 0.4}}}
        result = run_scenario(parse_scenario(doc, "<test>"), lean=True)
        assert result.metrics["lateral_max_m"] > oracle.PATH_MAX_ERROR_M, path


# --------------------------------------------------------------------------- avoid family

#: a row of obstacles across the way, 1.6 m ahead of P, from −3 to +3 m: no way round
WALL = tuple((1.6, y, 0.3) for y in (-3.0, -2.4, -1.8, -1.2, -0.6, 0.0, 0.6, 1.2, 1.8, 2.4,
                                     3.0))
AHEAD = ((1.6, 0.0, 0.3),)


def avoid_scenario(max_force=40.0, slope=0.0, downhill=0.0, obstacles=AHEAD, goal=(5.0, 0.0),
                   grip="push", speed=0.6, let_go=None, duration=10.0, load=20.0, seed=3):
    """A goal-directed person walking at ``goal`` past ``obstacles`` (x, y, radius)."""
    from firmware_py.config import parse_scenario
    person = {"behaviour": "goal", "goal_m": list(goal), "grip": grip,
              "walking_speed_m_s": speed, "max_force_n": max_force, "reaction_delay_s": 0.2}
    if let_go is not None:
        person["let_go_s"] = let_go
    doc = {"scenario": {"name": "case", "duration_s": duration, "law": "avoid"},
           "controller": {"start_pose": [-0.8, 0.0, 0.0],
                          "handle_m": [-0.3 if grip == "push" else 0.9, 0.0]},
           "world": {"obstacles": [list(o) for o in obstacles],
                     "footprint_m": [-0.1, 0.6, -0.3, 0.3]},
           "sim": {"seed": seed, "physics_step_s": 0.001, "load": {"mass_kg": load},
                   "floor": {"slope_deg": slope, "downhill_deg": downhill},
                   "person": person}}
    return parse_scenario(doc, "<avoid case>")


def avoid_world_factory(scenario):
    from hal.sim.backend import SimWorld, parse_options
    options = parse_options(scenario.params, scenario.backend_options)
    return (lambda: SimWorld(scenario.params, options)), options.max_current_a


#: (scenario, feasible, how the collision is prevented or the reason's start): the brakes
#: hold about 80 N along the robot's x on the paper robot
AVOID_CASES = [
    (dict(max_force=40.0), True, "hold"),                         # a push the brakes hold
    (dict(max_force=40.0, grip="pull"), True, "hold"),
    (dict(max_force=60.0), True, "hold"),
    (dict(max_force=60.0, grip="pull", obstacles=WALL), True, "hold"),
    (dict(max_force=40.0, slope=3.0, downhill=0.0, load=40.0), True, "hold"),
    (dict(max_force=40.0, slope=3.0, downhill=90.0, load=40.0), True, "hold"),
    (dict(max_force=0.0, slope=5.0, downhill=0.0, load=40.0), True, "hold"),  # no person
    (dict(max_force=150.0, let_go=1.0, obstacles=WALL), True, "hold"),  # lets go in time
    (dict(max_force=40.0, obstacles=()), True, "hold"),            # nothing in the way
    (dict(max_force=150.0, obstacles=()), True, "hold"),
    (dict(max_force=150.0, obstacles=((1.6, 1.0, 0.3),)), True, "hold"),  # passes it anyway
    (dict(max_force=150.0), True, "constant"),                     # out-pushed: turned aside
    (dict(max_force=150.0, grip="pull"), False, "search"),         # pulled along the way
    (dict(max_force=150.0, obstacles=WALL), False, "search"),      # out-pushed into a wall
    (dict(max_force=150.0, grip="pull", obstacles=WALL), False, "search"),
    (dict(max_force=200.0, obstacles=WALL, speed=1.0), False, "search"),
    (dict(max_force=120.0, obstacles=WALL, seed=7), False, "search"),
    (dict(max_force=60.0, slope=5.0, downhill=0.0, load=90.0, obstacles=WALL), False,
     "search"),                                                    # downhill, heavy
    (dict(max_force=150.0, let_go=4.0, obstacles=WALL), False, "search"),  # lets go too late
    (dict(max_force=150.0, obstacles=WALL, goal=(5.0, 2.0)), False, "search"),
]


def test_the_avoid_search_tries_no_brake_then_each_turn():
    assert oracle.avoid_search_shares(2) == [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0),
                                             (0.5, 1.0), (1.0, 0.5)]


@pytest.mark.parametrize("case,feasible,how", AVOID_CASES)
def test_avoid_hand_built_cases(case, feasible, how):
    """Each case's verdict; a feasible one's exhibit, run again, meets no obstacle; an
    infeasible one meets an obstacle under random constant currents besides the search's."""
    scenario = avoid_scenario(**case)
    make, top = avoid_world_factory(scenario)
    duration = scenario.duration_s
    verdict = oracle.avoid_verdict(make, top, duration)
    assert verdict.feasible is feasible, verdict
    if feasible:
        named = verdict.figures["collision_preventable"]
        assert verdict.reason is None and named.startswith(how)
        shares = ((1.0,) * 2 if named == "hold"
                  else tuple(float(v) for v in named.split()[1].split("/")))
        out = oracle.run_world_open_loop(make(), [s * top for s in shares], duration)
        assert not out.collided
        if named == "hold" and case.get("max_force", 0.0) <= 60.0 and case.get("load", 20) < 90:
            # held: the robot barely moved (the casters' swivel under the push)
            assert verdict.figures["hold_rolled_m"] < 0.05
    else:
        assert verdict.reason.startswith(how)
        assert verdict.figures["collision_preventable"] is None
        rng = random.Random(repr(case))
        for _ in range(3):
            shares = [rng.uniform(0.0, 1.0) for _ in range(2)]
            assert oracle.run_world_open_loop(make(), [s * top for s in shares],
                                              duration).collided, shares


def test_an_avoid_sweep_records_each_verdict_and_counts_the_preventable_collisions(tmp_path):
    summary, runs = _judged_sweep("avoid", 2, 5, tmp_path)
    for r in runs:
        assert r["metrics"]["oracle"]["sequences_tried"] >= 1
    collided = [r for r in runs if r["metrics"]["collided"]]
    assert summary["collisions_preventable"] == sum(
        1 for r in collided if r["metrics"]["oracle"]["collision_preventable"])
    assert summary["collisions_preventable"] + summary["collisions_unproven"] == len(collided)
    # no goal is proved out of reach: all count, and the rate is the runs' own
    assert summary["goal_reachable_runs"] == 2
    assert summary["goal_reached_of_reachable"] == sum(
        1 for r in runs if r["metrics"]["reached_goal"] and not r["metrics"]["collided"]) / 2
    assert summary["feasible_runs"] == sum(1 for r in runs if r["metrics"]["feasible"])
