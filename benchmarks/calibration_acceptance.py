"""Calibration acceptance on the simulated robot: every step (ft-bias, encoders,
pivot-zero, brake-lag, brake-curve) through the firmware on seeds of random true parameters, and the
worst errors against the truth (the table in docs/calibration.md).

Usage: python benchmarks/calibration_acceptance.py [--seeds 1-20]   (about 5 s a seed)
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from control import paper_robot  # noqa: E402
from firmware_py import calibration_store as store  # noqa: E402
from hal.sim.backend import DEFAULT_COIL_LAG_S  # noqa: E402
from tools import calibrate  # noqa: E402

P = paper_robot()
NOMINAL_GAIN = (P.brake_max_torque_nm - P.brake_residual_torque_nm) / P.brake_rated_current_a


def _args(step: str, path: Path, seed: int) -> argparse.Namespace:
    return argparse.Namespace(step=step, config=None, backend=None, file=str(path), yes=True,
                              replace=False, distance=1.0, levels=6, average=0.5, repeats=2,
                              duration=6.0, max_rms=0.05, sim_truth_seed=seed,
                              realtime=False)


def _signed(counts: int) -> int:
    return (counts + 2 ** 31) % 2 ** 32 - 2 ** 31


def one_seed(seed: int) -> dict[str, float]:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "cal.toml"
        for step in ("ft-bias", "encoders", "pivot-zero", "brake-lag", "brake-curve"):
            with contextlib.redirect_stdout(io.StringIO()):
                if calibrate.run_step(_args(step, path, seed)) != 0:
                    raise SystemExit(f"seed {seed}: {step} failed")
        cal = store.load(path)
    truth = calibrate.random_truth(seed, 2)
    bias = max(abs(g - t) for g, t in zip(cal.ft_bias[:3], truth["ft"]["bias"][:3],
                                          strict=True))
    zero = max(abs(_signed(g - t)) for g, t in zip(cal.pivot_zero_counts,
                                                  truth["encoders"]["pivot_zero_counts"],
                                                  strict=True))
    gains, residuals, hysteresis = [], [], []
    for b, brake in enumerate(cal.brakes):
        gains.append(abs(brake.gain_nm_per_a / (NOMINAL_GAIN * truth["brakes"]["gain_scale"][b])
                         - 1.0))
        residuals.append(abs(brake.residual_torque_nm
                             - truth["brakes"]["residual_torque_nm"][b]))
        hysteresis.append(abs(brake.hysteresis_nm - truth["brakes"]["hysteresis_nm"][b]))
    # the lag the step measures is the torque's behind the coil's current plus the coil's
    # own (the simulator's default 5 ms): what the stop rule plans with
    lag = 0.0
    for v, torque_lag in zip(cal.brake_lag_s, truth["brakes"]["torque_lag_s"], strict=True):
        # the tests' bound, 5 % and 4 ms: the coil is a second lag in series, which a
        # first-order fit reads a few ms long; the figure is how much of it the worst used
        true_lag = torque_lag + DEFAULT_COIL_LAG_S
        lag = max(lag, abs(v - true_lag) / (0.05 * true_lag + 0.004))
    return {"bias_n": bias, "pivot_zero_counts": zero, "gain": max(gains),
            "residual_nm": max(residuals), "hysteresis_nm": max(hysteresis), "lag": lag}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", default="1-20", help="a range, e.g. 1-20")
    args = parser.parse_args(argv)
    first, _, last = args.seeds.partition("-")
    seeds = range(int(first), int(last or first) + 1)
    worst: dict[str, float] = {}
    start = time.perf_counter()
    for seed in seeds:
        row = one_seed(seed)
        for k, v in row.items():
            worst[k] = max(worst.get(k, 0.0), v)
    wall = time.perf_counter() - start
    print(f"worst of seeds {seeds.start}–{seeds.stop - 1} ({wall / len(seeds):.1f} s wall a seed):")
    print(f"  F/T force bias {worst['bias_n']:.3f} N (required 0.05 N)")
    print(f"  pivot zero {worst['pivot_zero_counts'] * 360 / 10000:.2f}° "
          f"({worst['pivot_zero_counts']:.0f} counts; required 0.5°)")
    print(f"  brake gain {worst['gain'] * 100:.2f} % (required 3 %)")
    print(f"  residual torque {worst['residual_nm']:.3f} N·m (required 0.02 N·m)")
    print(f"  hysteresis {worst['hysteresis_nm']:.3f} N·m")
    print(f"  brake lag {worst['lag']:.2f} of its bound, 5 % + 4 ms of the true lag (required ≤ 1)")
    ok = (worst["bias_n"] < 0.05 and worst["pivot_zero_counts"] * 360 / 10000 < 0.5
          and worst["gain"] < 0.03 and worst["residual_nm"] < 0.02 and worst["lag"] <= 1.0)
    print("PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
