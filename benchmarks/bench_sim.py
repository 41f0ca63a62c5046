"""Simulation benchmark: wall time of a 20 s scenario at 1 kHz through the firmware (target
≤ 2 s, ≥ 10× real time), and where the time goes per cycle: one controller cycle as the
firmware runs it (``io.read`` → ``controller.update`` → ``io.write``) and the simulator's
physics (2 substeps per cycle).

Usage: python benchmarks/bench_sim.py [--repeats N]
"""

from __future__ import annotations

import argparse
import contextlib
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


def scenario(name, backend=None):
    sets = [f"scenario.backend={backend}"] if backend else []
    return prepare(types.SimpleNamespace(scenario=name, config=None, seed=None, set=sets,
                                         no_brakes=False))


def summary(values) -> dict:
    return {"median": statistics.median(values), "p99": sorted(values)[int(0.99 * len(values))]}


@contextlib.contextmanager
def running_io(sc):
    """The scenario's backend, configured and active, with the GC off while timing."""
    io = create_io(sc.backend, sc.params, sc.backend_options)
    io.configure()
    io.activate()
    gc.disable()
    try:
        yield io
    finally:
        gc.enable()
        io.shutdown()


def breakdown(sc):
    """Per-cycle µs of one controller cycle (read → update → write) and of the physics,
    timed separately."""
    period = 1.0 / sc.controller.rate_hz
    steps, physics = [], []
    clock = time.perf_counter_ns
    with running_io(sc) as io:
        ctl = Controller(sc.params, sc.controller)
        t_start = io.clock.now()          # after start-up (the handshakes take a few ms)
        for k in range(int(sc.duration_s / period)):
            t0 = clock()
            now = io.clock.now()
            io.write(ctl.update(io.read(now), now).current_a)
            t1 = clock()
            io.clock.sleep_until(t_start + (k + 1) * period)
            t2 = clock()
            steps.append((t1 - t0) / 1000)
            physics.append((t2 - t1) / 1000)
    return steps, physics


def io_calls(sc, cycles=5000):
    """Per-cycle µs of each host-side HAL call, timed one by one, with the controller's
    setpoint pattern (poll the transports, read encoders, F/T, amplifier status; write
    setpoints). On can-sim the transport poll is the CAN driver on the virtual bus (three
    1 ms frames and the heartbeat), the setpoint write one frame, and the F/T read the
    serial driver on the pty (one frame per sensor period); the simulated devices run
    untimed in between."""
    clock = time.perf_counter_ns
    names = ("transports.poll", "encoders.read", "ft_sensor.read", "brakes.read",
             "brakes.write")
    times = {n: [] for n in names}
    setpoint = [0.1, 0.1]
    period = 1.0 / sc.controller.rate_hz
    with running_io(sc) as io:
        t_start = io.clock.now()
        for k in range(cycles):
            now = io.clock.now()
            tp = clock()
            for transport in io.transports:
                transport.poll(now)
            t0 = clock()
            io.encoders.read(now)
            t1 = clock()
            io.ft_sensor.read(now)
            t2 = clock()
            io.brakes.read(now)
            t3 = clock()
            io.brakes.write(setpoint)
            t4 = clock()
            for n, a, b in zip(names, (tp, t0, t1, t2, t3), (t0, t1, t2, t3, t4), strict=True):
                times[n].append((b - a) / 1000)
            io.clock.sleep_until(t_start + (k + 1) * period)
    return {n: summary(v) for n, v in times.items()}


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
        wall = statistics.median(walls)
        sim = statistics.median(sims)
        row = {
            "simulated_s": sim, "wall_s_median": wall, "wall_s_all": walls,
            "realtime_factor": sim / wall,
            "wall_per_20_s": wall * 20.0 / sim,
            "controller_step_us": summary(steps),
            "physics_us_per_cycle": summary(physics),
        }
        report[name] = row
        print(f"{name}: {sim:.1f} s simulated in {wall:.2f} s wall (median of {args.repeats}), "
              f"{sim / wall:.1f}× real time; per 20 s: {row['wall_per_20_s']:.2f} s")
        print(f"  per cycle: controller cycle median {row['controller_step_us']['median']:.1f} µs "
              f"(p99 {row['controller_step_us']['p99']:.1f}), physics median "
              f"{row['physics_us_per_cycle']['median']:.1f} µs "
              f"(p99 {row['physics_us_per_cycle']['p99']:.1f}); the rest is telemetry")
        good = row["wall_per_20_s"] <= 2.0
        ok &= good
        print(f"  target: 20 s scenario ≤ 2 s wall: {'PASS' if good else 'FAIL'}")
    # I/O cost per cycle: the same controller step through the CAN driver (virtual bus) and
    # the serial driver (pty), against the sim backend's direct devices
    direct, _ = breakdown(scenario("path"))
    wired, wired_devices = breakdown(scenario("path", "can-sim"))
    d, w = summary(direct), summary(wired)
    d50, w50, d99, w99 = d["median"], w["median"], d["p99"], w["p99"]
    report["io_cost"] = {"controller_step_us_sim": d, "controller_step_us_can_sim": w,
                         "io_cost_us_median": w50 - d50,
                         "simulated_devices_us_median": statistics.median(wired_devices)}
    print(f"I/O cost per cycle (controller cycle on can-sim − on sim): median {w50 - d50:.1f} µs "
          f"(step {d50:.1f} → {w50:.1f} µs, p99 {d99:.1f} → {w99:.1f} µs); the simulated node and "
          f"sensor take {statistics.median(wired_devices):.1f} µs on the device side")
    # … and split by wire: each HAL call timed alone, sim devices vs the real drivers
    split = {"sim": io_calls(scenario("path")), "can-sim": io_calls(scenario("path", "can-sim"))}
    report["io_calls_us"] = split
    print("host-side HAL calls per cycle, µs median (p99):   sim backend   can-sim (wire)")
    for n in split["sim"]:
        a, b = split["sim"][n], split["can-sim"][n]
        print(f"  {n:<16} {a['median']:7.1f} ({a['p99']:6.1f})   "
              f"{b['median']:7.1f} ({b['p99']:6.1f})")
    can_us = sum(split["can-sim"][n]["median"] for n in ("transports.poll", "encoders.read",
                                                        "brakes.read", "brakes.write"))
    serial_us = split["can-sim"]["ft_sensor.read"]["median"]
    report["io_split_us_median"] = {"can_virtual_bus": can_us, "serial_pty": serial_us}
    print(f"  CAN (virtual bus): {can_us:.1f} µs per cycle; serial (pty): {serial_us:.1f} µs")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=2))
    print(f"written {args.json}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
