"""``casterbrake plot LOG``: the figures of ``casterbrake sim`` from a firmware telemetry log.

A run's MCAP log: one segment file, a run's folder of segments, or a telemetry folder (its
newest run) as ``casterbrake run`` writes it; or the ``telemetry.mcap`` of ``casterbrake
sim``. The
robot, the control law and the world (for the path and obstacles in the figures) come from
the firmware config the log was recorded with (``--config``, default the shipped one). The
log has no ground truth, so the figures show the controller's estimates.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from control.config import ConfigError, check_output_folder
from firmware_py.config import load_firmware_config
from firmware_py.controller import Mode
from firmware_py.figures import write_figures
from firmware_py.simulation import RunResult
from firmware_py.telemetry import read_log


def add_arguments(p) -> None:
    p.add_argument("log", help="MCAP log: a file, a run folder, or the telemetry folder "
                               "(its newest run)")
    p.add_argument("--config", default=None, help="firmware config the log was recorded with")
    p.add_argument("--out", default=None, help="where to write the PNGs (default: the log folder)")


def main(args) -> int:
    try:
        columns, data, meta = read_log(args.log)
        folder = Path(meta["folder"])
    except (OSError, ValueError, KeyError) as exc:
        raise ConfigError(str(args.log), None, f"not a telemetry log: an MCAP file, a run "
                                              f"folder (casterbrake-*.mcap) or a folder of "
                                              f"runs is needed ({exc})",
                          source="plot") from None
    if data.shape[0] == 0:
        raise ConfigError(str(folder), None, "the log holds no records", source="plot")
    config = load_firmware_config(args.config)
    col = {c: k for k, c in enumerate(columns)}
    clearance = data[:, col["clearance_m"]] if "clearance_m" in col else np.array([np.inf])
    finite = clearance[np.isfinite(clearance)]
    metrics = {"min_clearance_m": round(float(finite.min()), 4) if finite.size else None,
               "collided": "n/a (log)", "reached_goal": "n/a (log)", "ended_by": "log"}
    result = RunResult(config.scenario, columns, data, metrics)
    out = check_output_folder(args.out, "--out", source="plot") if args.out else folder
    out.mkdir(parents=True, exist_ok=True)
    figures = write_figures(result, out)
    running = int(np.count_nonzero(data[:, col["mode"]] == Mode.RUNNING)) if "mode" in col else 0
    print(f"{args.log}: {data.shape[0]} records ({running} running) at "
          f"{meta.get('rate_hz', '?')} Hz" + (f"; cut short ({meta['truncated']})"
                                               if meta.get("truncated") else ""))
    for skipped in meta.get("skipped", []):
        print(f"  skipped an unreadable segment: {skipped}")
    for f in figures:
        print(f"  wrote {f}")
    return 0
