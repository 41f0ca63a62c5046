"""The allocator allocates no numpy arrays per call (tracemalloc), and leaks nothing.

Three pieces of evidence:
1. the control core runs with numpy unimportable, so no array can be created at all;
2. over many calls, traced memory does not grow (nothing per call survives it);
3. the transient memory of one call stays at the size of a few Python floats, while a
   numpy version of the same computation measured the same way needs several KiB — the
   measurement does see arrays.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap
import tracemalloc
from pathlib import Path

import reference_solvers as ref
from control import BrakeAllocator, RobotParameters, paper_robot

ROOT = Path(__file__).resolve().parents[1]


def _four_caster_robot() -> RobotParameters:
    t = paper_robot().to_table()
    t["caster_pivots_m"] = [[0, 0.2], [0, -0.2], [-0.4, 0.2], [-0.4, -0.2]]
    return RobotParameters.from_table(t)


CASES_2 = [
    ([0.1, -0.2], [1, 1], -5.0, 0.5),          # feasible, interior
    ([0.1, -0.2], [1, 1], 5.0, 2.0),           # clipped, edge
    ([math.pi / 2, math.pi / 2], [0, 0], 10.0, 0.0),   # singular set
    ([0.3, 0.1], [-1, 0], 30.0, -3.0),
    ([0.3, math.nan], [1, 1], 1.0, 0.0),       # invalid input: safe command
]
CASES_4 = [
    ([0.1, -0.2, 0.3, 0.0], [1, 1, 1, 1], -5.0, 0.5),
    ([0.1, -0.2, 0.3, 0.0], [1, 1, 1, 1], 5.0, 2.0),
    ([0.1, -0.2, 0.3, 0.0], [1, 0, 1, -1], -30.0, 10.0),
    ([0.1, -0.2, 0.3, 0.0], [1, 1, 1, 1], -60.0, 3.0),
]


def _measure(call, cases, calls: int) -> tuple[int, int]:
    """(largest transient bytes of one call, growth in bytes over all calls)."""
    for case in cases:          # warm caches, interned objects
        call(case)
    tracemalloc.start()
    try:
        start = tracemalloc.get_traced_memory()[0]
        worst = 0
        for k in range(calls):
            case = cases[k % len(cases)]
            before = tracemalloc.get_traced_memory()[0]
            tracemalloc.reset_peak()
            call(case)
            worst = max(worst, tracemalloc.get_traced_memory()[1] - before)
        growth = tracemalloc.get_traced_memory()[0] - start
    finally:
        tracemalloc.stop()
    return worst, growth


def test_control_core_runs_without_numpy():
    script = textwrap.dedent("""
        import sys
        sys.modules["numpy"] = None          # any 'import numpy' now raises ImportError
        from control import BrakeAllocator, paper_robot, RobotParameters
        a = BrakeAllocator(paper_robot())
        r = a.allocate([0.1, -0.2], [1, 1], -5.0, 0.5)
        t = paper_robot().to_table()
        t["caster_pivots_m"] = [[0, 0.2], [0, -0.2], [-0.4, 0.2]]
        b = BrakeAllocator(RobotParameters.from_table(t))
        s = b.allocate([0.1, -0.2, 0.3], [1, 1, 0], -5.0, 0.5)
        print(r.flags, s.flags)
    """)
    out = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "1"]


def test_two_caster_allocation_allocates_no_arrays():
    alloc = BrakeAllocator(paper_robot())
    worst, growth = _measure(lambda c: alloc.allocate(*c), CASES_2, 20_000)
    assert growth < 1024, f"traced memory grew by {growth} B over 20 000 calls"
    assert worst < 1024, f"one call needed {worst} B transiently"


def test_four_caster_allocation_allocates_no_arrays():
    alloc = BrakeAllocator(_four_caster_robot())
    worst, growth = _measure(lambda c: alloc.allocate(*c), CASES_4, 10_000)
    assert growth < 1024, f"traced memory grew by {growth} B over 10 000 calls"
    assert worst < 2048, f"one call needed {worst} B transiently"


def test_measurement_sees_numpy_arrays():
    """Negative control: the same computation with numpy arrays built per call."""
    params = paper_robot()
    w = ((1 / params.mass_kg, 0.0), (0.0, 1 / params.inertia_kgm2))
    lo, hi = [-2.0, -2.0], [-0.04, -0.04]
    worst, _ = _measure(
        lambda c: ref.naive_allocate(params, w, 0.0, c[0], lo, hi, c[2], c[3]), CASES_2[:4], 2_000)
    assert worst > 2048, f"naive numpy version measured only {worst} B"
