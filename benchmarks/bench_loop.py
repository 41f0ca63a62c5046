"""Real-time loop benchmark: the firmware for 10 s at 1 kHz on the sim backend (real time,
not simulated time) and a bare loop that does no work, in the same process and run, with
the same real-time setup. Prints wake-up lateness and compute time (p50 / p99 / max, µs).

Targets (issue #4): compute p99 ≤ 100 µs; wake-up p99 within 1.5× of the bare loop's;
zero overruns at 1 kHz with SCHED_FIFO. Timing on a shared 2-core machine is noisy.

Usage: python benchmarks/bench_loop.py [--seconds S] [--no-realtime]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_py import realtime  # noqa: E402
from firmware_py.config import load_firmware_config  # noqa: E402
from firmware_py.firmware import Firmware  # noqa: E402
from firmware_py.stats import Histogram  # noqa: E402
from hal.clock import MonotonicClock  # noqa: E402
from hal.registry import create_io  # noqa: E402


def bare_loop(seconds: float, period: float) -> dict:
    clock = MonotonicClock()
    lateness, compute = Histogram(), Histogram()
    overruns = 0
    deadline = clock.now() + period
    end = deadline + seconds
    while deadline < end:
        clock.sleep_until(deadline)
        wake = clock.now()
        lateness.add((wake - deadline) * 1e6)
        done = clock.now()
        compute.add((done - wake) * 1e6)
        deadline += period
        if done > deadline:
            overruns += 1
            deadline += (int((done - deadline) / period) + 1) * period
    return {"lateness_us": lateness.summary(), "compute_us": compute.summary(),
            "overruns": overruns}


def firmware_loop(seconds: float, folder: str) -> dict:
    import dataclasses
    config = load_firmware_config(None)
    config = dataclasses.replace(config, telemetry=dataclasses.replace(
        config.telemetry, folder=folder))
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    fw.run(duration_s=seconds)
    s = fw.summary()
    io.shutdown()
    return {"lateness_us": s["lateness_us"], "compute_us": s["compute_us"],
            "overruns": s["overruns"], "state": s["state"], "fault": s["fault"],
            "telemetry": s["telemetry"]}


def fmt(h: dict) -> str:
    return f"{h['p50']:7.1f} {h['p99']:7.1f} {h['max']:8.1f}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--no-realtime", action="store_true")
    parser.add_argument("--cpu", type=int, action="append", default=None,
                        help="pin the loop to this CPU (repeatable)")
    parser.add_argument("--json", default=str(ROOT / "out" / "bench_loop.json"))
    args = parser.parse_args(argv)
    config = load_firmware_config(None)
    rt = config.realtime
    if args.cpu:
        import dataclasses
        rt = dataclasses.replace(rt, cpu_affinity=tuple(args.cpu))
    steps = [] if args.no_realtime else realtime.apply(rt)
    for step, ok, detail in steps:
        print(f"  realtime {step}: {'ok' if ok else 'REFUSED'} ({detail})")
    fifo = any(step == "SCHED_FIFO" and ok for step, ok, _ in steps)
    period = 1.0 / config.loop.rate_hz
    bare = bare_loop(args.seconds, period)
    firmware = firmware_loop(args.seconds, str(ROOT / "out" / "bench_loop_log"))
    realtime.undo_gc()
    print(f"\n{args.seconds:g} s at {config.loop.rate_hz:g} Hz, "
          f"SCHED_FIFO {'on' if fifo else 'off'}")
    print(f"  {'loop':10s} {'lateness p50':>12s} {'p99':>7s} {'max':>8s}   "
          f"{'compute p50':>11s} {'p99':>7s} {'max':>8s}  overruns")
    for name, r in (("bare", bare), ("firmware", firmware)):
        print(f"  {name:10s} {fmt(r['lateness_us']):>29s}   {fmt(r['compute_us']):>28s}  "
              f"{r['overruns']:8d}")
    ok = True
    c99 = firmware["compute_us"]["p99"]
    ratio = firmware["lateness_us"]["p99"] / max(bare["lateness_us"]["p99"], 1e-9)
    checks = [
        (f"compute p99 ≤ 100 µs ({c99:.1f} µs)", c99 <= 100.0),
        (f"wake-up p99 within 1.5× of the bare loop's ({ratio:.2f}×)", ratio <= 1.5),
        (f"zero overruns with SCHED_FIFO ({firmware['overruns']})",
         firmware["overruns"] == 0 and fifo),
        (f"no fault ({firmware['fault']})", firmware["fault"] is None),
    ]
    for text, good in checks:
        print(f"  target: {text}: {'PASS' if good else 'FAIL'}")
        ok &= good
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps({"bare": bare, "firmware": firmware,
                                           "sched_fifo": fifo}, indent=2))
    print(f"written {args.json}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
