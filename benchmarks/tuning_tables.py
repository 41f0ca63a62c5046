"""The tuning tables of docs/tuning.md, measured through the firmware on the simulated robot:
path gains (eq. 21's K_p, K_d; the moment-first law's bandwidth) → true lateral RMS, and the
avoidance gain k × inflation → outcome.

Usage: python benchmarks/tuning_tables.py   (about a minute; prints Markdown tables)
"""

from __future__ import annotations

import sys
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware_py.simulation import run_scenario  # noqa: E402
from tools.sim import prepare  # noqa: E402


def run(name: str, *sets: str) -> dict:
    args = types.SimpleNamespace(scenario=name, config=None, seed=None, set=list(sets),
                                 no_brakes=False)
    return run_scenario(prepare(args)).metrics


def main() -> int:
    print("| K_p / K_d | lateral RMS / max |\n|---|---|")
    for kp, kd in ((1000, 400), (2000, 600), (3000, 800), (4000, 1000), (3000, 2000)):
        m = run("path", "controller.path.form=pd", f"controller.path.kp_n_per_m={kp}",
                f"controller.path.kd_n_s_per_m={kd}")
        print(f"| {kp} / {kd} | {m['lateral_rms_m'] * 100:.1f} / "
              f"{m['lateral_max_m'] * 100:.1f} cm |")
    print("\n| moment-first ω (ζ = 1) | lateral RMS / max |\n|---|---|")
    for omega in (2.0, 3.0, 4.0, 5.0):
        m = run("path", "controller.path.form=moment_first",
                f"controller.path.bandwidth_rad_s={omega}")
        print(f"| {omega:g} rad/s | {m['lateral_rms_m'] * 100:.1f} / "
              f"{m['lateral_max_m'] * 100:.1f} cm |")
    print("\n| k | inflation 0 (the paper's ρ) | inflation 0.3 m |\n|---|---|---|")
    for k in (8, 12, 14, 16, 20, 24):
        cells = []
        for inflation in (0.0, 0.3):
            m = run("avoid", f"controller.avoid.gain={k}",
                    f"controller.avoid.inflation_m={inflation}", "scenario.duration_s=30")
            end = m["ended_by"]
            t = m["ended_at_s"]
            outcome = {"goal": f"**goal** at {t:.1f} s", "stopped": "stopped by the stop rule",
                       "collision": "**collision**"}.get(end, "stalled (no goal in 30 s)")
            cells.append(f"{m['min_clearance_m']:.3f} m, {outcome}")
        print(f"| {k} | {cells[0]} | {cells[1]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
