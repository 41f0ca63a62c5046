"""Simulation benchmark: wall time of a 20 s scenario at 1 kHz (target ≤ 2 s, ≥ 10× real
time), and where the time goes per cycle: the controller's step (read → estimate → control →
allocate → write through the HAL) and the simulator's physics (2 substeps per cycle).

Usage: python benchmarks/bench_sim.py [--repeats N]
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_py.controller import Controller  # noqa: E402
from hal.registry import create_io  # noqa: E402
from tools.sim import prepare, run_scenario  # noqa: E402


def scenario(name):
    return prepare(types.SimpleNamespace(scenario=name, config=None, seed=None, set=[],
                                         no_brakes=False))


def breakdown(sc):
    """Per-cycle µs of controller.step and of the physics, timed separately."""
    io = create_io(sc.backend, sc.params, sc.backend_options)
    io.configure()
    io.activate()
    ctl = Controller(sc.params, io, sc.controller)
    period = 1.0 / sc.controller.rate_hz
    steps, physics = [], []
    clock = time.perf_counter_ns
    gc.disable()
    try:
        for k in range(int(sc.duration_s / period)):
            t0 = clock()
            ctl.step()
            t1 = clock()
            io.clock.sleep_until((k + 1) * period)
            t2 = clock()
            steps.append((t1 - t0) / 1000)
            physics.append((t2 - t1) / 1000)
    finally:
        gc.enable()
    return steps, physics


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", default=str(ROOT / "out" / "bench_sim.json"))
    args = parser.parse_args(argv)
    report = {}
    ok = True
    for name in ("path", "avoid"):
        sc = scenario(name)
        walls, sims = [], []
        for _ in range(args.repeats):
            m = run_scenario(sc).metrics
            walls.append(m["wall_s"])
            sims.append(m["duration_s"])
        steps, physics = breakdown(sc)
        s_sorted, p_sorted = sorted(steps), sorted(physics)
        wall = statistics.median(walls)
        sim = statistics.median(sims)
        row = {
            "simulated_s": sim, "wall_s_median": wall, "wall_s_all": walls,
            "realtime_factor": sim / wall,
            "wall_per_20_s": wall * 20.0 / sim,
            "controller_step_us": {"median": statistics.median(steps),
                                   "p99": s_sorted[int(0.99 * len(s_sorted))]},
            "physics_us_per_cycle": {"median": statistics.median(physics),
                                     "p99": p_sorted[int(0.99 * len(p_sorted))]},
        }
        report[name] = row
        print(f"{name}: {sim:.1f} s simulated in {wall:.2f} s wall (median of {args.repeats}), "
              f"{sim / wall:.1f}× real time; per 20 s: {row['wall_per_20_s']:.2f} s")
        print(f"  per cycle: controller step median {row['controller_step_us']['median']:.1f} µs "
              f"(p99 {row['controller_step_us']['p99']:.1f}), physics median "
              f"{row['physics_us_per_cycle']['median']:.1f} µs "
              f"(p99 {row['physics_us_per_cycle']['p99']:.1f}); the rest is telemetry")
        good = row["wall_per_20_s"] <= 2.0
        ok &= good
        print(f"  target: 20 s scenario ≤ 2 s wall: {'PASS' if good else 'FAIL'}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=2))
    print(f"written {args.json}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
