"""Allocation benchmark: ours vs scipy lsq_linear (bvls), OSQP (warm-started) and a naive
numpy version, on the same problems, side by side from one run.

Each call is timed on its own with ``time.perf_counter_ns``; the table gives the median and
the 99th percentile in µs and the ratios to ours. What is timed:

* ours: the whole ``BrakeAllocator.allocate`` call, including A(φ) from the pivot angles;
* naive: the whole numpy function (it builds A, W, H and solves on every call);
* lsq_linear and OSQP, each twice: the *full call* from (φ, F_d) to τ — A(φ), the weighted
  matrices, the solve: the same work ours does — and the *solve only*, matrices prepared
  outside the timer. OSQP is set up once and warm-started: ``update(Px, q, l, u)`` +
  ``solve`` (eps 1e-6, no polishing: its fast setting, less exact than ours).

Targets (issue #2): ours ≤ 5 µs median for 2 casters and ≥ 15× faster than OSQP (full call); ≤ 40 µs
median for 4 casters. Timing on a shared machine is noisy: compare the ratios of one run.

Usage: python benchmarks/bench_allocation.py [--problems N] [--json FILE]
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT))

import reference_solvers as ref  # noqa: E402
from control import BrakeAllocator, RobotParameters, feasible_box, paper_robot  # noqa: E402


def four_caster_robot() -> RobotParameters:
    t = paper_robot().to_table()
    t["name"] = "four-caster"
    t["caster_pivots_m"] = [[0.0, 0.2], [0.0, -0.2], [-0.4, 0.2], [-0.4, -0.2]]
    return RobotParameters.from_table(t)


def make_problems(params, count, rng):
    """Random pivot angles and motions; F_d half feasible (A·τ₀), half arbitrary."""
    n = params.caster_count
    problems = []
    for k in range(count):
        phis = list(rng.uniform(-math.pi, math.pi, n))
        signs = [int(s) for s in rng.choice([-1, 0, 1, 1, 1], n)]
        lo, hi = [0.0] * n, [0.0] * n
        feasible_box(signs, params.brake_max_torque_nm, params.brake_residual_torque_nm, lo, hi)
        if k % 2 == 0:
            f, m = ref.force_matrix(params, phis) @ rng.uniform(lo, hi)
        else:
            f, m = rng.uniform(-80, 80), rng.uniform(-30, 30)
        problems.append((phis, signs, lo, hi, float(f), float(m)))
    return problems


def time_calls(fn, items, repeats):
    """Per-call times in µs (each item called ``repeats`` times, interleaved)."""
    samples = []
    clock = time.perf_counter_ns
    for _ in range(repeats):
        for item in items:
            t0 = clock()
            fn(item)
            samples.append((clock() - t0) / 1000.0)
    return samples


def summary(samples):
    ordered = sorted(samples)
    return statistics.median(ordered), ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]


def bench_robot(params, count, repeats, rng):
    problems = make_problems(params, count, rng)
    n = params.caster_count
    ours = BrakeAllocator(params)
    weight = ours.weight
    results = {}
    gc.collect()
    gc.disable()
    try:
        results["ours"] = time_calls(lambda p: ours.allocate(p[0], p[1], p[4], p[5]), problems,
                                     repeats)

        # The reference solvers are timed twice: the full call from (φ, F_d) to τ, the same
        # work ours does (A(φ), the QP's matrices, the solve), and the solver call alone.
        import osqp
        import scipy.sparse as sp
        from scipy.optimize import lsq_linear
        U = ref.weight_factor(weight)

        def build(p):
            G = U @ ref.force_matrix(params, p[0])
            return G, U @ np.array([p[4], p[5]])

        prepared = [(*build(p), np.array(p[2]), np.array(p[3])) for p in problems]
        fewer = max(1, repeats // 10)
        results["lsq_linear full call"] = time_calls(
            lambda p: lsq_linear(*build(p), bounds=(np.array(p[2]), np.array(p[3])),
                                 method="bvls"), problems, fewer)
        results["lsq_linear solve only"] = time_calls(
            lambda p: lsq_linear(p[0], p[1], bounds=(p[2], p[3]), method="bvls"),
            prepared, fewer)

        P0 = sp.csc_matrix(np.triu(np.ones((n, n))))
        solver = osqp.OSQP()
        solver.setup(P=P0, q=np.zeros(n), A=sp.eye(n, format="csc"), l=-np.ones(n),
                     u=np.ones(n), verbose=False, eps_abs=1e-6, eps_rel=1e-6,
                     warm_starting=True, polishing=False)

        def osqp_full(p):
            G, g = build(p)
            H = 2.0 * G.T @ G + 1e-12 * np.eye(n)
            # csc of the upper triangle stores column by column: (0,0), (0,1), (1,1), ...
            solver.update(Px=H.T[np.tril_indices(n)], q=-2.0 * G.T @ g,
                          l=np.array(p[2]), u=np.array(p[3]))
            return solver.solve(raise_error=False)

        qp = []
        for G, g, lo, hi in prepared:
            H = 2.0 * G.T @ G + 1e-12 * np.eye(n)
            qp.append((H.T[np.tril_indices(n)].copy(), -2.0 * G.T @ g, lo, hi))

        def osqp_solve(p):
            solver.update(Px=p[0], q=p[1], l=p[2], u=p[3])
            return solver.solve(raise_error=False)

        results["OSQP full call"] = time_calls(osqp_full, problems, fewer)
        results["OSQP solve only"] = time_calls(osqp_solve, qp, fewer)

        if n == 2:
            results["naive numpy"] = time_calls(
                lambda p: ref.naive_allocate(params, weight, 0.0, p[0], p[2], p[3], p[4], p[5]),
                problems, max(1, repeats // 5))
    finally:
        gc.enable()
    return results


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--problems", type=int, default=2000, help="problems per robot")
    parser.add_argument("--repeats", type=int, default=20, help="passes over the problems (ours)")
    parser.add_argument("--json", default=str(ROOT / "out" / "bench_allocation.json"))
    args = parser.parse_args(argv)
    rng = np.random.default_rng(20261213)
    report = {}
    ok = True
    for params, target in ((paper_robot(), 5.0), (four_caster_robot(), 40.0)):
        results = bench_robot(params, args.problems, args.repeats, rng)
        base_median, _ = summary(results["ours"])
        print(f"\n{params.name}: {params.caster_count} casters, {args.problems} problems")
        print(f"  {'solver':20s} {'median µs':>10s} {'p99 µs':>10s} {'× ours (median)':>16s}")
        rows = {}
        for name, samples in results.items():
            med, p99 = summary(samples)
            rows[name] = {"median_us": med, "p99_us": p99, "ratio_to_ours": med / base_median,
                          "calls": len(samples)}
            print(f"  {name:20s} {med:10.2f} {p99:10.2f} {med / base_median:16.1f}")
        report[params.name] = rows
        speed_ok = base_median <= target
        print(f"  target: ours median ≤ {target:g} µs: {'PASS' if speed_ok else 'FAIL'}"
              f" ({base_median:.2f} µs)")
        ok &= speed_ok
        if params.caster_count == 2:
            ratio = rows["OSQP full call"]["median_us"] / base_median
            ratio_ok = ratio >= 15.0
            print(f"  target: ≥ 15× faster than OSQP (full call): {'PASS' if ratio_ok else 'FAIL'}"
                  f" ({ratio:.1f}×; OSQP's solve alone: "
                  f"{rows['OSQP solve only']['median_us'] / base_median:.1f}×)")
            ok &= ratio_ok
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=2))
    print(f"\nwritten {args.json}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
