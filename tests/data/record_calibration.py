"""Record raw calibration data from one simulated commissioning run (seeded random truth)
into ``calibration_run.json``, with the truth, for the pure-function tests in
``tests/test_calibration.py``. Run from the repository root:
``python tests/data/record_calibration.py``."""

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from control import paper_robot  # noqa: E402
from firmware_py.calibration import CalibrationSession, SessionSettings  # noqa: E402
from hal.registry import create_io  # noqa: E402
from tools.calibrate import SIM_PEOPLE, random_truth  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    params = paper_robot()
    truth = random_truth(args.seed, 2)
    out = {"seed": args.seed, "truth": truth}

    def session(step, settings, **sim):
        options = {**truth, "start_pivot_deg": [30.0, -40.0], **sim,
                   "person": {"behaviour": "script", "max_force_n": 150.0,
                              "max_moment_nm": 20.0, "phases": SIM_PEOPLE[step]}}
        io = create_io("sim", params, options)
        s = CalibrationSession(io, params, settings)
        s.open()
        return io, s
    base = SessionSettings((-0.3, 0.0), 0.0, (0.0,) * 6, (0, 0))
    io, s = session("ft-bias", base)
    bias = s.measure_ft_bias().bias
    out["ft_samples"] = s.recorded["ft_samples"][::10]          # every 10th: 200 samples
    io.shutdown()
    io, s = session("pivot-zero", base)
    zero = s.measure_pivot_zero().zero_counts
    out["pivot_push"] = {k: v[::20] for k, v in s.recorded.items()}
    io.shutdown()
    settings = SessionSettings((-0.3, 0.0), 0.0, bias, zero)
    io, s = session("brake-curve", settings)
    s.measure_brake_curve()
    out["brake_curve"] = s.recorded
    io.shutdown()
    path = Path(__file__).with_name("calibration_run.json")
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
