"""Where a firmware cycle's time goes, on the sim backend (one run, ratios comparable):

* ``io.read`` (every device once, SI out of the HAL) and ``io.write`` (the setpoints);
* the controller's pure ``update(state, t)``;
* the firmware's own overhead: everything else between waking and going back to sleep
  (state machine, statistics, the telemetry row, the timing bookkeeping).

The simulated clock's ``sleep_until`` runs the physics; it is timed apart and left out.
Each part is timed by a wrapper around the call; the wrapper's own cost (measured on a
no-op, ``wrapper_us``) is taken off the overhead. Targets (issue #10): controller update
median ≤ 25 µs; firmware overhead median ≤ 10 µs.

This VM's speed drifts by 1.5× within minutes (the same code measured 18 and 26 µs a minute
apart), so the same run also times a reference kernel whose code has not changed: the
two-caster allocation on 2000 random problems, 2.79 µs median when the allocation was
benchmarked (README). The figures are printed as measured and scaled by that kernel's
slowdown ("at reference speed"); the targets are judged on the scaled figures.

Usage: python benchmarks/bench_firmware.py [--seconds S] [--json FILE]
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_py.config import parse_firmware  # noqa: E402
from firmware_py.firmware import Firmware  # noqa: E402
from hal.registry import create_io  # noqa: E402

clock_ns = time.perf_counter_ns


def summary(values: list[float]) -> dict[str, float]:
    s = sorted(values)
    return {"median": statistics.median(s), "p99": s[int(0.99 * len(s))], "mean": sum(s) / len(s)}


def wrapper_cost_us(samples: int = 20000) -> float:
    """µs one timing wrapper adds around a call (median, measured on a no-op)."""
    times: list[int] = []

    def noop(*_a: object) -> None:
        return None

    def wrapped(*a: object) -> None:
        t0 = clock_ns()
        noop(*a)
        times.append(clock_ns() - t0)
    costs = []
    for _ in range(samples):
        t0 = clock_ns()
        wrapped(1.0)
        costs.append(clock_ns() - t0)
    return (statistics.median(costs) - statistics.median(times)) / 1000


REFERENCE_ALLOCATION_US = 2.79     # README: 2-caster allocation median, measured in #2


def reference_kernel_us(count: int = 2000, repeats: int = 5) -> float:
    """Median µs of the two-caster allocation on random problems (the speed reference)."""
    import math
    import random

    from control import BrakeAllocator, paper_robot
    params = paper_robot()
    alloc = BrakeAllocator(params)
    rng = random.Random(7)
    problems = [([rng.uniform(-math.pi, math.pi) for _ in range(2)],
                 [rng.choice((-1, 0, 1, 1, 1)) for _ in range(2)],
                 rng.uniform(-80, 80), rng.uniform(-30, 30)) for _ in range(count)]
    times = []
    for _ in range(repeats):
        for phis, signs, f, m in problems:
            t0 = clock_ns()
            alloc.allocate(phis, signs, f, m)
            times.append(clock_ns() - t0)
    return statistics.median(times) / 1000


def measure(seconds: float, law: str = "path", backend: str = "sim",
            telemetry_dir: str = "out/bench_firmware") -> dict[str, object]:
    document = {"firmware": {"scenario": law}, "scenario": {"backend": backend},
                "sim": {"realtime": False},
                "telemetry": {"enabled": True, "folder": telemetry_dir}}
    config = parse_firmware(document, "bench")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    part = {"read": [0], "update": [0], "write": [0], "sleep": [0]}
    rows: dict[str, list[float]] = {"cycle": [], "read": [], "update": [], "write": [],
                                    "overhead": []}

    def timed(fn, key):
        acc = part[key]

        def call(*a):
            t0 = clock_ns()
            out = fn(*a)
            acc[0] += clock_ns() - t0
            return out
        return call
    io.read = timed(io.read, "read")                      # type: ignore[method-assign]
    io.write = timed(io.write, "write")                   # type: ignore[method-assign]
    fw.controller.update = timed(fw.controller.update, "update")  # type: ignore[method-assign]
    sleep = io.clock.sleep_until
    state = {"woke": 0}

    def sleep_until(deadline):
        t_enter = clock_ns()
        if state["woke"]:
            cycle = t_enter - state["woke"]
            r, u, w = part["read"][0], part["update"][0], part["write"][0]
            rows["cycle"].append(cycle / 1000)
            rows["read"].append(r / 1000)
            rows["update"].append(u / 1000)
            rows["write"].append(w / 1000)
            rows["overhead"].append((cycle - r - u - w) / 1000)
        sleep(deadline)
        part["read"][0] = part["update"][0] = part["write"][0] = 0
        state["woke"] = clock_ns()
    io.clock.sleep_until = sleep_until                    # type: ignore[method-assign]
    gc.disable()
    try:
        fw.run(duration_s=seconds)
    finally:
        gc.enable()
        io.shutdown()
    # only RUNNING cycles that did all three calls (not the self-test or the stop ramp)
    keep = [k for k in range(len(rows["cycle"])) if rows["update"][k] > 0]
    wrap = wrapper_cost_us()
    out = {key: summary([rows[key][k] for k in keep]) for key in rows}
    over = [rows["overhead"][k] - 3 * wrap for k in keep]
    out["overhead_net"] = summary(over)
    out["wrapper_us"] = wrap
    out["cycles"] = len(keep)
    return out


def checks_cost_us(cycles: int = 5000) -> dict[str, dict[str, float]]:
    """What the HAL's shared reads cost on top of the backend's own ``_read``: the freshness,
    plausibility and readback checks and the conversion to SI, per role (sim backend,
    median µs): each role timed as ``read(now)`` and as ``_read(sample)`` alone."""
    from control import paper_robot
    io = create_io("sim", paper_robot(), {})
    io.encoders.set_max_wheel_rate(100.0)
    io.encoders.set_max_pivot_rate(50.0)
    io.configure()
    io.activate()
    roles = {"encoders": (io.encoders, io.encoders.sample),
             "ft_sensor": (io.ft_sensor, io.ft_sensor.sample),
             "brakes": (io.brakes, io.brakes.status)}
    full: dict[str, list[int]] = {k: [] for k in roles}
    raw: dict[str, list[int]] = {k: [] for k in roles}
    for k in range(cycles):
        io.clock.sleep_until((k + 1) * 0.001)
        now = io.clock.now()
        for name, (device, sample) in roles.items():
            t0 = clock_ns()
            device._read(sample)
            t1 = clock_ns()
            device.read(now)
            t2 = clock_ns()
            raw[name].append(t1 - t0)
            full[name].append(t2 - t1)
    io.shutdown()
    out = {}
    for name in roles:
        r, f = statistics.median(raw[name]) / 1000, statistics.median(full[name]) / 1000
        out[name] = {"backend_read_us": r, "read_us": f, "checks_us": f - r}
    return out


def _without_gc(measure):
    """``measure()`` with the garbage collector off (no collection inside a timing)."""
    gc.disable()
    try:
        return measure()
    finally:
        gc.enable()


def _median_ns(fn, calls: int = 20000) -> float:
    times = []
    for _ in range(calls):
        t0 = clock_ns()
        fn()
        times.append(clock_ns() - t0)
    return statistics.median(times)


def wire_checks_us() -> dict[str, float]:
    """The issue-#11 checks alone, median µs per cycle: the I/O node driver's per-frame E2E
    CRC and tick check (three node frames a cycle), a whole driver poll of those three
    frames from a list (no bus), and the kinematic cross-check (fit residual + filter)."""
    import can

    from control import paper_robot
    from control.kinematics import kinematic_residual
    from drivers import io_node_protocol as p
    from drivers.io_node_can import IoNodeClient
    from firmware_py.config import ControllerConfig
    from firmware_py.controller import KinematicCheck

    class ListBus:
        def __init__(self) -> None:
            self.queue: list[can.Message] = []
            self.state = can.BusState.ACTIVE

        def recv(self, timeout: float = 0.0) -> can.Message | None:
            return self.queue.pop() if self.queue else None
    bus = ListBus()
    client = IoNodeClient(bus)                       # type: ignore[arg-type]
    frames = []
    for frame_id in (p.BRAKE_STATUS_ID, p.ENCODER_PIVOTS_ID, p.ENCODER_WHEELS_ID):
        data = bytearray(8)
        frames.append(can.Message(arbitration_id=frame_id, is_extended_id=False, data=data))
    tick = [0]

    def one_poll() -> None:
        tick[0] += 1
        t = tick[0] * 0.001
        for m in frames:
            if m.arbitration_id == p.BRAKE_STATUS_ID:
                p.pack_status(m.data, 0.1, 0.1, tick[0], 0, 0, p.NODE_ACTIVE)
            else:
                p.pack_encoder(m.data, m.arbitration_id, tick[0], tick[0], tick[0], 0)
            m.timestamp = t
        bus.queue[:] = frames
        client.poll(t)
    pack = _median_ns(lambda: [p.pack_encoder(m.data, p.ENCODER_WHEELS_ID, 1, 2, 3, 0)
                               for m in frames])
    poll = _median_ns(one_poll) - pack
    data = frames[0].data
    crc = _median_ns(lambda: p.e2e_ok(p.ENCODER_WHEELS_ID, data))
    params = paper_robot()
    check = KinematicCheck(params, ControllerConfig())
    out = [0.0] * 4
    sw, sp = [0.0, 0.0], [0.0, 0.0]
    twist, piv, wheel, piv_rate = (0.3, 0.0, 0.1), [0.1, -0.1], [6.0, 6.2], [0.05, 0.04]
    kin = _median_ns(lambda: (kinematic_residual(params, twist, piv, wheel, piv_rate, out, sw,
                                                 sp), check.update(out, 0.001, wheel, 1.0)))
    return {"e2e_crc_per_frame_us": crc / 1000, "driver_poll_3_frames_us": poll / 1000,
            "kinematic_check_us": kin / 1000}


def motion_check_us() -> dict[str, float]:
    """Issue #23's motion cross-checks alone, median µs: one ``MotionCrossCheck.update`` on
    a new IMU sample (a robot moving and turning, brakes on), and the IMU role's shared
    read (age, range, frozen check) on the sim backend."""
    from control import BrakeCurve, paper_robot
    from firmware_py.config import ControllerConfig
    from firmware_py.motion_check import MotionCrossCheck
    from hal.interfaces import ImuSample
    params = paper_robot()
    curve = BrakeCurve.linear(0.04, 2.0, 0.5)
    check = MotionCrossCheck(params, ControllerConfig(), [curve, curve])
    imu = ImuSample()
    imu.new = True
    pose, twist, cur = [0.0, 0.0, 0.1], [0.5, 0.01, 0.05], [0.1, 0.05]
    step = [0]

    def one() -> None:
        k = step[0] = step[0] + 1
        t = k * 0.001
        imu.timestamp_s = t
        imu.sequence = k
        imu.gyro_z_rad_s = 0.05 + 0.001 * (k % 3)
        imu.accel_m_s2[0] = 0.02 * (k % 5)
        imu.accel_m_s2[1] = 0.025
        check.update(imu, pose, twist, t - 0.005, 30.0, cur, t)
    for _ in range(200):
        one()
    update = _median_ns(one)
    config = parse_firmware({"firmware": {"scenario": "path"}, "sim": {"realtime": False},
                             "telemetry": {"enabled": False}}, "bench")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    io.configure()
    io.activate()
    device = io.imu
    world = io.truth

    def read() -> None:
        world.imu_sequence += 1                # (a new sample each call)
        world.imu_gyro_z_rad_s += 1e-4
        device.read(world.imu_time_s)
    read_ns = _median_ns(read)
    io.shutdown()
    return {"motion_check_update_us": update / 1000, "imu_read_us": read_ns / 1000}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--json", default=str(ROOT / "out" / "bench_firmware.json"))
    args = parser.parse_args(argv)
    gc.disable()
    before = reference_kernel_us()
    gc.enable()
    report: dict[str, object] = {law: measure(args.seconds, law) for law in ("path", "avoid")}
    gc.disable()
    after = reference_kernel_us()
    gc.enable()
    slowdown = 0.5 * (before + after) / REFERENCE_ALLOCATION_US
    report["reference_kernel_us"] = [before, after]
    report["slowdown"] = slowdown
    print(f"reference kernel (2-caster allocation): {before:.2f} / {after:.2f} µs before / after "
          f"(README {REFERENCE_ALLOCATION_US} µs): this run is {slowdown:.2f}× slower")
    ok = True
    for law in ("path", "avoid"):
        r = report[law]
        u, o = r["update"], r["overhead_net"]  # type: ignore[index]
        print(f"{law}: {r['cycles']} RUNNING cycles; µs median (p99): "
              f"read {r['read']['median']:.1f} ({r['read']['p99']:.1f}), "  # type: ignore[index]
              f"update {u['median']:.1f} ({u['p99']:.1f}), "
              f"write {r['write']['median']:.1f} ({r['write']['p99']:.1f}), "  # type: ignore[index]
              f"firmware overhead {o['median']:.1f} ({o['p99']:.1f}) "
              f"[wrapper {r['wrapper_us']:.2f} µs taken off ×3]")
        su, so = u["median"] / slowdown, o["median"] / slowdown
        r["update_median_at_reference_speed_us"] = su  # type: ignore[index]
        r["overhead_median_at_reference_speed_us"] = so  # type: ignore[index]
        good_u, good_o = su <= 25.0, so <= 10.0
        ok &= good_u and good_o
        raw_u, raw_o = u["median"] <= 25.0, o["median"] <= 10.0
        print(f"  as measured: target update ≤ 25 µs: {'PASS' if raw_u else 'FAIL'}; "
              f"overhead ≤ 10 µs: {'PASS' if raw_o else 'FAIL'}")
        print(f"  at reference speed: update {su:.1f} µs, overhead {so:.1f} µs; "
              f"target update ≤ 25 µs: {'PASS' if good_u else 'FAIL'}; "
              f"overhead ≤ 10 µs: {'PASS' if good_o else 'FAIL'}")
    checks = report["checks_us"] = _without_gc(checks_cost_us)
    print("the HAL's shared checks and SI conversion per cycle (sim backend, median µs): "
          + ", ".join(f"{n} {c['checks_us']:.1f} (read {c['read_us']:.1f}, backend "
                      f"{c['backend_read_us']:.1f})" for n, c in checks.items()))
    wire = report["wire_checks_us"] = _without_gc(wire_checks_us)
    print(f"issue-#11 checks (median µs): E2E CRC {wire['e2e_crc_per_frame_us']:.2f} a frame; "
          f"a driver poll of a cycle's 3 node frames (CRC, tick, time) "
          f"{wire['driver_poll_3_frames_us']:.1f}; the kinematic cross-check "
          f"{wire['kinematic_check_us']:.2f}")
    motion = report["motion_check_us"] = _without_gc(motion_check_us)
    print(f"issue-#23 motion cross-checks (median µs): an update on a new IMU sample "
          f"{motion['motion_check_update_us']:.2f}; the IMU's read "
          f"{motion['imu_read_us']:.2f}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=2))
    print(f"written {args.json}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
