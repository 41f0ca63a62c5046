"""``casterbrake sim``: run the controller against the simulated robot, faster than real time.

Writes into ``--out`` (default ``out/<scenario>``):

* ``metrics.json`` — the run's figures (keys documented in :func:`compute_metrics`);
* ``telemetry.csv`` or ``telemetry.npz`` — every cycle: time, estimated and true pose,
  pivot angles, wheel rates, F_h, F_d, F_w, torques, currents, motion signs, flags, mode;
* ``fig11_path.png`` (path scenarios, the layout of paper Fig. 11 (a)–(g)),
  ``fig14_avoid.png`` (scenarios with obstacles, Fig. 14 (a)) and ``feasible_set.png`` (the
  feasible (f, n) set with F_d and F_w at four instants, Fig. 7–9).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from control import RobotParameters, force_map
from control.brakes import feasible_box
from control.laws import path_reference
from firmware_py.config import ScenarioConfig, parse_scenario
from firmware_py.controller import MODE_FAULT, MODE_STOPPING, Controller
from hal.registry import create_io

# telemetry columns; per-caster columns get a suffix _0, _1, …
SCALAR_COLUMNS = [
    "t_s", "x_m", "y_m", "heading_rad", "true_x_m", "true_y_m", "true_heading_rad",
    "p_x_m", "p_y_m", "true_p_x_m", "true_p_y_m", "vx_m_s", "vy_m_s", "wz_rad_s",
    "true_speed_m_s", "true_turn_rate_rad_s", "human_force_n", "human_moment_nm",
    "true_person_force_n", "true_person_moment_nm", "desired_force_n", "desired_moment_nm",
    "achieved_force_n", "achieved_moment_nm", "true_brake_force_n", "true_brake_moment_nm",
    "flags", "mode", "clearance_m", "true_clearance_m", "lateral_error_m",
]
CASTER_COLUMNS = [
    "pivot_rad", "true_pivot_rad", "wheel_rate_rad_s", "true_wheel_rate_rad_s",
    "brake_torque_nm", "true_brake_torque_nm", "current_a", "motion_sign",
]
MODE_CODES = {"starting": 0, "running": 1, "stop_rule": 2, "fault": 3, "hands_off": 4}


@dataclasses.dataclass
class RunResult:
    scenario: ScenarioConfig
    columns: list[str]
    telemetry: np.ndarray          # (cycles, columns)
    metrics: dict[str, Any]


def true_lateral_error_m(point_p, path_cfg) -> float:
    """The true P's distance from the reference path (eq. 19), for metrics and checks."""
    return point_p[1] - path_reference(point_p[0], 0.0, path_cfg.period_m, path_cfg.amplitude_m)[0]


def column_names(n: int) -> list[str]:
    return SCALAR_COLUMNS + [f"{c}_{i}" for c in CASTER_COLUMNS for i in range(n)]


def run_scenario(scenario: ScenarioConfig, progress=None) -> RunResult:
    """Run one scenario to its end: duration, collision, goal reached (and stopped), or the
    robot stopped by the stop rule for a second."""
    params = scenario.params
    n = params.caster_count
    io = create_io(scenario.backend, params, scenario.backend_options)
    world = io.truth
    io.configure()
    io.activate()
    controller = Controller(params, io, scenario.controller)
    period = 1.0 / scenario.controller.rate_hz
    cycles = int(round(scenario.duration_s / period))
    columns = column_names(n)
    data = np.zeros((cycles, len(columns)))
    index = {c: k for k, c in enumerate(columns)}
    k_pivot = index["pivot_rad_0"]
    path_cfg = scenario.controller.path
    law = scenario.controller.law
    stopped_since = None
    wall_start = time.perf_counter()
    last_report = -1.0
    cycle = 0
    ended_by = "duration"
    for cycle in range(cycles):
        rep = controller.step()
        ph = world.physics
        row = data[cycle]
        tp = world.representative_point()
        row[0:31] = (
            rep.time_s, rep.pose[0], rep.pose[1], rep.pose[2], ph.x_m, ph.y_m, ph.heading_rad,
            rep.point_p[0], rep.point_p[1], tp[0], tp[1], rep.twist[0], rep.twist[1],
            rep.twist[2], ph.speed_m_s, ph.turn_rate_rad_s, rep.human_force_n,
            rep.human_moment_nm, world.person_wrench[0], world.person_wrench[2],
            rep.desired_force_n, rep.desired_moment_nm, rep.achieved_force_n,
            rep.achieved_moment_nm, ph.brake_force_n, ph.brake_moment_nm, rep.flags,
            MODE_CODES[rep.mode], rep.clearance_m, world.min_clearance_now_m,
            true_lateral_error_m(tp, path_cfg) if law == "path" else 0.0,
        )
        for i in range(n):
            row[k_pivot + i] = rep.pivot_angle_rad[i]
            row[k_pivot + n + i] = ph.pivot_angle_rad[i]
            row[k_pivot + 2 * n + i] = rep.wheel_rate_rad_s[i]
            row[k_pivot + 3 * n + i] = ph.wheel_rate_rad_s[i]
            row[k_pivot + 4 * n + i] = rep.brake_torque_nm[i]
            row[k_pivot + 5 * n + i] = ph.brake_torque_nm[i]
            row[k_pivot + 6 * n + i] = rep.current_a[i]
            row[k_pivot + 7 * n + i] = rep.motion_signs[i]
        io.clock.sleep_until((cycle + 1) * period)
        if progress is not None and rep.time_s - last_report >= 0.5:
            last_report = rep.time_s
            progress(rep.time_s, scenario.duration_s)
        if world.collided:
            ended_by = "collision"
            break
        if rep.mode == MODE_FAULT:
            ended_by = "fault"
            break
        slow = abs(ph.speed_m_s) < 0.01 and abs(ph.turn_rate_rad_s) < 0.02
        if scenario.end_at_goal and world.at_goal and slow:
            ended_by = "goal"
            break
        if rep.mode == MODE_STOPPING and slow:
            stopped_since = rep.time_s if stopped_since is None else stopped_since
            if rep.time_s - stopped_since >= 1.0:
                ended_by = "stopped"
                break
        else:
            stopped_since = None
    wall = time.perf_counter() - wall_start
    telemetry = data[: cycle + 1]
    io.deactivate()
    io.shutdown()
    metrics = compute_metrics(scenario, columns, telemetry, world, wall, ended_by,
                              controller.report)
    return RunResult(scenario, columns, telemetry, metrics)


def compute_metrics(scenario: ScenarioConfig, columns, telemetry, world, wall_s: float,
                    ended_by: str, report) -> dict[str, Any]:
    """The metrics JSON.

    * ``lateral_rms_m`` / ``lateral_max_m`` (path law): true P's distance in y from the path,
      over the part of the run after P has gone 0.5 m along x;
    * ``min_clearance_m``: smallest true distance of the footprint to an obstacle surface;
    * ``constraint_violations``: cycles in which a commanded torque broke eq. (7) against the
      *true* wheel rate (τ·ω > 0 on a wheel the controller classified as moving and that truly
      turns faster than the simulated brake's rest band) or exceeded τ_max;
    * ``infeasible_fraction``: fraction of controlled cycles whose F_d was clipped;
    * ``mean_operator_force_n``: mean magnitude of the person's true force.
    """
    params: RobotParameters = scenario.params
    n = params.caster_count
    col = {c: k for k, c in enumerate(columns)}
    t = telemetry[:, col["t_s"]]
    duration = float(t[-1] - t[0]) + 1.0 / scenario.controller.rate_hz if len(t) else 0.0
    tau = np.stack([telemetry[:, col[f"brake_torque_nm_{i}"]] for i in range(n)], axis=1)
    omega = np.stack([telemetry[:, col[f"true_wheel_rate_rad_s_{i}"]] for i in range(n)], axis=1)
    sign = np.stack([telemetry[:, col[f"motion_sign_{i}"]] for i in range(n)], axis=1)
    # A wheel slower than the simulated brake's rest band is stuck: its brake torque is a
    # static holding torque of either sign, so only truly turning wheels are judged.
    turning = np.abs(omega) > world.opts.brakes[0].rest_band_rad_s
    bad = (np.abs(tau) > params.brake_max_torque_nm * (1 + 1e-12)) | (
        (tau * omega > 0) & (sign != 0) & turning)
    violations = int(np.count_nonzero(np.any(bad, axis=1)))
    mode = telemetry[:, col["mode"]]
    controlled = mode == MODE_CODES["running"]
    clipped = (telemetry[:, col["flags"]].astype(int) & 2) != 0
    law = scenario.controller.law
    metrics: dict[str, Any] = {
        "scenario": scenario.name,
        "source": scenario.source,
        "law": law,
        "brakes_enabled": scenario.controller.brakes_enabled,
        "seed": int(scenario.backend_options.get("seed", 0)),
        "duration_s": round(duration, 6),
        "wall_s": round(wall_s, 4),
        "realtime_factor": round(duration / wall_s, 2) if wall_s > 0 else None,
        "cycles": int(len(t)),
        "ended_by": ended_by,
        "collided": bool(world.collided),
        "reached_goal": bool(world.goal_reached),
        "stopped_by_stop_rule": bool(np.any(mode == MODE_CODES["stop_rule"])),
        "min_clearance_m": (None if not world.opts.obstacles else round(float(world.min_clearance_m), 5)),
        "constraint_violations": violations,
        "infeasible_fraction": round(float(np.mean(clipped[controlled])) if controlled.any() else 0.0, 4),
        "mean_operator_force_n": round(float(np.mean(np.abs(telemetry[:, col["true_person_force_n"]]))), 3),
        "final_true_pose": [round(float(v), 4) for v in (world.physics.x_m, world.physics.y_m, world.physics.heading_rad)],
        "odometry_error_m": round(math.hypot(telemetry[-1, col["x_m"]] - telemetry[-1, col["true_x_m"]],
                                             telemetry[-1, col["y_m"]] - telemetry[-1, col["true_y_m"]]), 5),
        "brake_energy_j": round(float(world.physics.work_j), 3),
        "fault": None if report.fault is None else str(report.fault),
    }
    if law == "path":
        px = telemetry[:, col["true_p_x_m"]]
        after = px >= px[0] + 0.5
        err = telemetry[after, col["lateral_error_m"]]
        metrics["lateral_rms_m"] = round(float(np.sqrt(np.mean(err ** 2))), 5) if err.size else None
        metrics["lateral_max_m"] = round(float(np.max(np.abs(err))), 5) if err.size else None
    return metrics


# --------------------------------------------------------------------------- output


def write_telemetry(result: RunResult, path: Path, fmt: str) -> Path:
    if fmt == "npz":
        target = path / "telemetry.npz"
        np.savez_compressed(target, columns=np.array(result.columns), data=result.telemetry)
    else:
        target = path / "telemetry.csv"
        np.savetxt(target, result.telemetry, delimiter=",", header=",".join(result.columns),
                   comments="", fmt="%.9g")
    return target


def write_figures(result: RunResult, path: Path, instants: int = 4) -> list[Path]:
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
    title = f"{sc.name}: {sc.description}" + ("" if sc.controller.brakes_enabled else " — BRAKES DISABLED")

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
        ydes = [path_reference(x, 0, cfg.period_m, cfg.amplitude_m)[0] for x in d[:, col["true_p_x_m"]]]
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
        fig.tight_layout()
        target = path / "fig11_path.png"
        fig.savefig(target, dpi=90)
        plt.close(fig)
        out.append(target)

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
                     f"collided {m['collided']}, goal {m['reached_goal']}, ended by {m['ended_by']}",
                     fontsize=9)
        fig.tight_layout()
        target = path / "fig14_avoid.png"
        fig.savefig(target, dpi=90)
        plt.close(fig)
        out.append(target)

    # Fig. 7–9: the feasible (f, n) set at a few instants, with F_d and F_w
    running = np.nonzero(d[:, col["mode"]] == MODE_CODES["running"])[0]
    if running.size:
        picks = running[np.linspace(running.size // 8, running.size - 1, instants).astype(int)]
        fig, axes = plt.subplots(1, instants, figsize=(4 * instants, 4))
        for ax, k in zip(np.atleast_1d(axes), picks):
            phis = [d[k, col[f"pivot_rad_{i}"]] for i in range(n)]
            signs = [int(d[k, col[f"motion_sign_{i}"]]) for i in range(n)]
            lo, hi = [0.0] * n, [0.0] * n
            feasible_box(signs, params.brake_max_torque_nm, params.brake_residual_torque_nm, lo, hi)
            corners = zonotope_vertices(force_map(params, phis), lo, hi)
            ax.add_patch(Polygon(corners, alpha=0.3, label="feasible F_b"))
            ax.plot(d[k, col["desired_force_n"]], d[k, col["desired_moment_nm"]], "rx", ms=9, label="F_d")
            ax.plot(d[k, col["achieved_force_n"]], d[k, col["achieved_moment_nm"]], "ko", ms=5, label="F_w")
            xs = [c[0] for c in corners] + [d[k, col["desired_force_n"]], 0]
            ys = [c[1] for c in corners] + [d[k, col["desired_moment_nm"]], 0]
            ax.set_xlim(min(xs) - 5, max(xs) + 5)
            ax.set_ylim(min(ys) - 2, max(ys) + 2)
            ax.axhline(0, color="0.7", lw=0.5)
            ax.axvline(0, color="0.7", lw=0.5)
            ax.set_xlabel("f [N]")
            ax.set_ylabel("n [N·m]")
            ax.set_title(f"t = {d[k, col['t_s']]:.2f} s, signs {signs}", fontsize=9)
            ax.legend(fontsize=7)
        fig.suptitle(f"{sc.name}: feasible braking force/moment and the allocation (Fig. 7–9)",
                     fontsize=10)
        fig.tight_layout()
        target = path / "feasible_set.png"
        fig.savefig(target, dpi=90)
        plt.close(fig)
        out.append(target)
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


# ------------------------------------------------------------------------------ CLI


def _progress_printer(stream):
    if not stream.isatty():
        return None

    def show(t, total):
        frac = min(1.0, t / total) if total else 1.0
        bar = "#" * int(30 * frac)
        stream.write(f"\r  [{bar:<30s}] {t:6.2f} / {total:.1f} s simulated")
        stream.flush()
    return show


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="path",
                   help="shipped scenario (path, avoid, avoid_dead_ahead) or a scenario TOML file")
    p.add_argument("--config", default=None,
                   help="robot TOML file ([robot] table) to use instead of the scenario's robot")
    p.add_argument("--seed", type=int, default=None, help="override the simulation seed")
    p.add_argument("--set", action="append", metavar="TABLE.KEY=VALUE",
                   help="override one scenario value, e.g. controller.avoid.gain=8 (repeatable)")
    p.add_argument("--out", default=None, help="output folder (default out/<scenario>)")
    p.add_argument("--format", choices=("csv", "npz"), default="csv", help="telemetry format")
    p.add_argument("--no-brakes", action="store_true",
                   help="command zero current (the same run with the brakes disabled)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--json", action="store_true", help="print the metrics JSON to stdout")
    p.add_argument("--suite", action="store_true",
                   help="run every shipped scenario, with and without brakes, and print a "
                        "summary table (what `make run` does); outputs under --out or out/")


def prepare(args) -> ScenarioConfig:
    """The scenario the arguments ask for: the file, then ``--config``, ``--set``, ``--seed``
    and ``--no-brakes`` applied, validated as one document."""
    document, source = scenario_document(args.scenario)
    if args.config is not None:
        from control import load_parameters
        document["robot"] = load_parameters(args.config).to_table()
    for assignment in args.set or []:
        apply_setting(document, assignment)
    if args.seed is not None:
        document.setdefault("sim", {})["seed"] = args.seed
    if args.no_brakes:
        document.setdefault("controller", {})["brakes_enabled"] = False
    return parse_scenario(document, source)


def scenario_document(name: str) -> tuple[dict, str]:
    """The parsed TOML of a shipped scenario or a file (errors name the file)."""
    from firmware_py.config import SHIPPED_SCENARIOS, read_document
    return read_document(name, SHIPPED_SCENARIOS, "scenarios", "scenario")


def apply_setting(document: dict, assignment: str) -> None:
    """``--set table.key=value``: the value is read as TOML (numbers, true/false, "strings",
    [lists]); a bare word is taken as a string."""
    import tomllib
    from hal.errors import ConfigurationError
    key, sep, raw = assignment.partition("=")
    if not sep or not key.strip():
        raise ConfigurationError("config", "--set", assignment, "must be table.key=value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    parts = key.strip().split(".")
    node = document
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigurationError("config", "--set", assignment, f"{part} is not a table")
    node[parts[-1]] = value


SUITE = (("path", False), ("path", True), ("avoid", False), ("avoid", True),
         ("avoid_dead_ahead", False))


def run_suite(args) -> int:
    root = Path(args.out or "out")
    rows = []
    for name, no_brakes in SUITE:
        sub = type(args)(**{**vars(args), "scenario": name, "no_brakes": no_brakes,
                            "suite": False})
        scenario = prepare(sub)
        out = root / (name + ("_nobrakes" if no_brakes else ""))
        out.mkdir(parents=True, exist_ok=True)
        result = run_scenario(scenario)
        (out / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n")
        write_telemetry(result, out, args.format)
        figures = [] if args.no_figures else write_figures(result, out)
        rows.append((result.metrics, figures))
    header = (f"{'scenario':18s} {'brakes':6s} {'sim s':>6s} {'wall s':>6s} {'x RT':>5s} "
              f"{'lat rms':>8s} {'lat max':>8s} {'clear m':>8s} {'collide':>7s} {'goal':>5s} "
              f"{'ended by':>9s} {'viol':>4s}")
    print(header)
    print("-" * len(header))
    for m, _ in rows:
        rms = f"{m['lateral_rms_m'] * 100:.1f}cm" if m.get("lateral_rms_m") is not None else "-"
        mx = f"{m['lateral_max_m'] * 100:.1f}cm" if m.get("lateral_max_m") is not None else "-"
        clear = f"{m['min_clearance_m']:.3f}" if m["min_clearance_m"] is not None else "-"
        print(f"{m['scenario']:18s} {'on' if m['brakes_enabled'] else 'off':6s} "
              f"{m['duration_s']:6.1f} {m['wall_s']:6.2f} {m['realtime_factor']:5.1f} "
              f"{rms:>8s} {mx:>8s} {clear:>8s} {str(m['collided']):>7s} "
              f"{str(m['reached_goal']):>5s} {m['ended_by']:>9s} {m['constraint_violations']:4d}")
    print(f"\nfigures, metrics and telemetry under {root}/<scenario>/:")
    for m, figures in rows:
        for f in figures:
            print(f"  {f}")
    return 0


def main(args) -> int:
    if getattr(args, "suite", False):
        return run_suite(args)
    scenario = prepare(args)
    out = Path(args.out or Path("out") / (scenario.name + ("_nobrakes" if args.no_brakes else "")))
    out.mkdir(parents=True, exist_ok=True)
    progress = _progress_printer(sys.stderr)
    result = run_scenario(scenario, progress)
    if progress:
        sys.stderr.write("\n")
    (out / "metrics.json").write_text(json.dumps(result.metrics, indent=2) + "\n")
    telemetry = write_telemetry(result, out, args.format)
    figures = [] if args.no_figures else write_figures(result, out)
    if args.json:
        print(json.dumps(result.metrics, indent=2))
    else:
        print(summary_line(result.metrics))
        print(f"  wrote {out / 'metrics.json'}, {telemetry}" +
              (", " + ", ".join(str(f) for f in figures) if figures else ""))
    return 0


def summary_line(m: dict) -> str:
    parts = [f"{m['scenario']}{'' if m['brakes_enabled'] else ' (brakes off)'}:",
             f"{m['duration_s']:.1f} s sim in {m['wall_s']:.2f} s ({m['realtime_factor']}x)"]
    if m.get("lateral_rms_m") is not None:
        parts.append(f"lateral rms {m['lateral_rms_m'] * 100:.1f} cm, max {m['lateral_max_m'] * 100:.1f} cm")
    if m["min_clearance_m"] is not None:
        parts.append(f"min clearance {m['min_clearance_m']:.3f} m")
    parts.append(f"collided {m['collided']}, goal {m['reached_goal']}, ended by {m['ended_by']}")
    parts.append(f"violations {m['constraint_violations']}")
    return "  ".join(parts)
