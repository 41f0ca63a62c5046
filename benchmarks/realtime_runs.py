"""Spurious faults in real time: ``casterbrake run --backend can-sim --duration D`` N times
in a row (the shipped config: the path scenario in real time, SCHED_FIFO and mlockall where
allowed), with no fault injected. Each run's final state, fault reason and lateness are
printed; the acceptance of issue #11 is 0 faults in 20 runs of 10 s.

Usage: python benchmarks/realtime_runs.py [--runs 20] [--duration 10]   (≈ 12 s a run)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20)
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args(argv)
    faults = 0
    worst_late = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.runs):
            summary = Path(tmp) / f"run{k}.json"
            folder = Path(tmp) / f"telemetry{k}"
            proc = subprocess.run(
                [sys.executable, "-m", "tools.cli", "run", "--backend", "can-sim",
                 "--duration", str(args.duration), "--quiet", "--summary", str(summary),
                 "--telemetry", str(folder)],
                cwd=ROOT, capture_output=True, text=True, timeout=args.duration + 120)
            try:
                s = json.loads(summary.read_text())
            except (OSError, ValueError):
                print(f"run {k + 1}: no summary (exit {proc.returncode}): "
                      f"{proc.stderr.strip().splitlines()[-1:]}")
                faults += 1
                continue
            lat = s["lateness_us"]
            worst_late = max(worst_late, lat["max"])
            fault = s.get("fault")
            faults += bool(fault)
            print(f"run {k + 1}: {s.get('state', '?')} after {s['cycles']} cycles, lateness "
                  f"p50/p99/max {lat['p50']:.0f}/{lat['p99']:.0f}/{lat['max']:.0f} µs, "
                  f"overruns {s['overruns']}" + (f", FAULT: {fault}" if fault else ""))
    print(f"{faults} of {args.runs} runs faulted; worst lateness {worst_late / 1000:.1f} ms")
    return 0 if faults == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
