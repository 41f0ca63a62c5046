"""A sweep's figures (:func:`firmware_py.sweep.run_sweep`): a histogram of each judged
measure with its limit, and a success map over the two most influential parameters
(:func:`firmware_py.sweep.influence`): every run a dot (success / failure), on a grid of
binned success rates. matplotlib (Agg) is imported only here."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .figures import save_figure
from .sweep import RANGES, numeric_parameters

#: the limit drawn on each measure's histogram
LIMITS = {"lateral_rms_m": 0.03, "lateral_max_m": 0.08, "min_clearance_m": 0.0,
          "let_go_stop_distance_m": 0.3, "let_go_creep_m": 0.01}
HISTOGRAMS = {"path": ("lateral_rms_m", "lateral_max_m"),
              "avoid": ("min_clearance_m", "ended_at_s"),
              "slope": ("let_go_stop_distance_m", "let_go_creep_m")}


def write_sweep_figures(family: str, runs: Sequence[dict[str, Any]], summary: dict[str, Any],
                        out: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    names = HISTOGRAMS[family]
    fig, axes = plt.subplots(1, len(names), figsize=(5.0 * len(names), 3.6))
    for ax, name in zip(np.atleast_1d(axes), names, strict=True):
        values = [r["measures"].get(name, r["metrics"].get(name)) for r in runs]
        finite = [v for v in values if v is not None and math.isfinite(v)]
        missing = len(values) - len(finite)
        if finite:
            ax.hist(finite, bins=min(40, max(5, len(finite) // 5)), color="#4477aa")
        if name in LIMITS:
            ax.axvline(LIMITS[name], color="#cc3311", lw=1.5, ls="--", label="limit")
            ax.legend(loc="upper right", fontsize=8)
        ax.set_xlabel(name + (f"  ({missing} runs: none)" if missing else ""))
        ax.set_ylabel("runs")
    rate = summary["success_rate"]
    lo, hi = summary["success_ci95"]
    fig.suptitle(f"{family}: {summary['succeeded']}/{summary['runs']} succeeded "
                 f"({100 * (rate or 0):.1f} %, 95 % CI {100 * lo:.1f}–{100 * hi:.1f} %)",
                 fontsize=10)
    written.append(save_figure(plt, fig, out / "histograms.png", dpi=110))

    top = [name for name, _ in summary.get("influence", [])][:2]
    if len(top) == 2:
        written.append(_success_map(plt, family, runs, top, out))
    return written


def _success_map(plt: Any, family: str, runs: Sequence[dict[str, Any]], axes_names: list[str],
                 out: Path) -> Path:
    xname, yname = axes_names
    xs = np.array([numeric_parameters(r)[xname] for r in runs])
    ys = np.array([numeric_parameters(r)[yname] for r in runs])
    ok = np.array([bool(r["success"]) for r in runs])
    fig, ax = plt.subplots(figsize=(6.4, 5.0))
    bins = 6
    xr = _range(xname, xs)
    yr = _range(yname, ys)
    xe = np.linspace(xr[0], xr[1], bins + 1)
    ye = np.linspace(yr[0], yr[1], bins + 1)
    total, _, _ = np.histogram2d(xs, ys, bins=(xe, ye))
    good, _, _ = np.histogram2d(xs[ok], ys[ok], bins=(xe, ye))
    with np.errstate(invalid="ignore", divide="ignore"):
        share = np.where(total > 0, good / total, np.nan)
    mesh = ax.pcolormesh(xe, ye, share.T, cmap="RdYlGn", vmin=0.0, vmax=1.0, alpha=0.55,
                         shading="flat")
    fig.colorbar(mesh, ax=ax, label="success rate in the cell")
    ax.scatter(xs[ok], ys[ok], s=10, c="#117733", label="success", edgecolors="none")
    ax.scatter(xs[~ok], ys[~ok], s=22, c="#cc3311", marker="x", label="failure")
    ax.set_xlabel(_label(xname))
    ax.set_ylabel(_label(yname))
    ax.set_title(f"{family}: success over the two most influential ranges", fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    return save_figure(plt, fig, out / "success_map.png", dpi=110)


def _range(name: str, values: np.ndarray) -> tuple[float, float]:
    r = RANGES.get(name)
    if r is not None and r.high > r.low:
        return (r.low, r.high)
    low, high = float(values.min()), float(values.max())
    return (low, high if high > low else low + 1.0)


def _label(name: str) -> str:
    r = RANGES.get(name)
    return f"{name} ({r.unit})" if r is not None and r.unit else name
