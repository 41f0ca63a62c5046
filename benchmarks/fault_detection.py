"""Each fault knob of docs/hal.md through the firmware on the simulated robot, in simulated
time: the typed error it ends in, and how long from the fault's start to FAULT (the table
in docs/testing.md and the closing note of issue #11). The knobs and their scenarios are
tests/test_fault_knobs.py's, so the figures are of exactly what the tests run.

Usage: python benchmarks/fault_detection.py   (about 30 s)
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from test_fault_knobs import KNOBS, run_knob  # noqa: E402


def main() -> int:
    print(f"{'knob':42s} {'ends in':14s} {'detected after':>14s}  {'bound':>8s}")
    for knob in sorted(KNOBS):
        _, _, error, within_s, *more = KNOBS[knob]
        start = (more[0] if more else {}).get("start", 0.5)
        fw, _, fault_t, _ = run_knob(knob)
        kind = type(fw.fault_error).__name__ if fw.fault_error is not None else "no fault"
        if fault_t is None:
            after = "—"
        elif knob.endswith(".mute"):
            after = "self-test"
        else:
            after = f"{(fault_t - start) * 1e3:.0f} ms"
        bound = f"{within_s * 1e3:.0f} ms" if within_s is not None else "—"
        print(f"{knob:42s} {kind:14s} {after:>14s}  {bound:>8s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
