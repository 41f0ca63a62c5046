"""``casterbrake sim``: the firmware (self-test, states, safe ramp) on the simulated robot, faster
than real time.

Writes into ``--out`` (default ``out/<scenario>``):

* ``metrics.json`` — the run's figures (keys documented in
  :func:`firmware_py.simulation.compute_metrics`);
* ``telemetry.mcap`` — every cycle (``/cycle``: time, estimated and true pose, pivot
  angles, wheel rates, F_h, F_d, F_w, torques, currents, motion signs, flags, mode), the
  pose, the state and the transitions, as the firmware's own log (opens in Foxglove;
  ``casterbrake plot`` reads it);
* ``fig11_path.png`` (path scenarios, the layout of paper Fig. 11 (a)–(g)),
  ``fig14_avoid.png`` (scenarios with obstacles, Fig. 14 (a)) and ``feasible_set.png`` (the
  feasible (f, n) set with F_d and F_w at four instants, Fig. 7–9).
"""

from __future__ import annotations

import sys
from pathlib import Path

from control.config import check_output_folder
from firmware_py import jsonsafe
from firmware_py.config import ScenarioConfig, parse_scenario
from firmware_py.figures import write_figures
from firmware_py.simulation import RunResult, run_scenario
from firmware_py.sweep import FAMILIES

# --------------------------------------------------------------------------- output


def write_telemetry(result: RunResult, path: Path) -> Path:
    """The run as MCAP (``telemetry.mcap``): the same channels as the firmware's own log
    (firmware_py/log_channels.py), the cycle record with the ground truth's columns after
    the firmware's; the transitions on ``/events``; the metrics as metadata."""
    import time

    from firmware_py.firmware import MODE_NAMES, STATE_NAMES
    from firmware_py.run_log import RunLog, write_mcap

    target = path / "telemetry.mcap"
    target.unlink(missing_ok=True)           # a re-run replaces its own output
    log = RunLog(result.columns, result.units or [""] * len(result.columns),
                 robot_id="sim", epoch_offset_ns=time.time_ns(),
                 state_names=STATE_NAMES, mode_names=MODE_NAMES,
                 metadata={"scenario": result.scenario.name, "source": "casterbrake sim",
                           "seed": str(result.metrics.get("seed", ""))})
    write_mcap(str(target), log, result.telemetry, result.metrics.get("transitions", []),
               summary={k: jsonsafe.dumps(v) for k, v in result.metrics.items()
                        if k != "transitions"})
    return target


# ------------------------------------------------------------------------------ CLI


def _progress_printer(stream):
    if not stream.isatty():
        return None

    def show(t, total):
        frac = min(1.0, t / total) if total else 1.0
        bar = "#" * int(30 * frac)
        stream.write(f"\r  [{bar:<30s}] {t:6.2f} / {total:.1f} s simulated")
        stream.flush()
    return show


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="path",
                   help="shipped scenario (path, avoid, avoid_dead_ahead) or a scenario TOML file")
    p.add_argument("--config", default=None,
                   help="robot TOML file ([robot] table) to use instead of the scenario's robot")
    p.add_argument("--seed", type=int, default=None, help="override the simulation seed")
    p.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                   help="override one scenario value, e.g. controller.avoid.gain=8 (repeatable)")
    p.add_argument("--out", default=None, help="output folder (default out/<scenario>)")
    p.add_argument("--no-brakes", action="store_true",
                   help="command zero current (the same run with the brakes disabled)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print the metrics JSON to stdout")
    p.add_argument("--suite", action="store_true",
                   help="run every shipped scenario, with and without brakes, and print a "
                        "summary table (what `make run` does); outputs under --out or out/")
    p.add_argument("--sweep", type=_run_count, metavar="N", default=None,
                   help="a Monte Carlo sweep: N randomized scenarios of --family (seeds "
                        "--seed … --seed+N−1, default from 1) in --jobs processes; writes "
                        "run-<seed>.toml each (replay one with --scenario), runs.json, "
                        "summary.json and figures into --out (default out/sweep-<family>)")
    p.add_argument("--family", choices=FAMILIES, default=None,
                   help="the sweep's scenario family (path, avoid, slope)")
    p.add_argument("--jobs", type=_job_count, default=None, metavar="J",
                   help="worker processes for --sweep (default: the CPUs this process may use)")
    p.add_argument("--cluster", default=None, metavar="tcp://HOST:8786",
                   help="run --sweep's runs on this Dask distributed scheduler instead of "
                        "local processes (the cluster extra; each worker needs this "
                        "casterbrake): the same summary.json as a local run of the seeds")


def prepare(args) -> ScenarioConfig:
    """The scenario the arguments ask for: the file, then ``--config``, ``--set``, ``--seed``
    and ``--no-brakes`` applied, validated as one document."""
    document, source = scenario_document(args.scenario)
    if args.config is not None:
        from control import load_parameters
        document["robot"] = load_parameters(args.config).to_table()
    for assignment in args.set or []:
        apply_setting(document, assignment)
    if args.seed is not None:
        document.setdefault("sim", {})["seed"] = args.seed
    if args.no_brakes:
        document.setdefault("controller", {})["brakes_enabled"] = False
    return parse_scenario(document, source)


def scenario_document(name: str) -> tuple[dict, str]:
    """The parsed TOML of a shipped scenario or a file (errors name the file)."""
    from firmware_py.config import SHIPPED_SCENARIOS, read_document
    return read_document(name, SHIPPED_SCENARIOS, "scenarios", "scenario")


def apply_setting(document: dict, assignment: str) -> None:
    """``--set table.key=value``: the value is read as TOML (numbers, true/false, "strings",
    [lists]); a bare word is taken as a string."""
    import tomllib

    from control.config import ConfigError
    key, sep, raw = assignment.partition("=")
    if not sep or not key.strip():
        raise ConfigError("--set", assignment, "must be table.key=value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    parts = key.strip().split(".")
    node = document
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError("--set", assignment, f"{part} is not a table")
    node[parts[-1]] = value


SUITE = (("path", False), ("path", True), ("avoid", False), ("avoid", True),
         ("avoid_dead_ahead", False))


def run_suite(args) -> int:
    root = check_output_folder(args.out or "out", "--out", source="sim")
    rows = []
    for name, no_brakes in SUITE:
        sub = type(args)(**{**vars(args), "scenario": name, "no_brakes": no_brakes,
                            "suite": False})
        scenario = prepare(sub)
        out = root / (name + ("_nobrakes" if no_brakes else ""))
        out.mkdir(parents=True, exist_ok=True)
        result = run_scenario(scenario)
        (out / "metrics.json").write_text(jsonsafe.dumps(result.metrics) + "\n")
        write_telemetry(result, out)
        figures = [] if args.no_figures else write_figures(result, out)
        rows.append((result.metrics, figures))
    header = (f"{'scenario':18s} {'brakes':6s} {'sim s':>6s} {'wall s':>6s} {'x RT':>5s} "
              f"{'lat rms':>8s} {'lat max':>8s} {'clear m':>8s} {'collide':>7s} {'goal':>5s} "
              f"{'ended by':>9s} {'viol':>4s}")
    print(header)
    print("-" * len(header))
    for m, _ in rows:
        rms = f"{m['lateral_rms_m'] * 100:.1f}cm" if m.get("lateral_rms_m") is not None else "-"
        mx = f"{m['lateral_max_m'] * 100:.1f}cm" if m.get("lateral_max_m") is not None else "-"
        clear = f"{m['min_clearance_m']:.3f}" if m["min_clearance_m"] is not None else "-"
        print(f"{m['scenario']:18s} {'on' if m['brakes_enabled'] else 'off':6s} "
              f"{m['duration_s']:6.1f} {m['wall_s']:6.2f} {m['realtime_factor']:5.1f} "
              f"{rms:>8s} {mx:>8s} {clear:>8s} {str(m['collided']):>7s} "
              f"{str(m['reached_goal']):>5s} {m['ended_by']:>9s} {m['constraint_violations']:4d}")
    print(f"\nfigures, metrics and telemetry under {root}/<scenario>/:")
    for _, figures in rows:
        for f in figures:
            print(f"  {f}")
    return 0


def _run_count(text: str) -> int:
    return _bounded_int(text, "--sweep", 1, 100000)


def _job_count(text: str) -> int:
    return _bounded_int(text, "--jobs", 1, 256)


def _bounded_int(text: str, name: str, low: int, high: int) -> int:
    import argparse
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name} {text!r}: must be an integer") from None
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(f"{name} {value}: must be {low}…{high}")
    return value


def run_sweep_command(args) -> int:
    from control.config import ConfigError
    from firmware_py.sweep import default_jobs, progress_bar, run_sweep
    if args.family is None:
        raise ConfigError("--family", None, f"--sweep needs one of {', '.join(FAMILIES)}",
                          source="sim")
    for flag, given in (("--scenario", args.scenario != "path"), ("--config", args.config),
                        ("--set", args.set), ("--no-brakes", args.no_brakes),
                        ("--suite", args.suite)):
        if given:
            raise ConfigError(flag, None, "does not go with --sweep (the family makes each "
                                          "scenario)", source="sim")
    if args.cluster is not None and args.jobs is not None:
        raise ConfigError("--jobs", args.jobs, "does not go with --cluster (the scheduler's "
                                               "workers run the runs)", source="sim")
    out = check_output_folder(args.out or Path("out") / f"sweep-{args.family}", "--out",
                              source="sim")
    jobs = args.jobs or default_jobs()
    seed = 1 if args.seed is None else args.seed
    summary = run_sweep(args.family, args.sweep, out, jobs=jobs, seed=seed,
                        progress=progress_bar(sys.stderr), figures=not args.no_figures,
                        cluster=args.cluster)
    if args.json:
        print(jsonsafe.dumps(summary))
    else:
        print(sweep_table(summary))
        print(f"  wrote {out}/summary.json, timing.json, runs.json, run-<seed>.toml"
              + ("".join(f", {Path(f).name}" for f in summary.get("figures", []))))
    return 0


def sweep_table(s: dict) -> str:
    lo, hi = s["success_ci95"]
    t = s["timing"]
    where = (f"{t['workers']} Dask workers at {t['cluster']}" if t["executor"] == "dask"
             else f"{t['jobs']} jobs")
    lines = [f"sweep {s['family']}: {s['succeeded']}/{s['runs']} succeeded "
             f"({100 * s['success_rate']:.1f} %, 95 % CI {100 * lo:.1f}–{100 * hi:.1f} %) — "
             f"{s['criteria']}",
             f"  collisions {s['collisions']}, constraint violations "
             f"{s['constraint_violations']}, faults {s['faults']}, stopped by the stop rule "
             f"{s['stopped_by_stop_rule']}",
             f"  {s['runs']} runs, {s['simulated_s']:.0f} s simulated in {t['wall_s']:.1f} s "
             f"on {where}: {t['twenty_second_runs_per_minute']} twenty-second runs per "
             "minute"]
    for name, p in s["percentiles"].items():
        if p["p50"] is not None:
            lines.append(f"  {name:24s} p50 {p['p50']:<10.4g} p95 {p['p95']:<10.4g} "
                         f"max {p['max']:.4g}")
    if s["influence"]:
        lines.append("  most influential: " + ", ".join(f"{n} ({c:.2f})"
                                                      for n, c in s["influence"][:4]))
    failing = [w for w in s["worst"] if not w["success"]][:5]
    if failing:
        lines.append("  failed seeds: " + ", ".join(str(w["seed"]) for w in failing))
    return "\n".join(lines)


def main(args) -> int:
    if getattr(args, "sweep", None) is not None:
        return run_sweep_command(args)
    for flag, given in (("--family", getattr(args, "family", None)),
                        ("--jobs", getattr(args, "jobs", None)),
                        ("--cluster", getattr(args, "cluster", None))):
        if given is not None:
            from control.config import ConfigError
            raise ConfigError(flag, given, "goes only with --sweep N", source="sim")
    if getattr(args, "suite", False):
        return run_suite(args)
    scenario = prepare(args)
    out = check_output_folder(args.out or Path("out") / (
        scenario.name + ("_nobrakes" if args.no_brakes else "")), "--out", source="sim")
    out.mkdir(parents=True, exist_ok=True)
    progress = _progress_printer(sys.stderr)
    result = run_scenario(scenario, progress)
    if progress:
        sys.stderr.write("\n")
    (out / "metrics.json").write_text(jsonsafe.dumps(result.metrics) + "\n")
    telemetry = write_telemetry(result, out)
    figures = [] if args.no_figures else write_figures(result, out)
    if args.json:
        print(jsonsafe.dumps(result.metrics))
    else:
        print(summary_line(result.metrics))
        print(f"  wrote {out / 'metrics.json'}, {telemetry}" +
              (", " + ", ".join(str(f) for f in figures) if figures else ""))
    return 0


def summary_line(m: dict) -> str:
    parts = [f"{m['scenario']}{'' if m['brakes_enabled'] else ' (brakes off)'}:",
             f"{m['duration_s']:.1f} s sim in {m['wall_s']:.2f} s ({m['realtime_factor']}x)"]
    if m.get("lateral_rms_m") is not None:
        parts.append(f"lateral rms {m['lateral_rms_m'] * 100:.1f} cm, "
                     f"max {m['lateral_max_m'] * 100:.1f} cm")
    if m["min_clearance_m"] is not None:
        parts.append(f"min clearance {m['min_clearance_m']:.3f} m")
    parts.append(f"collided {m['collided']}, goal {m['reached_goal']}, ended by {m['ended_by']}")
    parts.append(f"violations {m['constraint_violations']}")
    return "  ".join(parts)
