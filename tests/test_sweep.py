"""Randomized scenarios (firmware_py/sweep.py): generation, the scenario files' exact
replay, the summary's statistics, and the person, robot and floor that vary (through the
simulator's physics on its own)."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib

import pytest

from control import paper_robot
from firmware_py import sweep
from firmware_py.config import parse_scenario
from firmware_py.simulation import run_scenario
from hal.sim.person import PersonModel
from hal.sim.physics import GRAVITY_M_S2, BrakeTruth, Floor, RobotPhysics


def _brake(**kw):
    base = dict(residual_torque_nm=0.04, gain_nm_per_a=3.92, max_torque_nm=2.0,
                current_lag_s=0.0, torque_lag_s=0.0, hysteresis_nm=0.0, rest_band_rad_s=0.005)
    base.update(kw)
    return BrakeTruth(**base)


@pytest.mark.parametrize("family", sweep.FAMILIES)
def test_a_seed_makes_one_scenario_and_seeds_differ(family):
    a, b, c = sweep.generate(family, 7), sweep.generate(family, 7), sweep.generate(family, 8)
    assert a == b
    assert a["sweep"]["parameters"] != c["sweep"]["parameters"]
    scenario = parse_scenario(tomllib.loads(sweep.toml_text(a)))
    assert scenario.sweep["family"] == family and scenario.sweep["seed"] == 7


@pytest.mark.parametrize("family", sweep.FAMILIES)
def test_drawn_values_lie_in_their_documented_ranges(family):
    for seed in range(1, 41):
        p = sweep.generate(family, seed)["sweep"]["parameters"]
        for name, value in p.items():
            r = sweep.RANGES.get(name)
            if r is None:
                continue
            for v in value if isinstance(value, list) else [value]:
                if isinstance(v, (int, float)):
                    assert (abs(v) if name == "ft_drift_n_per_s" else v) <= r.high + 1e-9, \
                        (name, v)
                    assert (abs(v) if name == "ft_drift_n_per_s" else v) >= r.low - 1e-9, \
                        (name, v)


def test_obstacles_leave_every_gap_passable():
    width = sweep.FOOTPRINT_M[3] - sweep.FOOTPRINT_M[2]
    for seed in range(1, 60):
        obstacles = sweep.generate("avoid", seed)["world"]["obstacles"]
        assert 2 <= len(obstacles) <= 6
        for i, (x1, y1, r1) in enumerate(obstacles):
            assert 0.15 <= r1 <= 0.35
            for x2, y2, r2 in obstacles[i + 1:]:
                assert math.hypot(x1 - x2, y1 - y2) - r1 - r2 >= width + 0.3 - 1e-9


def test_scenario_file_replays_the_run_exactly(tmp_path):
    run = sweep.keep_scenario(sweep.run_one("slope", 3, str(tmp_path)))
    path = tmp_path / "run-3.toml"
    scenario = parse_scenario(tomllib.loads(path.read_text()), str(path))
    replay = run_scenario(scenario)                   # every column, as a user's replay
    again = replay.metrics
    # the oracle's verdict replays too (the sweep adds it to the run's metrics)
    again.update(sweep.oracle_metrics("slope", replay.let_go_state))
    # the sweep recorded only the metrics' columns: every metric the same but the timing
    for key in set(again) | set(run["metrics"]):
        if key not in ("wall_s", "realtime_factor"):
            assert again[key] == run["metrics"][key], key
    # (what the run drew; ideal_stop_m is derived from the run, after it)
    drawn = {k: v for k, v in run["parameters"].items() if k != "ideal_stop_m"}
    assert again["sweep"]["parameters"] == drawn
    assert run["parameters"]["ideal_stop_m"] == round(sweep.ideal_stop_m(
        run["metrics"]["let_go_speed_m_s"], drawn["brake_lag_s"],
        sweep.ROBOT_MASS_KG + drawn["load_kg"], drawn["slope_deg"], drawn["downhill_deg"],
        drawn["brake_gain_scale"]), 6)


def test_wilson_interval_matches_known_values():
    lo, hi = sweep.wilson_interval(495, 500)
    assert lo == pytest.approx(0.97683, abs=1e-4) and hi == pytest.approx(0.99572, abs=1e-4)
    assert sweep.wilson_interval(0, 10)[0] == 0.0
    assert sweep.wilson_interval(10, 10)[1] == pytest.approx(1.0)


def test_a_short_sweep_writes_its_summary(tmp_path):
    # an earlier sweep's scenario in the reused folder goes; other files stay
    (tmp_path / "run-99.toml").write_text("# stale\n")
    (tmp_path / "run-notes.toml").write_text("# mine\n")
    summary = sweep.run_sweep("path", 2, tmp_path, jobs=2, seed=11)
    assert not (tmp_path / "run-99.toml").exists() and (tmp_path / "run-notes.toml").exists()
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["runs"] == 2 and saved["seeds"] == [11, 12]
    for key in ("succeeded", "success_rate", "success_ci95", "collisions",
                "collisions_overpowered", "constraint_violations", "faults", "percentiles",
                "worst"):
        assert key in saved
    assert summary["succeeded"] == sum(r["success"] for r in json.loads(
        (tmp_path / "runs.json").read_text()))
    # what it cost is the machine's, apart from what the runs gave
    timing = json.loads((tmp_path / "timing.json").read_text())
    assert timing["executor"] == "processes" and timing["jobs"] == 2 and timing["wall_s"] > 0
    assert summary["timing"] == timing
    assert not {"wall_s", "jobs", "runs_per_minute"} & set(saved)
    assert (tmp_path / "run-11.toml").exists() and (tmp_path / "histograms.png").exists()


def test_avoid_counts_safe_runs_and_goals_apart():
    """A stop short of an obstacle is safe, not a goal; a collision is neither."""
    def run(seed, collided, goal, stopped):
        metrics = {"collided": collided, "reached_goal": goal, "stopped_by_stop_rule": stopped,
                   "fault_reason": None, "constraint_violations": 0, "duration_s": 10.0,
                   "ended_by": "collision" if collided else ("goal" if goal else "stopped"),
                   "overpowered_s": 0.0 if collided else None, "min_clearance_m": 0.3}
        return {"seed": seed, "success": goal and not collided, "parameters": {"x": seed},
                "metrics": metrics, "measures": sweep.run_measures("avoid", metrics),
                "scenario_file": None}
    runs = [run(1, False, True, False), run(2, False, False, True), run(3, True, False, False)]
    assert [r["measures"]["safe"] for r in runs] == [True, True, False]
    s = sweep.summarize("avoid", runs, 1)
    assert (s["safe_runs"], s["safe_rate"], s["goal_reached"], s["succeeded"]) == \
        (2, round(2 / 3, 6), 1, 1)
    assert s["collisions_preventable"] is None        # (the avoid oracle: not yet)
    assert "safe_rate" not in sweep.summarize("slope", [], 1)


# ---------------------------------------------------------------- the physics on its own


def test_gravity_accelerates_a_free_robot_down_the_slope():
    params = paper_robot()
    slope = math.radians(5.0)
    ph = RobotPhysics(params, _brake(residual_torque_nm=0.0, gain_nm_per_a=0.0),
                      floor=Floor(slope_rad=slope, downhill_rad=0.0))
    ph.damping = 0.0
    for _ in range(1000):
        ph.step(0.001, (0.0, 0.0), 0.0, 0.0, 0.0, -0.3, 0.0)
    assert ph.speed_m_s == pytest.approx(GRAVITY_M_S2 * math.sin(slope) * 1.0, rel=0.02)


def test_brakes_at_full_current_hold_the_loaded_robot_on_a_5_degree_slope():
    params = dataclasses.replace(paper_robot(), mass_kg=70.0)
    ph = RobotPhysics(params, _brake(), floor=Floor(slope_rad=math.radians(5.0)))
    ph.settle((0.5, 0.5))
    x0 = ph.x_m
    for _ in range(10000):                                  # 10 s
        ph.step(0.001, (0.5, 0.5), 0.0, 0.0, 0.0, -0.3, 0.0)
    assert abs(ph.x_m - x0) < 0.01


def test_a_brake_beyond_the_tyres_grip_locks_the_wheel_and_slides():
    params = paper_robot()
    ph = RobotPhysics(params, _brake(), floor=Floor(friction=0.3))
    ph.speed_m_s = 1.0
    ph._update_wheel_rates()
    before = list(ph.wheel_angle_rad)
    ph.step(0.001, (0.5, 0.5), 0.0, 0.0, 0.0, -0.3, 0.0)
    assert all(ph.skidding)
    assert ph.wheel_angle_rad == before                      # the encoders stand still
    # the floor, not the brake, sets the force: μ·N per caster
    grip = 0.3 * params.mass_kg * GRAVITY_M_S2 / 3.0
    assert -ph.brake_force_n == pytest.approx(2 * grip, rel=1e-6)


# -------------------------------------------------------------------------- the person


def _walk(model, seconds=8.0, speed=0.0):
    """The person against a 30 kg mass with 5 N·s/m drag (no robot): their speed."""
    person = model.actor(1)
    v, heading, t, dt = speed, 0.0, 0.0, 0.001
    out = []
    while t < seconds:
        fx, fy, mz, _ = person.wrench(t, v, 0.0, (0.0, 0.0), heading)
        v += dt * (fx - 5.0 * v) / 30.0
        out.append((t, fx, fy, mz, person.vertical_force_n, v))
        t += dt
    return out


def test_the_person_reaches_the_speed_asked():
    trace = _walk(PersonModel(walking_speed_m_s=0.8, reaction_delay_s=0.2))
    assert trace[-1][5] == pytest.approx(0.8, abs=0.01)


def test_letting_go_and_hesitating():
    trace = _walk(PersonModel(walking_speed_m_s=0.8, pauses=((3.0, 5.0),), let_go_s=6.0))
    during = [v for t, *_, v in trace if 4.5 < t < 5.0]
    assert max(abs(v) for v in during) < 0.1                      # stopped in the pause
    after = [(f, down) for t, f, _, _, down, _ in trace if t >= 6.0]
    assert all(f == 0.0 and down == 0.0 for f, down in after)    # hands off: no force at all


def test_pushing_off_centre_is_a_moment_and_pull_follows_the_walking_direction():
    push = PersonModel(hand_offset_m=0.1, ramp_s=0.0, start_delay_s=0.0).actor()
    fx, fy, mz, _ = push.wrench(0.1, 0.0, 0.0, (0.0, 0.0), 0.0)
    assert fy == 0.0 and mz == pytest.approx(-0.1 * fx)
    # a goal person pulling towards a goal 45° off the robot's heading pulls that way
    pull = PersonModel(behaviour="goal", grip="pull", goal_m=(10.0, 10.0), ramp_s=0.0,
                       start_delay_s=0.0).actor()
    fx, fy, _, _ = pull.wrench(0.1, 0.0, 0.0, (0.0, 0.0), 0.0)
    assert math.degrees(math.atan2(fy, fx)) == pytest.approx(45.0, abs=1e-6)
    pushed = PersonModel(behaviour="goal", grip="push", goal_m=(10.0, 10.0), ramp_s=0.0,
                         start_delay_s=0.0).actor()
    fx, fy, mz, _ = pushed.wrench(0.1, 0.0, 0.0, (0.0, 0.0), 0.0)
    assert fy == 0.0 and mz > 0.0                       # along the axis, steering by moment


def test_hands_off_holds_a_loaded_robot_on_a_5_degree_ramp():
    """Through the firmware: walked down a 1:12 ramp with 20 kg aboard, let go at 6 s: the
    hands-off rule stops it within 0.3 m and the hold keeps it within 1 cm for 10 s. (Let
    go going uphill, it stops, then rolls back while the casters swing round: their brakes
    stop the wheels, not the swivel; docs/simulation.md.)"""
    doc = sweep.generate("slope", 1)
    sim = doc["sim"]
    sim["floor"].update(slope_deg=5.0, downhill_deg=0.0)          # downhill ahead
    # (with 40 kg the brakes' 80 N beat gravity's 60 N by so little that it rolls 0.5 m)
    sim["load"] = {"mass_kg": 20.0, "inertia_kgm2": 2.0}
    sim["person"].update(walking_speed_m_s=0.45, let_go_s=6.0, max_force_n=120.0)
    sim["person"].pop("pauses", None)
    doc["scenario"]["duration_s"] = 20.0
    m = run_scenario(parse_scenario(doc)).metrics
    assert m["fault_reason"] is None
    assert m["let_go_speed_m_s"] > 0.25                # it was moving when let go
    assert m["let_go_stop_distance_m"] <= 0.3
    assert m["let_go_creep_m"] < 0.01


@pytest.mark.parametrize("table, value, field", [
    ("floor", {"friction": 1e9}, "sim.floor.friction"),
    ("floor", {"damping_n_s_per_m": 1e12}, "sim.floor.damping_n_s_per_m"),
    ("floor", {"slope_deg": 40.0}, "sim.floor.slope_deg"),
    ("load", {"mass_kg": -1.0}, "sim.load.mass_kg"),
    ("ft", {"bias_drift_per_s": [1e6, 0, 0, 0, 0, 0]}, "sim.ft.bias_drift_per_s"),
    ("encoders", {"noise_counts": 1000.0}, "sim.encoders.noise_counts"),
    ("person", {"grip": "shove"}, "sim.person.grip"),
    ("person", {"pauses": [[3.0, 2.0]]}, "sim.person.pauses[0]"),
])
def test_bad_sim_values_name_the_field(table, value, field):
    from control.config import ConfigError
    doc = sweep.generate("path", 1)
    doc["sim"].setdefault(table, {}).update(value)
    with pytest.raises(ConfigError) as err:
        parse_scenario(doc)
    assert err.value.field == field


def test_sweep_flags_without_a_sweep_and_bad_counts_are_refused(capsys):
    from tools.cli import main
    assert main(["sim", "--family", "path", "--no-figures"]) == 2
    assert "--family" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["sim", "--sweep", "0", "--family", "path"])
    assert exc.value.code == 2
    assert main(["sim", "--sweep", "2", "--no-figures"]) == 2          # no family


def test_a_collision_the_push_and_the_slope_forced_is_told_from_one_the_brakes_could_hold():
    import numpy as np

    from firmware_py.simulation import overpowered_before_contact
    names = ["t_s", "true_speed_m_s", "true_person_force_n", "true_gravity_force_n",
             "true_full_brake_force_n"]
    col = {c: k for k, c in enumerate(names)}
    t = np.arange(0.0, 3.0, 0.001)
    rows = np.zeros((len(t), len(names)))
    rows[:, 0] = t
    rows[:, 1] = 0.3
    rows[:, 2] = 50.0
    rows[:, 3] = 20.0
    rows[:, 4] = 80.0
    assert overpowered_before_contact(rows, col, 0.001, True) == 0.0     # 70 N < 80 N
    rows[t > 2.5, 3] = 40.0                                              # 90 N, 0.5 s
    assert overpowered_before_contact(rows, col, 0.001, True) == pytest.approx(0.5, abs=0.002)
    rows[t > 2.5, 1] = -0.3          # rolling back: that push is against the travel
    assert overpowered_before_contact(rows, col, 0.001, True) == 0.0
    assert overpowered_before_contact(rows, col, 0.001, False) is None


def test_the_avoid_force_limit_is_this_runs_need_plus_the_headroom():
    """The avoid person's force limit is a little above what this run's walk needs: drag
    plus gravity along the way to the goal, as this floor slopes (issue #22: it was sized
    uphill at the worst heading, so walking downhill a person could out-push the brakes)."""
    below_uphill_sizing = 0
    for seed in range(1, 41):
        doc = sweep.generate("avoid", seed)
        p = doc["sweep"]["parameters"]
        gx, gy = doc["sim"]["person"]["goal_m"]
        heading = math.atan2(gy - sweep.START_POSE[1], gx - sweep.START_POSE[0])
        mass = sweep.ROBOT_MASS_KG + p["load_kg"]
        g = mass * sweep.GRAVITY_M_S2 * math.sin(math.radians(p["slope_deg"]))
        along = g * math.cos(math.radians(p["downhill_deg"]) - heading)
        need = abs(p["damping_n_s_per_m"] * p["walking_speed_m_s"] - along)
        assert p["max_force_n"] == pytest.approx(need + p["avoid_headroom_n"], abs=2e-3)
        uphill = g + p["damping_n_s_per_m"] * p["walking_speed_m_s"] + p["avoid_headroom_n"]
        assert p["max_force_n"] <= uphill + 2e-3
        below_uphill_sizing += p["max_force_n"] < uphill - 1.0
    assert below_uphill_sizing >= 10          # the runs not walked straight uphill
