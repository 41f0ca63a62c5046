"""Randomized scenarios and Monte Carlo sweeps through the firmware on the simulated robot.

A *family* turns a seed into one whole scenario document: the person (walking speed,
force limit, reaction delay, steering noise, pushing from behind or pulling from ahead, off
the handle's centre, hesitations, letting go), the robot and floor (carried load, drag,
each brake's gain, residual torque and lag, encoder jitter, F/T bias drift, tyre friction
and slip, a slope with gravity) and the family's geometry (:data:`RANGES` documents every
range; docs/simulation.md lists them). The document is written as ``run-<seed>.toml``, so
``casterbrake sim --scenario DIR/run-<seed>.toml`` replays the run exactly, and carries
what was drawn in its ``[sweep]`` table (the run's metrics JSON repeats it).

:func:`run_sweep` runs N of them in parallel processes, each through the same
:class:`~firmware_py.firmware.Firmware` as the robot (self-test, state machine, safe
ramp), judges each against its family's criteria (:data:`CRITERIA`) and writes the summary
JSON, a ``runs.json`` with every run's metrics, and the figures
(:mod:`firmware_py.sweep_figures`).

Families
--------
* ``path`` — the follower on the cosine path (period 3–6 m, amplitude 0.1–0.3 m) for 20 s;
  success: lateral RMS ≤ 3 cm and max ≤ 8 cm, no constraint violation, no FAULT.
* ``avoid`` — the goal-directed person past 2–6 obstacles (radius 0.15–0.35 m) placed
  between start and goal, every gap between two of them passable (surface to surface ≥
  the footprint's width + 0.3 m); success: the goal reached without a collision (the stop
  rule may end a run stopped: that is no collision, but no goal either).
* ``slope`` — the person walks the robot across a slope (0–5°, any heading) and lets go at
  a random time; success: stopped within 0.3 m of letting go, then creeping < 1 cm in the
  next 10 s.
"""

from __future__ import annotations

import math
import os
import random
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from control.config import toml_value
from control.parameters import paper_robot

FAMILIES = ("path", "avoid", "slope")
GRAVITY_M_S2 = 9.80665

#: the sweeps' robot (every family runs the shipped paper robot): its own mass, kg
ROBOT_MASS_KG = paper_robot().mass_kg


@dataclass(frozen=True)
class Range:
    """A parameter's documented range (uniform between ``low`` and ``high``)."""

    low: float
    high: float
    unit: str
    what: str


#: Every randomized parameter's range, per family where they differ (docs/simulation.md).
RANGES: dict[str, Range] = {
    # the person
    "walking_speed_m_s": Range(0.3, 1.0, "m/s", "the speed the person walks at"),
    "force_headroom_n": Range(30.0, 80.0, "N", "the person's force limit above what the "
                                                "walk needs against the slope and the drag"),
    "avoid_headroom_n": Range(10.0, 30.0, "N", "the person's force limit above the need in "
                                               "the avoid family (the brakes hold 80 N)"),
    "reaction_delay_s": Range(0.1, 0.4, "s", "what the person acts on is this old"),
    "steering_noise_deg": Range(0.0, 8.0, "deg", "σ of the walking direction's wander"),
    "hand_offset_m": Range(-0.08, 0.08, "m", "push off the handle's centre (left +): two "
                                           "hands ±30 % unequal on a 0.5 m handle"),
    "grip_force_n": Range(3.0, 15.0, "N", "the hands' weight on the handle"),
    "pause_count": Range(0, 2, "", "hesitations: stop, stand, go on"),
    "pause_s": Range(0.5, 2.0, "s", "each hesitation's length"),
    # the robot and the floor
    "load_kg": Range(0.0, 40.0, "kg", "carried load (30 kg robot)"),
    "load_radius_m": Range(0.2, 0.5, "m", "the load's radius of gyration about the rigid "
                                          "wheel: inertia + load × radius²"),
    "damping_n_s_per_m": Range(2.0, 15.0, "N·s/m", "rolling drag along x"),
    "damping_n_m_s_per_rad": Range(0.5, 3.0, "N·m·s/rad", "drag about the rigid wheel"),
    "brake_gain_scale": Range(0.85, 1.15, "", "each brake's torque per ampere vs nominal"),
    "brake_residual_nm": Range(0.02, 0.08, "N·m", "each brake's drag at zero current"),
    "brake_lag_s": Range(0.03, 0.3, "s", "each brake's torque lag behind its coil current "
                                         "(up to the 0.1–0.3 s of a voltage-driven coil)"),
    "coil_lag_s": Range(0.002, 0.008, "s", "the constant-current amplifiers' settling "
                                           "(their readback is checked against it)"),
    "encoder_noise_counts": Range(0.0, 0.5, "counts", "σ of the encoders' edge jitter "
                                                      "(shaft vibration, eccentricity)"),
    "ft_drift_n_per_s": Range(0.0, 0.02, "N/s", "F/T force bias drift, each axis, either sign"),
    "friction": Range(0.4, 0.9, "", "tyre-floor μ of the casters"),
    "slip_at_limit": Range(0.0, 0.05, "", "tyre creep ratio at the friction limit"),
    "slope_deg": Range(0.0, 5.0, "deg", "floor slope (5° ≈ a 1:12 ramp)"),
    "downhill_deg": Range(-180.0, 180.0, "deg", "the direction the floor falls away to"),
    # path
    "period_m": Range(3.0, 6.0, "m", "path period a"),
    "amplitude_m": Range(0.1, 0.3, "m", "path amplitude b"),
    # avoid
    "obstacle_count": Range(2, 6, "", "obstacles between start and goal"),
    "obstacle_radius_m": Range(0.15, 0.35, "m", "each obstacle's radius"),
    "goal_distance_m": Range(5.0, 8.0, "m", "start to goal"),
    "goal_lateral_m": Range(-1.0, 1.0, "m", "the goal's offset across the start heading"),
    # slope
    "slope_let_go_s": Range(3.0, 10.0, "s", "when the person lets go (slope family; in "
                                            "the others, with probability 0.2, at 50–100 % "
                                            "of the run)"),
}

#: probability that the person lets go of the handle during a path or avoid run
LET_GO_PROBABILITY = 0.2
PATH_DURATION_S = 20.0
SLOPE_HOLD_S = 10.0            # the slope family watches the creep this long after the stop
SLOPE_STOP_SPEED_M_S = 0.005   # the robot has stopped below this speed
FOOTPRINT_M = (-0.1, 0.6, -0.3, 0.3)
PUSH_HANDLE_M = (-0.3, 0.0)    # behind the casters: the person pushes
PULL_HANDLE_M = (0.9, 0.0)     # ahead of the rigid wheel: the person pulls
START_POSE = (-0.8, 0.0, 0.0)  # P at the origin
#: the physics step of a sweep's runs: the loop's period (the default 0.5 ms costs 15 % more
#: time; 50 runs of each family at 0.5 / 1 ms succeeded 11 / 12 path, 39 / 40 slope, 2 / 3
#: avoid — single runs differ, as the braking of a swinging caster amplifies any
#: difference)
SWEEP_PHYSICS_STEP_S = 0.001

#: a collision counts as forced when the push beat the full brakes this long of the 2 s
#: before it (a caster swinging through 90° halves the brakes for a moment only)
OVERPOWERED_MIN_S = 0.5

#: what each family's run must achieve (the figures of the issue)
CRITERIA = {
    "path": "lateral RMS ≤ 0.03 m and max ≤ 0.08 m, 0 constraint violations, no FAULT",
    "avoid": "the goal reached, no collision, no FAULT",
    "slope": "stopped within 0.3 m of letting go, then < 0.01 m creep in 10 s, no FAULT",
}


# --------------------------------------------------------------------------- generation


class _Draw:
    """Draws from :data:`RANGES` with one seeded stream, recording each value."""

    def __init__(self, seed: int, family: str) -> None:
        self.rng = random.Random(f"{family}-{seed}")
        self.values: dict[str, Any] = {}

    def uniform(self, name: str, record: bool = True) -> float:
        r = RANGES[name]
        value = self.rng.uniform(r.low, r.high)
        if record:
            self.values[name] = round(value, 6)
        return value

    def integer(self, name: str) -> int:
        r = RANGES[name]
        value = self.rng.randint(int(r.low), int(r.high))
        self.values[name] = value
        return value

    def choice(self, name: str, options: Sequence[str]) -> str:
        value = self.rng.choice(list(options))
        self.values[name] = value
        return value


def generate(family: str, seed: int) -> dict[str, Any]:
    """The scenario document (TOML tables as dicts) of ``family`` for ``seed``."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r} (one of {', '.join(FAMILIES)})")
    d = _Draw(seed, family)
    grip = d.choice("grip", ("push", "pull"))
    handle = PUSH_HANDLE_M if grip == "push" else PULL_HANDLE_M
    speed = d.uniform("walking_speed_m_s")
    load = d.uniform("load_kg")
    radius = d.uniform("load_radius_m")
    damping = d.uniform("damping_n_s_per_m")
    slope = d.uniform("slope_deg")
    downhill = d.uniform("downhill_deg")
    mass = ROBOT_MASS_KG + load
    # the force a walk at this speed needs on this floor (uphill at the worst heading)
    need = mass * GRAVITY_M_S2 * math.sin(math.radians(slope)) + damping * speed
    headroom = d.uniform("force_headroom_n")
    max_force = need + headroom
    avoid_headroom = d.uniform("avoid_headroom_n") if family == "avoid" else 0.0
    d.values["max_force_n"] = round(max_force, 3)
    lag = d.uniform("brake_lag_s")
    person: dict[str, Any] = {
        "grip": grip,
        "walking_speed_m_s": round(speed, 6),
        "max_force_n": round(max_force, 6),
        "reaction_delay_s": round(d.uniform("reaction_delay_s"), 6),
        "steering_noise_deg": round(d.uniform("steering_noise_deg"), 6),
        "hand_offset_m": round(d.uniform("hand_offset_m"), 6),
        "grip_force_n": round(d.uniform("grip_force_n"), 6),
    }
    sim: dict[str, Any] = {
        "seed": seed,
        "physics_step_s": SWEEP_PHYSICS_STEP_S,
        "load": {"mass_kg": round(load, 6), "inertia_kgm2": round(load * radius ** 2, 6)},
        "floor": {
            "slope_deg": round(slope, 6), "downhill_deg": round(downhill, 6),
            "friction": round(d.uniform("friction"), 6),
            "slip_at_limit": round(d.uniform("slip_at_limit"), 6),
            "damping_n_s_per_m": round(damping, 6),
            "damping_n_m_s_per_rad": round(d.uniform("damping_n_m_s_per_rad"), 6),
        },
        "brakes": {
            "gain_scale": [round(d.uniform("brake_gain_scale", False), 6) for _ in range(2)],
            "residual_torque_nm": [round(d.uniform("brake_residual_nm", False), 6)
                                   for _ in range(2)],
            "current_lag_s": round(d.uniform("coil_lag_s"), 6),
            "torque_lag_s": round(lag, 6),
        },
        "encoders": {"noise_counts": round(d.uniform("encoder_noise_counts"), 6)},
        "ft": {"bias_drift_per_s": [round(d.rng.choice((-1, 1)) * d.uniform(
            "ft_drift_n_per_s", False), 6) for _ in range(3)] + [0.0, 0.0, 0.0]},
        "person": person,
    }
    d.values["brake_gain_scale"] = sim["brakes"]["gain_scale"]
    d.values["brake_residual_nm"] = sim["brakes"]["residual_torque_nm"]
    d.values["ft_drift_n_per_s"] = sim["ft"]["bias_drift_per_s"][:3]
    controller: dict[str, Any] = {"handle_m": list(handle), "start_pose": list(START_POSE)}
    doc: dict[str, Any] = {"controller": controller, "world": {}, "sim": sim}
    if family == "path":
        duration = PATH_DURATION_S
        controller["path"] = {"period_m": round(d.uniform("period_m"), 6),
                              "amplitude_m": round(d.uniform("amplitude_m"), 6)}
        person["behaviour"] = "follower"
        law, description = "path", "randomized path tracking"
    elif family == "avoid":
        distance = d.uniform("goal_distance_m")
        lateral = d.uniform("goal_lateral_m")
        goal = (START_POSE[0] + 0.8 + distance, lateral)
        # a person who out-pulls the brakes drags any passive robot into the obstacle (the
        # stop rule can only brake): here the force limit is only a little above the need,
        # the need of this run's walk: drag, and gravity along the way to the goal as this
        # floor slopes (downhill it is the holding back; across the slope, drag alone)
        along = mass * GRAVITY_M_S2 * math.sin(math.radians(slope)) * math.cos(
            math.radians(downhill) - math.atan2(goal[1] - START_POSE[1],
                                                goal[0] - START_POSE[0]))
        max_force = abs(damping * speed - along) + avoid_headroom
        person["max_force_n"] = round(max_force, 6)
        d.values["max_force_n"] = round(max_force, 3)
        obstacles = _place_obstacles(d, goal)
        doc["world"] = {"obstacles": [[round(v, 6) for v in o] for o in obstacles],
                        "footprint_m": list(FOOTPRINT_M)}
        person.update({"behaviour": "goal", "goal_m": [round(goal[0], 6), round(goal[1], 6)]})
        # long enough to walk there at the speed, hesitations and detours included
        duration = min(120.0, round(2.0 * distance / speed + 10.0, 3))
        law, description = "avoid", "randomized obstacle field"
        controller["avoid"] = {"gain": 20.0, "inflation_m": 0.3}
    else:
        # walking a straight line (the path law with no amplitude keeps the heading: a
        # follower pushing from behind with nothing steering spins the robot round, like
        # a cart pushed by its swivelling end)
        person["behaviour"] = "follower"
        let_go = d.uniform("slope_let_go_s")
        person["let_go_s"] = round(let_go, 6)
        duration = round(let_go + SLOPE_HOLD_S + 4.0, 3)
        controller["path"] = {"period_m": 4.0, "amplitude_m": 0.0}
        law, description = "path", "hands off on a slope"
    if family != "slope":
        if d.rng.random() < LET_GO_PROBABILITY:
            person["let_go_s"] = round(d.rng.uniform(0.5, 1.0) * duration, 6)
        else:
            d.rng.random()                      # the same draws follow either way
    if "let_go_s" in person:
        d.values["let_go_s"] = person["let_go_s"]
    # hesitations, somewhere after the start and before the end
    pauses: list[list[float]] = []
    for _ in range(d.integer("pause_count")):
        start = d.rng.uniform(2.0, max(2.5, 0.8 * duration))
        pauses.append([round(start, 6), round(start + d.uniform("pause_s", False), 6)])
    pauses.sort()
    for k in range(len(pauses) - 1, 0, -1):         # overlapping hesitations are one
        if pauses[k][0] <= pauses[k - 1][1]:
            pauses[k - 1][1] = max(pauses[k - 1][1], pauses[k][1])
            del pauses[k]
    if pauses:
        person["pauses"] = pauses
    d.values["pauses"] = pauses
    # what the physics asks of the brakes, from the draws (derived, not drawn: the success
    # maps show the boundary along them; docs/simulation.md)
    if family == "path":
        k = 2.0 * math.pi / controller["path"]["period_m"]
        d.values["path_lateral_accel_m_s2"] = round(
            speed * speed * controller["path"]["amplitude_m"] * k * k, 6)
    # (slope: ideal_stop_m, from the speed at the let-go, after the run: run_one)
    doc["scenario"] = {"name": f"{family}-{seed}", "description": description,
                       "duration_s": duration, "law": law}
    doc["sweep"] = {"family": family, "seed": seed, "parameters": d.values}
    return doc


def ideal_stop_m(speed_m_s: float, lag_s: float, mass_kg: float, slope_deg: float,
                 downhill_deg: float, gain_scales: Sequence[float],
                 brake_force_n: float = 40.0) -> float:
    """About the least distance the robot walked straight along world x (the slope
    family's line) at ``speed_m_s`` stops in once let go, its brakes asked for full torque
    the instant the hands leave: ``v·τ + v²/(2a)``, ``a = (F_brakes − G_x)/m``, with
    ``F_brakes`` each brake's ``brake_force_n`` (τ_max/r of the shipped robot) scaled by
    its gain, at most τ_max (the simulated brake's cap), and ``G_x`` gravity along the
    travel; infinite if the brakes cannot beat the slope. ``v·τ`` is what a first-order lag
    costs at a constant speed (slowing down during the lag it costs a little less), so this
    is a close estimate of the physics' bound, not a strict one."""
    gravity = mass_kg * GRAVITY_M_S2 * math.sin(math.radians(slope_deg)) \
        * math.cos(math.radians(downhill_deg))
    brakes = sum(brake_force_n * min(scale, 1.0) for scale in gain_scales)
    decel = (brakes - gravity) / mass_kg
    if decel <= 0.0:
        return math.inf
    return speed_m_s * lag_s + speed_m_s * speed_m_s / (2.0 * decel)


def _place_obstacles(d: _Draw, goal: tuple[float, float]) -> list[tuple[float, float, float]]:
    """2–6 circles between start and goal; each pair's surface gap either ≥ the footprint's
    width + 0.3 m (passable) or none at all is allowed, so the field never has a slot the
    robot cannot pass. The first is placed across the straight line so the field must be
    steered round; the others anywhere in a corridor ±1.2 m about it."""
    count = d.integer("obstacle_count")
    width = FOOTPRINT_M[3] - FOOTPRINT_M[2]
    gap = width + 0.3
    start = (START_POSE[0] + 0.8, START_POSE[1])          # P's start
    sx, sy = start
    gx, gy = goal
    length = math.hypot(gx - sx, gy - sy)
    ux, uy = (gx - sx) / length, (gy - sy) / length
    placed: list[tuple[float, float, float]] = []
    radii = [d.uniform("obstacle_radius_m", False) for _ in range(count)]
    d.values["obstacle_radius_m"] = [round(r, 6) for r in radii]
    for k, radius in enumerate(radii):
        for _attempt in range(200):
            along = d.rng.uniform(1.5, length - 1.5)
            across = (d.rng.uniform(-0.3, 0.3) if k == 0 else d.rng.uniform(-1.2, 1.2))
            ox, oy = sx + ux * along - uy * across, sy + uy * along + ux * across
            if all(math.hypot(ox - px, oy - py) - radius - pr >= gap for px, py, pr in placed):
                placed.append((ox, oy, radius))
                break
    d.values["obstacle_count"] = len(placed)
    return placed


# ------------------------------------------------------------------------------- TOML out


def toml_text(document: dict[str, Any], header: str = "") -> str:
    """A scenario document as TOML: tables of numbers, strings, booleans and lists of them
    (what :func:`generate` makes), read back by :func:`tomllib.loads` to the same values."""
    lines = [f"# {line}" for line in header.splitlines()]

    def table(name: str, t: dict[str, Any]) -> None:
        scalars = {k: v for k, v in t.items() if not isinstance(v, dict) and v is not None}
        subs = {k: v for k, v in t.items() if isinstance(v, dict)}
        if scalars or not subs:
            lines.append("")
            lines.append(f"[{name}]")
            for k, v in scalars.items():
                lines.append(f"{k} = {toml_value(v)}")
        for k, v in subs.items():
            table(f"{name}.{k}", v)

    for name in ("scenario", "world", "controller", "sim", "sweep"):
        if name in document:
            table(name, document[name])
    for name, t in document.items():
        if name not in ("scenario", "world", "controller", "sim", "sweep"):
            table(name, t)
    return "\n".join(lines).lstrip("\n") + "\n"


# -------------------------------------------------------------------------------- judging


def run_measures(family: str, metrics: dict[str, Any]) -> dict[str, Any]:
    """The figures a run is judged on, and whether it succeeded (:data:`CRITERIA`)."""
    fault = metrics.get("fault_reason") is not None
    violations = int(metrics["constraint_violations"])
    if family == "path":
        rms, peak = metrics.get("lateral_rms_m"), metrics.get("lateral_max_m")
        ok = (rms is not None and peak is not None and rms <= 0.03 and peak <= 0.08
              and violations == 0 and not fault)
        return {"success": bool(ok), "lateral_rms_m": rms, "lateral_max_m": peak}
    if family == "avoid":
        ok = bool(metrics["reached_goal"]) and not metrics["collided"] and not fault
        return {"success": ok, "min_clearance_m": metrics["min_clearance_m"],
                "overpowered_s": metrics.get("overpowered_s"),
                # safe and at the goal, told apart: a stop short of an obstacle is safe
                "safe": not metrics["collided"],
                "reached_goal": bool(metrics["reached_goal"]),
                "stopped_by_stop_rule": bool(metrics["stopped_by_stop_rule"])}
    stop, creep = metrics.get("let_go_stop_distance_m"), metrics.get("let_go_creep_m")
    ok = (stop is not None and creep is not None and stop <= 0.3 and creep < 0.01
          and not fault and violations == 0)
    return {"success": bool(ok), "let_go_stop_distance_m": stop, "let_go_creep_m": creep}


#: per family, the measures whose percentiles the summary reports (and the one that ranks
#: the worst runs first)
FAMILY_METRICS = {
    "path": ("lateral_rms_m", "lateral_max_m", "infeasible_fraction", "mean_operator_force_n"),
    "avoid": ("min_clearance_m", "ended_at_s", "mean_operator_force_n"),
    "slope": ("let_go_stop_distance_m", "let_go_creep_m", "let_go_speed_m_s"),
}
WORST_BY = {"path": ("lateral_max_m", True), "avoid": ("min_clearance_m", False),
            "slope": ("let_go_stop_distance_m", True)}


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a success rate (95 % by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def percentiles(values: Sequence[float]) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if v.size == 0:
        return {"p50": None, "p95": None, "max": None}
    return {"p50": round(float(np.percentile(v, 50)), 6),
            "p95": round(float(np.percentile(v, 95)), 6), "max": round(float(v.max()), 6)}


def numeric_parameters(run: dict[str, Any]) -> dict[str, float]:
    """A run's drawn scalars (lists and strings left out; the grip as 0 push / 1 pull)."""
    out = {}
    for k, v in run["parameters"].items():
        if isinstance(v, bool) or v is None:
            continue
        if isinstance(v, (int, float)):
            out[k] = float(v)
        elif k == "grip":
            out[k] = 1.0 if v == "pull" else 0.0
        elif isinstance(v, list) and v and all(isinstance(x, (int, float)) for x in v) \
                and k in ("brake_gain_scale", "brake_residual_nm"):
            out[k] = float(np.mean(v))
    return out


def influence(runs: Sequence[dict[str, Any]], family: str) -> list[tuple[str, float]]:
    """Each parameter's influence on the outcome, most influential first: the absolute
    rank correlation with success (or, when every run succeeded or every one failed, with
    the family's ranking measure)."""
    if not runs:
        return []
    successes = [1.0 if r["success"] else 0.0 for r in runs]
    key, larger_is_worse = WORST_BY[family]
    if 0.0 < sum(successes) < len(successes):
        outcome = successes
    else:
        # a run without the measure (never stopped, an error) ranks as the worst
        worst = 1e9 if larger_is_worse else -1e9
        outcome = [worst if r["measures"].get(key) is None else float(r["measures"][key])
                   for r in runs]
    drawn = [numeric_parameters(r) for r in runs]
    names = sorted({k for d in drawn for k in d})
    ranked_outcome = _ranks(outcome)
    scores = []
    for name in names:
        values = [d.get(name, math.nan) for d in drawn]
        if any(math.isnan(v) for v in values) or len(set(values)) < 2:
            continue
        c = np.corrcoef(_ranks(values), ranked_outcome)[0, 1]
        scores.append((name, 0.0 if not math.isfinite(c) else round(abs(float(c)), 4)))
    return sorted(scores, key=lambda s: -s[1])


def _ranks(values: Sequence[float]) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    order = a.argsort(kind="stable")
    ranks = np.empty(len(a))
    ranks[order] = np.arange(len(a))
    # ties share their mean rank
    for v in np.unique(a):
        same = a == v
        if same.sum() > 1:
            ranks[same] = ranks[same].mean()
    return ranks


def summarize(family: str, runs: Sequence[dict[str, Any]], base_seed: int) -> dict[str, Any]:
    """The sweep's summary JSON (see docs/simulation.md for each key): the runs' results
    only, so the same seeds give the same summary wherever they ran (:func:`sweep_timing`
    has the cost)."""
    n = len(runs)
    ok = sum(1 for r in runs if r["success"])
    lo, hi = wilson_interval(ok, n)
    metric_names = FAMILY_METRICS[family]
    key, larger_is_worse = WORST_BY[family]

    def rank(r: dict[str, Any]) -> tuple[int, float]:
        v = r["measures"].get(key, r["metrics"].get(key))
        v = math.inf if v is None else (v if larger_is_worse else -v)
        return (0 if not r["success"] else 1, -v)

    worst = sorted(runs, key=rank)[:10]
    simulated = sum(r["metrics"]["duration_s"] for r in runs)
    return {
        "family": family,
        "criteria": CRITERIA[family],
        "runs": n,
        "succeeded": ok,
        "success_rate": round(ok / n, 6) if n else None,
        "success_ci95": [round(lo, 6), round(hi, 6)],
        "collisions": sum(1 for r in runs if r["metrics"]["collided"]),
        # … of which the person and the slope out-pushed the brakes at full torque for at
        # least OVERPOWERED_MIN_S of the 2 s before the contact
        # (simulation.overpowered_before_contact): no passive robot holds that
        "collisions_overpowered": sum(1 for r in runs if r["metrics"]["collided"]
                                      and (r["metrics"].get("overpowered_s") or 0.0)
                                      >= OVERPOWERED_MIN_S),
        "constraint_violations": sum(int(r["metrics"]["constraint_violations"]) for r in runs),
        "runs_with_violations": sum(1 for r in runs if r["metrics"]["constraint_violations"]),
        "faults": sum(1 for r in runs if r["metrics"]["fault_reason"] is not None),
        "stopped_by_stop_rule": sum(1 for r in runs if r["metrics"]["stopped_by_stop_rule"]),
        **feasibility_summary(runs),
        **({"safe_runs": sum(1 for r in runs if not r["metrics"]["collided"]),
            "safe_rate": (round(sum(1 for r in runs if not r["metrics"]["collided"]) / n, 6)
                          if n else None),
            "goal_reached": sum(1 for r in runs if r["metrics"].get("reached_goal")),
            **avoid_oracle_summary(runs)} if family == "avoid" else {}),
        "percentiles": {m: percentiles([r["measures"].get(m, r["metrics"].get(m))
                                        for r in runs]) for m in metric_names},
        "worst": [{"seed": r["seed"], "success": r["success"],
                   key: r["measures"].get(key, r["metrics"].get(key)),
                   "ended_by": r["metrics"]["ended_by"], "fault": r["metrics"]["fault_reason"],
                   # (named in the sweep's folder, like the figures)
                   "scenario": (Path(r["scenario_file"]).name if r["scenario_file"]
                                else None)} for r in worst],
        "influence": influence(runs, family)[:8],
        "seeds": [base_seed, base_seed + n - 1] if n else [],
        "simulated_s": round(simulated, 3),
    }


# -------------------------------------------------------------------------------- running


def run_one(family: str, seed: int, out: str | None) -> dict[str, Any]:
    """Generate and run one scenario of the sweep (in a worker process, maybe on another
    machine). Any error is the run's result, not the sweep's end. ``out`` only names the
    scenario file (its ``source``): the worker writes nothing; the scenario's text comes
    back as ``scenario_text``, for the sweep to write (:func:`keep_scenario`)."""
    import tomllib

    from .config import parse_scenario
    from .simulation import run_scenario
    started = time.perf_counter()
    document: dict[str, Any] = {"sweep": {"parameters": {}}}
    path = Path(out) / f"run-{seed}.toml" if out is not None else None
    text = None
    try:
        document = generate(family, seed)
        text = toml_text(document, f"casterbrake sweep: family {family}, seed {seed}\n"
                                   "replay: casterbrake sim --scenario <this file>")
        scenario = parse_scenario(tomllib.loads(text), str(path) if path else "<sweep>")
        result = run_scenario(scenario, lean=True)        # no figures: the metrics' columns
    except Exception as exc:  # noqa: BLE001 — recorded as the run's failure
        # (named in the sweep's folder: where it ran must not show in the summary)
        what = repr(exc).replace(str(out) + os.sep, "") if out is not None else repr(exc)
        return {"seed": seed, "family": family, "success": False, "error": what,
                "parameters": document["sweep"]["parameters"], "measures": {},
                "metrics": {"duration_s": 0.0, "collided": False, "constraint_violations": 0,
                            "fault_reason": f"run error: {what}", "stopped_by_stop_rule":
                            False, "ended_by": "error"},
                "scenario_file": str(path) if path else None, "scenario_text": text,
                "wall_s": time.perf_counter() - started}
    metrics = result.metrics
    try:
        metrics.update(oracle_metrics(family, result.let_go_state, scenario))
    except Exception as exc:  # noqa: BLE001 — the run stands; its verdict is missing
        metrics.update({"feasible": None, "infeasible_reason": f"oracle error: {exc!r}",
                        "oracle": None})
    parameters = dict(document["sweep"]["parameters"])
    if family == "slope" and metrics.get("let_go_speed_m_s") is not None:
        # derived from the run: the walking speed drawn is not the speed let go at (the
        # person's PI, the slope and the pauses make it 0.5–1.2 times that)
        parameters["ideal_stop_m"] = round(ideal_stop_m(
            metrics["let_go_speed_m_s"], parameters["brake_lag_s"],
            ROBOT_MASS_KG + parameters["load_kg"], parameters["slope_deg"],
            parameters["downhill_deg"], parameters["brake_gain_scale"]), 6)
    return {"seed": seed, "family": family, "parameters": parameters,
            "measures": run_measures(family, metrics), "metrics": metrics,
            "success": run_measures(family, metrics)["success"],
            "scenario_file": str(path) if path else None, "scenario_text": text,
            "wall_s": round(time.perf_counter() - started, 4)}


def keep_scenario(run: dict[str, Any]) -> dict[str, Any]:
    """Write the run's scenario (``run-<seed>.toml``, its replay) where its metrics say it
    is, here, whichever machine ran it; the run without its text."""
    text = run.pop("scenario_text", None)
    if text is not None and run.get("scenario_file"):
        Path(run["scenario_file"]).write_text(text, encoding="utf-8")
    return run


#: the families the physical-limit oracle (hal/sim/oracle.py) judges
ORACLE_FAMILIES = ("path", "avoid", "slope")


def walked_m(person_table: dict[str, Any], duration_s: float) -> float:
    """How far the person of ``[sim.person]`` means to walk in the run: their speed over
    the time they walk (after the start delay and the effort's ramp's first half, less the
    hesitations, until they let go)."""
    from control.config import Table
    from hal.sim.person import PersonModel
    person = PersonModel.from_table(Table(dict(person_table), "sim.person"))
    end = duration_s if person.let_go_s is None else min(duration_s, person.let_go_s)
    walking = end - person.start_delay_s - 0.5 * person.ramp_s
    for start, stop in person.pauses:
        walking -= max(0.0, min(stop, end) - max(start, 0.0))
    return max(walking, 0.0) * person.walking_speed_m_s


def oracle_metrics(family: str, let_go_state: tuple[Any, float, float] | None,
                   scenario: Any = None) -> dict[str, Any]:
    """The physical-limit oracle's verdict on a run, for its metrics: ``feasible`` (could
    any brake-only controller meet the family's criterion?), ``infeasible_reason`` and the
    oracle's figures (``oracle``). ``feasible`` is None for a family it does not judge yet.
    The path family's verdict needs the run's ``scenario`` (its geometry and person)."""
    if family not in ORACLE_FAMILIES or (family in ("path", "avoid") and scenario is None):
        return {"feasible": None, "infeasible_reason": None, "oracle": None}
    if family == "avoid":
        from hal.sim.backend import SimWorld, parse_options
        from hal.sim.oracle import avoid_verdict

        from .simulation import firmware_config
        options = parse_options(scenario.params, scenario.backend_options)
        # the world's clock runs through the firmware's self-test before the run's duration
        world_s = firmware_config(scenario).safety.selftest_s + scenario.duration_s
        verdict = avoid_verdict(lambda: SimWorld(scenario.params, options),
                                options.max_current_a, world_s)
        return {"feasible": verdict.feasible, "infeasible_reason": verdict.reason,
                "oracle": verdict.figures}
    if family == "path":
        from hal.sim.oracle import path_verdict
        params = scenario.params
        path = scenario.controller.path
        person = scenario.backend_options.get("person", {})
        verdict = path_verdict(params.caster_pivots_m, params.rigid_wheel_m,
                               params.representative_distance_m, path.period_m,
                               path.amplitude_m, walked_m(person, scenario.duration_s))
        return {"feasible": verdict.feasible, "infeasible_reason": verdict.reason,
                "oracle": verdict.figures}
    from hal.sim.oracle import slope_verdict
    if let_go_state is None:
        # the run ended before the person let go (a FAULT, an error): nothing to judge
        # against, and no reason to take the run out of the controller's count
        return {"feasible": None, "infeasible_reason": "no let-go in the run", "oracle": None}
    physics, max_current_a, step_s = let_go_state
    verdict = slope_verdict(physics, max_current_a, step_s)
    return {"feasible": verdict.feasible, "infeasible_reason": verdict.reason,
            "oracle": verdict.figures}


def avoid_oracle_summary(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The avoid family's oracle counts (hal.sim.oracle.avoid_verdict): collisions in runs
    where holding or a searched sequence met no obstacle (``collisions_preventable``: the
    target is 0) and in the others (``collisions_unproven``); the runs whose goal the
    oracle does not rule out (all: it proves none out of reach) and how many reached it;
    the runs where a constant brake sequence took the person to the goal without a contact
    and how many of those the controller did too."""
    judged = [r for r in runs if r["metrics"].get("oracle")]
    if not judged:
        return {"collisions_preventable": None, "collisions_unproven": None,
                "goal_reachable_runs": None, "goal_reached_of_reachable": None}

    def figure(r: dict[str, Any], key: str) -> Any:
        return r["metrics"]["oracle"].get(key)

    def reached(r: dict[str, Any]) -> bool:
        return bool(r["metrics"].get("reached_goal")) and not r["metrics"]["collided"]

    collided = [r for r in judged if r["metrics"]["collided"]]
    exhibited = [r for r in judged if figure(r, "goal_exhibited")]
    ok = sum(1 for r in judged if reached(r))
    ok_exhibited = sum(1 for r in exhibited if reached(r))
    return {"collisions_preventable": sum(1 for r in collided
                                          if figure(r, "collision_preventable")),
            "collisions_unproven": sum(1 for r in collided
                                       if not figure(r, "collision_preventable")),
            "preventable_runs": sum(1 for r in judged if figure(r, "collision_preventable")),
            "goal_reachable_runs": len(judged),
            "goal_reached_of_reachable": round(ok / len(judged), 6),
            "goal_exhibited_runs": len(exhibited),
            "goal_reached_of_exhibited": (round(ok_exhibited / len(exhibited), 6)
                                          if exhibited else None)}


#: the oracle's infeasible reasons that are not proofs (a search found nothing; the path's
#: bound takes the brakes' steady tightest turn, which a robot braking hard exceeds for a
#: moment): the stricter figure counts those runs as feasible
UNPROVEN = ("search", "turning authority")


def feasibility_summary(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The summary's oracle counts: of the runs the oracle judged, those it calls
    feasible, and how many of them succeeded (the controller's figure against physics)."""
    judged = [r for r in runs if r["metrics"].get("feasible") is not None]
    feasible = [r for r in judged if r["metrics"]["feasible"]]
    ok = sum(1 for r in feasible if r["success"])
    reasons: dict[str, int] = {}
    for r in judged:
        if not r["metrics"]["feasible"]:
            kind = str(r["metrics"].get("infeasible_reason") or "").split(":")[0]
            reasons[kind] = reasons.get(kind, 0) + 1
    # a search finds no sequence, it proves none exists: the rate with those runs counted
    # feasible too is the stricter figure
    unproven = [r for r in judged if r["metrics"]["feasible"]
                or str(r["metrics"].get("infeasible_reason") or "").startswith(UNPROVEN)]
    unproven_ok = sum(1 for r in unproven if r["success"])
    # the bound is a bound: a run that stopped shorter than it would prove it wrong
    below = sum(1 for r in judged
                if (r["metrics"].get("oracle") or {}).get("stop_bound_m") is not None
                and r["metrics"].get("let_go_stop_distance_m") is not None
                and r["metrics"]["let_go_stop_distance_m"]
                < r["metrics"]["oracle"]["stop_bound_m"] - 1e-5)
    return {"oracle_judged_runs": len(judged) if judged else None,
            "oracle_unjudged_runs": len(runs) - len(judged) if judged else None,
            "feasible_or_unproven_runs": len(unproven) if judged else None,
            "feasible_or_unproven_success_rate": (round(unproven_ok / len(unproven), 6)
                                                  if unproven else None),
            "runs_below_the_stop_bound": below if judged else None,
            "feasible_runs": len(feasible) if judged else None,
            "feasible_succeeded": ok if judged else None,
            "feasible_success_rate": (round(ok / len(feasible), 6) if feasible else None),
            "feasible_success_ci95": ([round(v, 6) for v in wilson_interval(ok, len(feasible))]
                                      if feasible else None),
            "infeasible_by": reasons if judged else None,
            "succeeded_though_infeasible": (sum(1 for r in judged if r["success"]
                                                and not r["metrics"]["feasible"])
                                            if judged else None)}


def _run_star(args: tuple[str, int, str | None]) -> dict[str, Any]:
    return run_one(*args)


def run_sweep(family: str, count: int, out: Path, jobs: int = 1, seed: int = 1,
              progress: Callable[[int, int, int, float], None] | None = None,
              figures: bool = True, cluster: str | None = None) -> dict[str, Any]:
    """Run ``count`` scenarios of ``family`` (seeds ``seed`` … ``seed + count − 1``) in
    ``jobs`` local processes, or on the Dask distributed scheduler at ``cluster``
    (``tcp://HOST:8786``, the ``cluster`` extra); write ``run-<seed>.toml`` each,
    ``runs.json``, ``summary.json``, ``timing.json`` and the figures into ``out``.

    ``summary.json`` holds only what the runs gave, so the same seeds give the same file,
    byte for byte, wherever they ran; how long it took, and on what, is ``timing.json``.
    Returns the summary with the timing as its ``timing`` entry."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}")
    out.mkdir(parents=True, exist_ok=True)
    # an earlier sweep's scenarios in a reused folder would pass for this one's
    for stale in out.glob("run-*.toml"):
        if stale.stem[4:].isdigit() and stale.is_file() and not stale.is_symlink():
            stale.unlink()
    tasks = [(family, s, str(out)) for s in range(seed, seed + count)]
    runs: list[dict[str, Any]] = []
    started = time.perf_counter()
    failed = [0]

    def done(run: dict[str, Any]) -> None:
        runs.append(keep_scenario(run))
        failed[0] += 0 if run["success"] else 1
        if progress:
            progress(len(runs), count, failed[0], time.perf_counter() - started)

    if cluster is not None:
        executor: dict[str, Any] = {"executor": "dask", "cluster": cluster,
                                    "workers": _run_on_cluster(cluster, tasks, done)}
    elif jobs <= 1:
        executor = {"executor": "process", "jobs": 1}
        for task in tasks:
            done(_run_star(task))
    else:
        import multiprocessing
        # fork: the workers start with the modules already imported (a second per worker
        # saved) — but only from a process of one thread: a fork copies the locks other
        # threads hold (a library's native threads too, e.g. a Zenoh session's runtime)
        # and a worker can wait on one forever; then spawn
        method = ("fork" if "fork" in multiprocessing.get_all_start_methods()
                  and _single_threaded() else "spawn")
        executor = {"executor": "processes", "jobs": jobs}
        with multiprocessing.get_context(method).Pool(jobs) as pool:
            for run in pool.imap_unordered(_run_star, tasks, chunksize=1):
                done(run)
    wall = time.perf_counter() - started
    runs.sort(key=lambda r: r["seed"])
    summary = summarize(family, runs, seed)
    timing = sweep_timing(runs, wall, executor)
    from . import jsonsafe
    (out / "runs.json").write_text(jsonsafe.dumps(runs) + "\n")
    if figures and runs:
        from .sweep_figures import write_sweep_figures
        # (named in the folder: the summary is the same wherever the folder is)
        summary["figures"] = [Path(p).name for p in
                              write_sweep_figures(family, runs, summary, out)]
    (out / "summary.json").write_text(jsonsafe.dumps(summary) + "\n")
    (out / "timing.json").write_text(jsonsafe.dumps(timing) + "\n")
    return {**summary, "timing": timing}


def sweep_timing(runs: Sequence[dict[str, Any]], wall_s: float, executor: dict[str, Any]
                 ) -> dict[str, Any]:
    """What the sweep cost, and where it ran (``timing.json``; not the summary's: it is the
    machine's, not the runs')."""
    n = len(runs)
    simulated = sum(r["metrics"]["duration_s"] for r in runs)
    return {**executor,
            "wall_s": round(wall_s, 3),
            "runs_per_minute": round(60.0 * n / wall_s, 2) if wall_s > 0 else None,
            "twenty_second_runs_per_minute": (round(60.0 * simulated / 20.0 / wall_s, 2)
                                              if wall_s > 0 else None)}


def source_fingerprint() -> str:
    """A hash of this casterbrake's code (every module of its packages, by content): what
    a worker must match for its runs to be this machine's."""
    import hashlib
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for package in ("control", "hal", "drivers", "firmware_py"):
        for path in sorted((root / package).rglob("*")):
            if path.suffix in (".py", ".toml", ".dbc") and path.is_file():
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
    return h.hexdigest()


#: the longest a sweep waits for the Dask scheduler to answer
CLUSTER_CONNECT_TIMEOUT_S = 30.0


def _run_on_cluster(address: str, tasks: Sequence[tuple[str, int, str | None]],
                    done: Callable[[dict[str, Any]], None]) -> int:
    """The runs on the Dask distributed scheduler at ``address``, each result to ``done``
    as it comes; the number of workers the scheduler had. Each worker needs this same
    casterbrake installed (the run is imported there, not shipped): a run is a pure
    function of its seed, so it gives the same result on any of them."""
    from control.config import ConfigError
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--cluster", address, "needs Dask distributed: pip install "
                          "'casterbrake[cluster]'", source="sim") from None
    try:
        client = Client(address, timeout=CLUSTER_CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError("--cluster", address, f"no Dask scheduler answered within "
                          f"{CLUSTER_CONNECT_TIMEOUT_S:g} s ({exc})", source="sim") from None
    try:
        try:
            # a scheduler with no workers would take the runs and never give them back
            client.wait_for_workers(1, timeout=CLUSTER_CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise ConfigError("--cluster", address, f"the scheduler has no workers after "
                              f"{CLUSTER_CONNECT_TIMEOUT_S:g} s ({exc}): start them with "
                              "`dask worker ADDRESS`", source="sim") from None
        # the same casterbrake on every worker, or the runs are not these runs
        mine = source_fingerprint()
        theirs = client.run(source_fingerprint)
        other = sorted(w for w, fp in theirs.items() if fp != mine)
        if other:
            raise ConfigError("--cluster", address, f"{len(other)} worker(s) run another "
                              f"casterbrake ({other[0]}: {theirs[other[0]][:12]}, here "
                              f"{mine[:12]}): install this one on every worker",
                              source="sim")
        workers = len(client.scheduler_info().get("workers", {}))
        # pure=False: two sweeps of the same seeds are two sets of runs, not a cache hit
        futures = [client.submit(run_one, *task, pure=False) for task in tasks]
        for future in as_completed(futures):
            try:
                run = future.result()
            except Exception as exc:  # noqa: BLE001 — a worker that cannot run casterbrake
                raise ConfigError("--cluster", address, f"a worker could not run seed "
                                  f"{tasks[futures.index(future)][1]}: {exc!r} (each "
                                  "worker needs this casterbrake installed)",
                                  source="sim") from None
            done(run)
        return workers
    finally:
        client.close()


def progress_bar(stream: Any = sys.stderr) -> Callable[[int, int, int, float], None]:
    """A progress bar on a terminal; a line every 10 % otherwise."""
    tty = stream.isatty()
    last = [-1]

    def show(done: int, total: int, failed: int, elapsed: float) -> None:
        frac = done / total if total else 1.0
        rate = 60.0 * done / elapsed if elapsed > 0 else 0.0
        text = (f"[{'#' * int(30 * frac):<30s}] {done}/{total} runs, {failed} failed, "
                f"{elapsed:.0f} s ({rate:.0f} runs/min)")
        if tty:
            stream.write("\r  " + text + ("\n" if done == total else ""))
            stream.flush()
        elif int(10 * frac) != last[0]:
            last[0] = int(10 * frac)
            stream.write("  " + text + "\n")
            stream.flush()
    return show


def default_jobs() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))


def _single_threaded() -> bool:
    """This process has one thread, native ones counted (Linux: /proc/self/task)."""
    import os
    import threading
    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:
        return threading.active_count() == 1
