"""The cost of the MCAP log and the live stream to the real-time loop, and the bridge's
throughput.

1. The firmware at 1 kHz in real time on the sim backend, in one process, alternating
   ``--segments`` runs of ``--seconds`` each with the log and stream OFF (telemetry
   disabled: no ring, no writer, no socket) and ON (the MCAP log, the live stream, a
   ``casterbrake bridge`` process reading it and serving Foxglove and Zenoh). Lateness p99
   and compute median of each side over all its segments. Target (issue #14): ON within
   10 % and + ≤ 5 µs of OFF, for both.
2. One ``--soak`` s run (default 60) with the bridge, a Foxglove WebSocket client and a
   Zenoh subscriber (each its own process, benchmarks/live_counter.py): records per second
   through the bridge, and the records lost — those the firmware's MCAP log has between the
   first and last a subscriber received, less those it received. Target: 0 lost.

Timing on a shared 2-core machine is noisy: the two sides are interleaved so that drift
hits both. Usage: python benchmarks/bench_live.py [--seconds 10] [--segments 3] [--soak 60]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from firmware_py import realtime  # noqa: E402
from firmware_py.config import load_firmware_config  # noqa: E402
from firmware_py.firmware import Firmware  # noqa: E402
from firmware_py.stats import Histogram  # noqa: E402
from firmware_py.telemetry import read_log  # noqa: E402
from hal.registry import create_io  # noqa: E402

CLI = [sys.executable, "-m", "tools.entry"]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _as_the_unit_runs_it() -> None:
    """casterbrake-bridge.service's scheduling: Nice=15, CPUSchedulingPolicy=batch."""
    os.nice(15)
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except OSError:
        pass


def _bridge(sock: Path, zport: int, ready: Path) -> subprocess.Popen:
    return subprocess.Popen(preexec_fn=_as_the_unit_runs_it, args=
        CLI + ["bridge", "--socket", str(sock), "--robot-id", "bench", "--port", "0",
               "--no-multicast", "--zenoh-listen", f"tcp/127.0.0.1:{zport}",
               "--ready-file", str(ready)],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_file(path: Path, timeout_s: float = 30.0) -> dict:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.exists():
            return json.loads(path.read_text())
        time.sleep(0.05)
    raise TimeoutError(path)


def merge(histograms: list[Histogram]) -> Histogram:
    """One histogram of several segments' (their bins added)."""
    out = Histogram()
    for h in histograms:
        out.bins = [a + b for a, b in zip(out.bins, h.bins, strict=True)]
        out.count += h.count
        out.total += h.total
        out.minimum = min(out.minimum, h.minimum)
        out.maximum = max(out.maximum, h.maximum)
    return out


def _run(seconds: float, telemetry: bool, folder: Path, sock: Path | None):
    config = load_firmware_config(None)
    tc = dataclasses.replace(config.telemetry, enabled=telemetry, folder=str(folder),
                             live_socket=str(sock) if sock else "", robot_id="bench")
    config = dataclasses.replace(config, telemetry=tc)
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    fw.run(duration_s=seconds)
    io.shutdown()
    return fw


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--segments", type=int, default=3)
    p.add_argument("--soak", type=float, default=60.0)
    p.add_argument("--no-realtime", action="store_true")
    p.add_argument("--json", default=str(ROOT / "out" / "bench_live.json"))
    args = p.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_live-"))
    steps = [] if args.no_realtime else realtime.apply(load_firmware_config(None).realtime)
    fifo = any(step == "SCHED_FIFO" and ok for step, ok, _ in steps)
    sock = tmp / "live.sock"
    zport = _free_port()
    bridge = _bridge(sock, zport, tmp / "ready")
    _wait_file(tmp / "ready")
    names = ("off", "log", "on")
    sides: dict[str, dict[str, list]] = {n: {"late": [], "comp": []} for n in names}
    results: dict = {"sched_fifo": fifo, "segments": []}
    try:
        # ---- 1. on vs off, interleaved
        for k in range(args.segments):
            for side in names:
                # off: no telemetry at all; log: the MCAP log alone; on: the log, the live
                # stream and the bridge reading it
                fw = _run(args.seconds, side != "off", tmp / f"log-{k}-{side}",
                          sock if side == "on" else None)
                s = fw.summary()
                sides[side]["late"].append(fw.lateness)
                sides[side]["comp"].append(fw.compute)
                results["segments"].append({"side": side, "lateness_us": s["lateness_us"],
                                            "compute_us": s["compute_us"],
                                            "overruns": s["overruns"], "fault": s["fault"],
                                            "telemetry": s["telemetry"]})
                print(f"  segment {k} {side:4s}: lateness p99 {s['lateness_us']['p99']:7.1f} "
                      f"µs, compute p50 {s['compute_us']['p50']:6.1f} µs, overruns "
                      f"{s['overruns']}" + (f", live sent {s['telemetry']['live']['sent']} "
                                            f"dropped {s['telemetry']['live']['dropped']}"
                                            if side == "on" else ""))

        agg = {side: {"lateness_p99_us": merge(d["late"]).percentile(0.99),
                      "compute_p50_us": merge(d["comp"]).percentile(0.5)}
               for side, d in sides.items()}
        off, on = agg["off"], agg["on"]
        checks = []
        for name in ("lateness_p99_us", "compute_p50_us"):
            delta = on[name] - off[name]
            # the target: within 10 % and at most 5 µs more
            good = on[name] <= 1.10 * off[name] and delta <= 5.0
            checks.append((f"{name}: on {on[name]:.1f} vs off {off[name]:.1f} "
                           f"({delta:+.1f} µs, ×{on[name] / max(off[name], 1e-9):.3f}) within "
                           "10 % and + ≤ 5 µs", good))
        results["on"], results["off"] = on, off

        # ---- 2. the soak: throughput and losses through the bridge
        counters = []
        ready = _wait_file(tmp / "ready")
        counters.append(subprocess.Popen(
            preexec_fn=_as_the_unit_runs_it, args=[
                sys.executable, str(ROOT / "benchmarks" / "live_counter.py"), "ws", "127.0.0.1",
             str(ready["port"]), str(args.soak - 4)], env=ENV, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True))
        counters.append(subprocess.Popen(
            preexec_fn=_as_the_unit_runs_it, args=[
                sys.executable, str(ROOT / "benchmarks" / "live_counter.py"), "zenoh",
             f"tcp/127.0.0.1:{zport}", "bench", str(args.soak - 4)], env=ENV,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        fw = _run(args.soak, True, tmp / "soak", sock)
        s = fw.summary()
        columns, data, _ = read_log(tmp / "soak")
        t = data[:, columns.index("t_s")]
        for name, proc in zip(("foxglove", "zenoh"), counters, strict=True):
            out, err = proc.communicate(timeout=60)
            try:
                got = json.loads(out.strip().splitlines()[-1])
            except (ValueError, IndexError):
                print(f"  {name} counter failed: {err[-400:]}")
                checks.append((f"{name} subscriber ran", False))
                continue
            first, last = got["first_t_s"], got["last_t_s"]
            expected = int(np.count_nonzero((t >= first) & (t <= last))) if first else 0
            span = (last - first) if first else 0.0
            lost = expected - got["count"]
            rate = got["count"] / span if span else 0.0
            results[name] = {**got, "expected": expected, "lost": lost, "span_s": span,
                             "records_per_s": rate}
            print(f"  {name}: {got['count']} records over {span:.1f} s ({rate:.0f}/s), "
                  f"lost {lost}, out of order {got['out_of_order']}")
            checks.append((f"{name}: 0 records lost over {span:.0f} s ({lost})",
                           lost == 0 and got["out_of_order"] == 0 and span >= args.soak - 10))
        live = s["telemetry"]["live"]
        results["soak"] = {"cycles": s["cycles"], "live": live, "fault": s["fault"],
                           "lateness_us": s["lateness_us"]}
        checks.append((f"the firmware dropped nothing for the bridge ({live['dropped']})",
                       live["dropped"] == 0))
    finally:
        bridge.terminate()
        try:
            bout, _ = bridge.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            bridge.kill()
            bout = ""
        realtime.undo_gc()
    print(f"\n{args.segments} × ({args.seconds:g} s off, {args.seconds:g} s on) at 1 kHz, "
          f"SCHED_FIFO {'on' if fifo else 'off'}; soak {args.soak:g} s; bridge: {bout.strip()}")
    ok = True
    for text, good in checks:
        print(f"  target: {text}: {'PASS' if good else 'FAIL'}")
        ok &= good
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(results, indent=2, default=str))
    print(f"written {args.json}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
