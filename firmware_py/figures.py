"""The paper's figure layouts from a run's record (``casterbrake sim``) or a firmware log
(``casterbrake plot``): Fig. 11 (a)–(g) for the path law, Fig. 14 (a) for obstacles, and the
feasible (f, n) set with F_d and F_w at a few instants (Fig. 7–9). matplotlib (Agg) is
imported only when a figure is drawn."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from control import force_map
from control.brakes import feasible_box
from control.laws import path_reference

from .controller import Mode


def save_figure(plt: Any, fig: Any, target: Path, dpi: int = 90) -> Path:
    """Lay out, write and close one matplotlib figure; returns where it went."""
    fig.tight_layout()
    fig.savefig(target, dpi=dpi)
    plt.close(fig)
    return target


def write_figures(result: Any, path: Path, instants: int = 4) -> list[Path]:
    """Draw the paper's figure layouts from the telemetry (matplotlib, Agg)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    sc = result.scenario
    params = sc.params
    n = params.caster_count
    col = {c: k for k, c in enumerate(result.columns)}
    # A firmware log has no ground truth: draw its estimates where the sim had the truth.
    fallback = {"true_p_x_m": "p_x_m", "true_p_y_m": "p_y_m", "true_x_m": "x_m",
                "true_y_m": "y_m", "true_heading_rad": "heading_rad",
                "true_brake_force_n": "achieved_force_n",
                "true_brake_moment_nm": "achieved_moment_nm"}
    fallback.update({f"true_pivot_rad_{i}": f"pivot_rad_{i}" for i in range(n)})
    truth = "true_p_x_m" in col
    for key, estimate in fallback.items():
        if key not in col and estimate in col:
            col[key] = col[estimate]
    tag = "true" if truth else "estimated"
    d = result.telemetry
    t = d[:, col["t_s"]]
    out: list[Path] = []
    title = f"{sc.name}: {sc.description}" + (
        "" if sc.controller.brakes_enabled else " — BRAKES DISABLED")

    def path_axes(ax):
        ax.plot(d[:, col["true_p_x_m"]], d[:, col["true_p_y_m"]], label=f"P ({tag})", lw=1.5)
        ax.plot(d[:, col["p_x_m"]], d[:, col["p_y_m"]], "--", label="P (odometry)", lw=0.8)
        step = max(1, len(t) // 25)
        for k in range(0, len(t), step):
            a = d[k, col["true_heading_rad"]]
            ax.arrow(d[k, col["true_p_x_m"]], d[k, col["true_p_y_m"]], 0.15 * math.cos(a),
                     0.15 * math.sin(a), head_width=0.03, color="0.4", lw=0.5)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, lw=0.3)

    if sc.controller.law == "path":
        cfg = sc.controller.path
        fig, axes = plt.subplots(4, 2, figsize=(12, 13))
        ax = axes[0, 0]
        xs = np.linspace(min(d[:, col["true_p_x_m"]].min(), 0), d[:, col["true_p_x_m"]].max(), 400)
        ax.plot(xs, [path_reference(x, 0, cfg.period_m, cfg.amplitude_m)[0] for x in xs], "k:",
                label="desired path (eq. 19)")
        path_axes(ax)
        ax.legend(fontsize=7)
        ax.set_title("(a) path of the robot (P) and heading")
        ax = axes[0, 1]
        ax.plot(t, d[:, col["true_p_y_m"]], label="y of P")
        ydes = [path_reference(x, 0, cfg.period_m, cfg.amplitude_m)[0]
                for x in d[:, col["true_p_x_m"]]]
        ax.plot(t, ydes, "k:", label="y_des")
        ax.set_title("(b) position y")
        ax.legend(fontsize=7)
        ax = axes[1, 0]
        dt = np.gradient(t)
        ax.plot(t, np.gradient(d[:, col["true_p_y_m"]]) / np.where(dt > 0, dt, 1), lw=0.8)
        ax.set_title("(c) velocity ẏ of P [m/s]")
        ax = axes[1, 1]
        ax.plot(t, np.degrees(d[:, col["true_heading_rad"]]))
        ax.set_title("(d) orientation α [deg]")
        ax = axes[2, 0]
        for i in range(n):
            ax.plot(t, np.degrees(d[:, col[f"true_pivot_rad_{i}"]]), label=f"caster {i + 1}")
        ax.legend(fontsize=7)
        ax.set_title("(e) pivot angles φ [deg]")
        ax = axes[2, 1]
        ax.plot(t, d[:, col["desired_force_n"]], lw=0.6, label="F_d")
        ax.plot(t, d[:, col["achieved_force_n"]], lw=0.8, label="F_w (allocated)")
        ax.plot(t, d[:, col["true_brake_force_n"]], lw=0.8, label=f"brake force ({tag})")
        ax.set_ylim(-100, 60)
        ax.legend(fontsize=7)
        ax.set_title("(f) control input f_b [N]")
        ax = axes[3, 0]
        ax.plot(t, d[:, col["desired_moment_nm"]], lw=0.6, label="F_d")
        ax.plot(t, d[:, col["achieved_moment_nm"]], lw=0.8, label="F_w (allocated)")
        ax.plot(t, d[:, col["true_brake_moment_nm"]], lw=0.8, label=f"brake moment ({tag})")
        ax.set_ylim(-30, 30)
        ax.legend(fontsize=7)
        ax.set_title("(g) control input n_b [N·m]")
        ax = axes[3, 1]
        for i in range(n):
            ax.plot(t, d[:, col[f"current_a_{i}"]], lw=0.6, label=f"brake {i + 1}")
        ax.legend(fontsize=7)
        ax.set_title("brake currents [A]")
        for a in axes.flat[1:]:
            a.set_xlabel("t [s]")
            a.grid(True, lw=0.3)
        fig.suptitle(title, fontsize=10)
        out.append(save_figure(plt, fig, path / "fig11_path.png"))

    if sc.controller.obstacles:
        fig, ax = plt.subplots(figsize=(11, 5))
        for ox, oy, r in sc.controller.obstacles:
            ax.add_patch(Circle((ox, oy), r, color="tab:red", alpha=0.5))
        x0, x1, y0, y1 = sc.controller.footprint_m
        step = max(1, len(t) // 12)
        for k in list(range(0, len(t), step)) + [len(t) - 1]:
            a = d[k, col["true_heading_rad"]]
            c, s = math.cos(a), math.sin(a)
            ox, oy = d[k, col["true_x_m"]], d[k, col["true_y_m"]]
            corners = [(ox + c * bx - s * by, oy + s * bx + c * by)
                       for bx, by in ((x0, y0), (x1, y0), (x1, y1), (x0, y1))]
            ax.add_patch(Polygon(corners, fill=False, lw=0.5, color="0.5"))
        path_axes(ax)
        goal = sc.backend_options.get("person", {}).get("goal_m")
        if goal:
            ax.plot(*goal, "g*", ms=12, label="goal")
        ax.legend(fontsize=7, loc="upper left")
        m = result.metrics
        av = sc.controller.avoid
        law = (f"k = {av.gain:g}, ρ0 = {av.influence_m:g} m, inflation {av.inflation_m:g} m, "
               f"stop rule {'on' if av.stop_rule else 'off'}; " if sc.controller.law == "avoid"
               else "")
        ax.set_title(f"(Fig. 14a) {title}\n{law}min clearance {m['min_clearance_m']} m, "
                     f"collided {m['collided']}, goal {m['reached_goal']}, "
                     f"ended by {m['ended_by']}",
                     fontsize=9)
        out.append(save_figure(plt, fig, path / "fig14_avoid.png"))

    # Fig. 7–9: the feasible (f, n) set at a few instants, with F_d and F_w
    running = np.nonzero(d[:, col["mode"]] == Mode.RUNNING)[0]
    if running.size:
        picks = running[np.linspace(running.size // 8, running.size - 1, instants).astype(int)]
        fig, axes = plt.subplots(1, instants, figsize=(4 * instants, 4))
        for ax, k in zip(np.atleast_1d(axes), picks, strict=True):
            phis = [d[k, col[f"pivot_rad_{i}"]] for i in range(n)]
            signs = [int(d[k, col[f"motion_sign_{i}"]]) for i in range(n)]
            lo, hi = [0.0] * n, [0.0] * n
            feasible_box(signs, params.brake_max_torque_nm, params.brake_residual_torque_nm, lo, hi)
            corners = zonotope_vertices(force_map(params, phis), lo, hi)
            ax.add_patch(Polygon(corners, alpha=0.3, label="feasible F_b"))
            ax.plot(d[k, col["desired_force_n"]], d[k, col["desired_moment_nm"]], "rx", ms=9,
                    label="F_d")
            ax.plot(d[k, col["achieved_force_n"]], d[k, col["achieved_moment_nm"]], "ko", ms=5,
                    label="F_w")
            fs = [c[0] for c in corners] + [float(d[k, col["desired_force_n"]]), 0.0]
            ms = [c[1] for c in corners] + [float(d[k, col["desired_moment_nm"]]), 0.0]
            ax.set_xlim(min(fs) - 5, max(fs) + 5)
            ax.set_ylim(min(ms) - 2, max(ms) + 2)
            ax.axhline(0, color="0.7", lw=0.5)
            ax.axvline(0, color="0.7", lw=0.5)
            ax.set_xlabel("f [N]")
            ax.set_ylabel("n [N·m]")
            ax.set_title(f"t = {d[k, col['t_s']]:.2f} s, signs {signs}", fontsize=9)
            ax.legend(fontsize=7)
        fig.suptitle(f"{sc.name}: feasible braking force/moment and the allocation (Fig. 7–9)",
                     fontsize=10)
        out.append(save_figure(plt, fig, path / "feasible_set.png"))
    return out


def zonotope_vertices(a_rows, lo, hi) -> list[tuple[float, float]]:
    """Corners of {A·τ : lo ≤ τ ≤ hi} (a parallelogram for 2 casters), in order."""
    n = len(lo)
    centre = [sum(a_rows[r][i] * 0.5 * (lo[i] + hi[i]) for i in range(n)) for r in range(2)]
    gens = []
    for i in range(n):
        h = 0.5 * (hi[i] - lo[i])
        g = (a_rows[0][i] * h, a_rows[1][i] * h)
        if g[1] < 0 or (g[1] == 0 and g[0] < 0):
            g = (-g[0], -g[1])
        gens.append(g)
    gens.sort(key=lambda g: math.atan2(g[1], g[0]))
    start = (centre[0] - sum(g[0] for g in gens), centre[1] - sum(g[1] for g in gens))
    pts = [start]
    x, y = start
    for g in gens + [(-g[0], -g[1]) for g in gens]:
        x, y = x + 2 * g[0], y + 2 * g[1]
        pts.append((x, y))
    return pts[:-1]
