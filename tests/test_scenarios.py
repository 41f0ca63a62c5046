"""The paper's two experiments on the simulated robot, with the issue's acceptance figures,
and the `casterbrake sim` command end to end."""

from __future__ import annotations

import json
import types

import pytest

from tools.cli import main as cli_main
from tools.sim import prepare, run_scenario

REQUIRED_KEYS = {"scenario", "duration_s", "wall_s", "realtime_factor", "lateral_rms_m",
                 "lateral_max_m", "min_clearance_m", "collided", "reached_goal",
                 "constraint_violations", "infeasible_fraction", "mean_operator_force_n"}


def _run(scenario, *sets, no_brakes=False):
    args = types.SimpleNamespace(scenario=scenario, config=None, seed=None,
                                 set=list(sets), no_brakes=no_brakes)
    return run_scenario(prepare(args)).metrics


@pytest.fixture(scope="module")
def path_runs():
    return _run("path"), _run("path", no_brakes=True)


@pytest.fixture(scope="module")
def avoid_runs():
    return _run("avoid"), _run("avoid", no_brakes=True)


def test_path_tracking_with_brakes_only(path_runs):
    braked, free = path_runs
    assert braked["lateral_rms_m"] <= 0.02          # issue #22's target for the paper's path
    assert braked["lateral_max_m"] <= 0.08
    assert braked["constraint_violations"] == 0
    assert not braked["collided"]
    # without the brakes the same push goes straight on and misses the path by far
    assert free["lateral_rms_m"] >= 5 * braked["lateral_rms_m"]
    assert free["lateral_max_m"] >= 0.4


def test_path_metrics_keys_and_speed(path_runs):
    braked, _ = path_runs
    assert REQUIRED_KEYS <= set(braked)
    # the scenario's 20 s, after the 0.05 s self-test, and the 0.1 s ramp to the hold
    assert braked["duration_s"] == pytest.approx(20.0 + 0.05 + 0.1, abs=0.002)
    assert [t[2] for t in braked["transitions"]] == ["SELFTEST", "READY", "RUNNING", "STOPPED"]
    assert braked["fault_time_s"] is None and braked["distance_after_fault_m"] is None
    assert braked["odometry_error_m"] < 0.05


def test_avoidance_reaches_the_goal_clear_of_every_obstacle(avoid_runs):
    braked, free = avoid_runs
    assert not braked["collided"]
    assert braked["min_clearance_m"] >= 0.1
    assert braked["reached_goal"]
    assert braked["constraint_violations"] == 0
    # the same person with the brakes disabled walks straight into obstacle A
    assert free["collided"]


def test_paper_gain_is_too_weak_here():
    """k = 8 (the paper's) without inflation: the run ends short of the goal, never touching
    (docs/tuning.md documents this with a figure): held off by the stop barrier, within
    0.15 m of the obstacle, for the rest of the run; by the stop rule's latch without it."""
    m = _run("avoid", "controller.avoid.gain=8.0", "controller.avoid.inflation_m=0.0")
    assert not m["collided"]
    assert not m["reached_goal"]
    assert 0.03 < m["min_clearance_m"] <= 0.15
    alone = _run("avoid", "controller.avoid.gain=8.0", "controller.avoid.inflation_m=0.0",
                 "controller.avoid.barrier_rate_per_s=0")
    assert not alone["collided"] and not alone["reached_goal"]
    assert alone["stopped_by_stop_rule"]


def test_dead_ahead_ends_stopped_not_collided():
    stopped = _run("avoid_dead_ahead")
    assert stopped["ended_by"] == "stopped"
    assert not stopped["collided"]
    # the stop clearance is 0.05 m; the person (a PI on speed) pulls harder once the robot
    # brakes than the stopping distance assumed at the trigger, which costs about a cm
    assert stopped["min_clearance_m"] >= 0.03
    # … and close: the stop barrier slows the robot as it nears, so the stop rule latches
    # at a crawl (issue #22's target: within 0.15 m); the stop rule alone, braking from
    # the walking speed on its conservative deceleration, stops far short
    assert stopped["min_clearance_m"] <= 0.15
    assert stopped["constraint_violations"] == 0
    rule_alone = _run("avoid_dead_ahead", "controller.avoid.barrier_rate_per_s=0")
    assert not rule_alone["collided"] and rule_alone["min_clearance_m"] > 0.3
    unguarded = _run("avoid_dead_ahead", "controller.avoid.stop_rule=false")
    assert unguarded["collided"]


def test_cli_writes_metrics_telemetry_and_figures(tmp_path, capsys):
    out = tmp_path / "run"
    assert cli_main(["sim", "--scenario", "path", "--out", str(out), "--json",
                     "--set", "scenario.duration_s=3.0"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert REQUIRED_KEYS <= set(metrics)
    assert json.loads((out / "metrics.json").read_text()) == metrics
    from firmware_py.run_log import read_cycles
    header, units, data, _ = read_cycles(str(out / "telemetry.mcap"))
    assert data.shape[0] > 0 and units[header.index("x_m")] == "m"
    for column in ("t_s", "x_m", "pivot_rad_0", "wheel_rate_rad_s_1", "human_force_n",
                   "desired_force_n", "achieved_moment_nm", "brake_torque_nm_0", "current_a_1",
                   "motion_sign_0", "flags", "mode"):
        assert column in header
    for figure in ("fig11_path.png", "feasible_set.png"):
        data = (out / figure).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_cli_mcap_replaces_its_own_output_and_bad_input(tmp_path, capsys):
    out = tmp_path / "again"
    for _ in range(2):                      # a second run over the same --out replaces it
        assert cli_main(["sim", "--scenario", "avoid", "--out", str(out),
                         "--no-figures", "--set", "scenario.duration_s=1.0"]) == 0
    from firmware_py.run_log import read_cycles
    columns, _, data, _ = read_cycles(str(out / "telemetry.mcap"))
    assert data.shape[1] == len(columns) and "true_x_m" in columns
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenario]\nname = "b"\nduration_s = 5\nlaw = "path"\n'
                   '[controller.path]\nkp_n_per_m = -3\n')
    assert cli_main(["sim", "--scenario", str(bad)]) == 2
    assert "controller.path.kp_n_per_m = -3.0: must be ≥ 0.0" in capsys.readouterr().err
    bad.write_text("[scenario\n")
    assert cli_main(["sim", "--scenario", str(bad)]) == 2
    assert "not valid TOML" in capsys.readouterr().err
    assert cli_main(["sim", "--scenario", "path", "--set", "nonsense"]) == 2
    assert "must be table.key=value" in capsys.readouterr().err


def test_sim_refuses_a_hardware_backend():
    """`casterbrake sim` never opens the robot's bus (no lock, no calibration, no truth)."""
    import types

    from control.config import ConfigError
    from firmware_py.simulation import run_scenario
    for backend in ("can", "sysfs"):
        sc = prepare(types.SimpleNamespace(scenario="path", config=None, seed=None,
                                           set=[f"scenario.backend={backend}"] + (
                                               ["hardware.grip_gpios=[20, 21]",
                                                "hardware.reset_gpio=22",
                                                'hardware.imu_iio_device="iio:device0"']
                                               if backend == "sysfs" else []),
                                           no_brakes=False))
        with pytest.raises(ConfigError) as info:
            run_scenario(sc)
        assert info.value.field == "scenario.backend" and "drives hardware" in str(info.value)


def test_a_fault_near_the_end_runs_on_until_the_robot_has_stopped():
    """The run does not end at the scenario's duration while in FAULT: it goes on until the
    robot has stopped (at most 2 s), so the braking distance after the fault is measured."""
    import types

    from firmware_py.simulation import run_scenario
    sc = prepare(types.SimpleNamespace(
        scenario="path", config=None, seed=None, no_brakes=False,
        set=["scenario.duration_s=5", "sim.faults.ft_nan=[[4.95, 30.0]]"]))
    m = run_scenario(sc).metrics
    assert m["ended_by"] == "fault" and m["fault_time_s"] == pytest.approx(4.95, abs=0.002)
    assert m["stopped_after_fault_s"] is not None and m["stopped_after_fault_s"] < 2.0
    assert m["ended_at_s"] > 5.05                       # past the duration
    assert 0.0 < m["distance_after_fault_m"] < 0.3


@pytest.mark.parametrize("deg", [0.0, 30.0, 60.0])
def test_the_stop_rule_stops_short_when_approached_while_turning(deg):
    """The obstacle dead ahead, approached from 1.6 m off at a 26° heading while the person
    turns in towards the goal, with the casters starting at 0°, 30° and 60°: stopped short,
    never touching (the stop rule with the casters' true geometry)."""
    from firmware_py.config import parse_firmware
    from firmware_py.simulation import run_scenario
    cfg = parse_firmware({"firmware": {"scenario": "avoid_dead_ahead"},
                          "controller": {"start_pose": [1.4, -0.4, 0.45]},
                          "sim": {"realtime": False, "start_pivot_deg": [deg, deg]},
                          "telemetry": {"enabled": False}}, "test")
    m = run_scenario(cfg.scenario, config=cfg).metrics
    assert not m["collided"] and m["ended_by"] == "stopped"
    assert m["min_clearance_m"] > 0.03
