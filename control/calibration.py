"""Calibration maths: what `casterbrake calibrate` measures, as pure functions of recorded
raw data (numbers in, numbers out; no I/O, no clock).

* :func:`ft_bias` — the F/T sensor's offsets from samples at rest, rejected if the handle
  was touched (the spread is too large for sensor noise);
* :func:`pivot_zero` — each pivot encoder's count when its caster trails straight behind
  a straight push (φ = 0), rejected if the push was not straight;
* :func:`check_encoders` — directions and counts per revolution from a push of known
  length, pivot directions from the turn after it;
* :func:`brake_torques` / :func:`fit_damping` / :func:`fit_brake_curve` — each brake's
  current → torque map from the push force and moment at steady speed while its current
  steps up and down: residual torque, gain, (rising vs falling) hysteresis and a monotone
  table for :class:`control.brakes.BrakeCurve`.

Sign conventions are the controller's: body x forward, a wheel's rate positive when it rolls
forward along its heading h = (cos φ, sin φ), φ = 0 for a caster trailing straight behind a
forward push, moments about the rigid wheel ``w``, counter-clockwise positive.
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence
from dataclasses import dataclass
from statistics import median

TWO_PI = 2.0 * math.pi


class CalibrationError(ValueError):
    """A calibration run that cannot be used: ``step`` names the procedure, the message
    says what was wrong and what to do."""

    def __init__(self, step: str, reason: str) -> None:
        self.step = step
        self.reason = reason
        super().__init__(f"{step}: {reason}")


def _mean(values: Sequence[float]) -> float:
    return math.fsum(values) / len(values)


def line_fit(xs: Sequence[float], ys: Sequence[float]) -> tuple[float, float]:
    """Least-squares straight line ``y = slope·x + intercept`` (slope 0 if the xs do not
    spread)."""
    mx, my = _mean(xs), _mean(ys)
    sxx = math.fsum((x - mx) ** 2 for x in xs)
    if sxx == 0.0:
        return 0.0, my
    slope = math.fsum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=False)) / sxx
    return slope, my - slope * mx


def _std(values: Sequence[float]) -> float:
    m = _mean(values)
    return math.sqrt(math.fsum((v - m) ** 2 for v in values) / len(values))


# --------------------------------------------------------------------------- F/T sensor


def sensor_to_body(raw_force_n: Sequence[float], raw_torque_nm: Sequence[float],
                   bias: Sequence[float], cos_yaw: float, sin_yaw: float,
                   force_out: MutableSequence[float], torque_out: MutableSequence[float]
                   ) -> None:
    """One F/T sample in the robot's body frame, written in place: the ``bias`` (Fx Fy Fz
    Tx Ty Tz, in the sensor frame) removed, then the sensor's mounting yaw (given by its
    cosine and sine) undone. The HAL applies this once per sample; it allocates nothing."""
    f0 = raw_force_n[0] - bias[0]
    f1 = raw_force_n[1] - bias[1]
    t0 = raw_torque_nm[0] - bias[3]
    t1 = raw_torque_nm[1] - bias[4]
    force_out[0] = cos_yaw * f0 - sin_yaw * f1
    force_out[1] = sin_yaw * f0 + cos_yaw * f1
    force_out[2] = raw_force_n[2] - bias[2]
    torque_out[0] = cos_yaw * t0 - sin_yaw * t1
    torque_out[1] = sin_yaw * t0 + cos_yaw * t1
    torque_out[2] = raw_torque_nm[2] - bias[5]


def moment_about(force_x_n: float, force_y_n: float, moment_z_nm: float,
                 handle_m: Sequence[float], point_m: Sequence[float]) -> float:
    """The planar moment about ``point_m`` of a body-frame wrench applied at ``handle_m``."""
    return ((handle_m[0] - point_m[0]) * force_y_n - (handle_m[1] - point_m[1]) * force_x_n
            + moment_z_nm)


def wrench_about_wheel(force_n: Sequence[float], torque_nm: Sequence[float],
                       bias: Sequence[float], mount_yaw_rad: float,
                       handle_m: Sequence[float], wheel_m: Sequence[float]
                       ) -> tuple[float, float, float]:
    """The person's planar wrench in the body frame from one raw sensor sample: bias
    removed, the sensor's mounting yaw undone (:func:`sensor_to_body`, as the HAL does), the
    moment taken about the rigid wheel (:func:`moment_about`, as the controller does)."""
    force = [0.0, 0.0, 0.0]
    torque = [0.0, 0.0, 0.0]
    sensor_to_body(force_n, torque_nm, bias, math.cos(mount_yaw_rad), math.sin(mount_yaw_rad),
                   force, torque)
    return force[0], force[1], moment_about(force[0], force[1], torque[2], handle_m, wheel_m)


@dataclass(frozen=True)
class FtBias:
    bias: tuple[float, ...]          # fx, fy, fz (N), tx, ty, tz (N·m): the reading at rest
    std: tuple[float, ...]           # spread of each channel over the run
    samples: int


def ft_bias(samples: Sequence[Sequence[float]], max_force_std_n: float = 0.5,
            max_torque_std_nm: float = 0.05, min_samples: int = 200) -> FtBias:
    """Mean of 6-channel samples taken with nobody touching the handle.

    A hand on the handle shows as a spread far above the sensor's noise; such a run is
    refused (a constant lean without any tremor cannot be told from a bias: the procedure
    asks for hands off)."""
    if len(samples) < min_samples:
        raise CalibrationError("ft-bias", f"only {len(samples)} samples (need {min_samples}): "
                                          "the sensor did not stream")
    channels = list(zip(*samples, strict=False))
    if len(channels) != 6:
        raise CalibrationError("ft-bias", f"samples have {len(channels)} channels, not 6")
    for k, ch in enumerate(channels):
        if not all(math.isfinite(v) for v in ch):
            raise CalibrationError("ft-bias", f"channel {k} has non-finite values")
    means = tuple(_mean(ch) for ch in channels)
    stds = tuple(_std(ch) for ch in channels)
    names = ("fx", "fy", "fz", "tx", "ty", "tz")
    for k in range(6):
        limit, unit = (max_force_std_n, "N") if k < 3 else (max_torque_std_nm, "N·m")
        if stds[k] > limit:
            raise CalibrationError(
                "ft-bias", f"the handle was touched: {names[k]} varied by {stds[k]:.3f} {unit} "
                           f"(std; sensor noise alone stays under {limit} {unit}). "
                           "Take your hands off the handle and run it again")
    return FtBias(bias=means, std=stds, samples=len(samples))


# --------------------------------------------------------------------------- pivots


@dataclass(frozen=True)
class PivotZero:
    zero_counts: tuple[int, ...]
    spread_deg: tuple[float, ...]     # std of each pivot angle over the part used
    travel_m: float                   # mean wheel travel over the whole push
    heading_change_deg: float         # from the wheels' travel difference


def heading_change_rad(travel_m: Sequence[float], caster_y_m: Sequence[float]) -> float:
    """Turn of the body from the caster wheels' travel (two casters, trailing, aligned):
    each wheel rolls ≈ u − α̇·y_i, so Δα = (d_1 − d_0)/(y_0 − y_1). Casters side by side
    at the same y cannot tell a turn (callers check the geometry first)."""
    return (travel_m[1] - travel_m[0]) / (caster_y_m[0] - caster_y_m[1])


def check_geometry(caster_y_m: Sequence[float]) -> None:
    """The procedures need two casters at different lateral positions."""
    if len(caster_y_m) != 2:
        raise CalibrationError("start", f"{len(caster_y_m)} casters: the procedures are "
                                        "written for two")
    if abs(caster_y_m[0] - caster_y_m[1]) < 1e-3:
        raise CalibrationError("start", "the two casters are at the same lateral position: "
                                        "the wheels cannot tell a turn")


def pivot_zero(travel_m: Sequence[Sequence[float]], pivot_counts: Sequence[Sequence[int]],
               pivot_counts_per_rev: int, caster_y_m: Sequence[float],
               min_travel_m: float = 0.8, max_heading_change_deg: float = 3.0,
               max_spread_deg: float = 0.5) -> PivotZero:
    """Pivot zeros from a straight forward push: ``travel_m[k][i]`` is caster i's wheel
    travel since the start at sample k (signed, forward positive), ``pivot_counts[k][i]``
    its pivot count (unwrapped). Over the second half of the travel the casters have
    trailed into line (their relaxation length is a few trails), so the median count there
    is φ = 0."""
    step = "pivot-zero"
    if len(travel_m) < 10 or len(travel_m) != len(pivot_counts):
        raise CalibrationError(step, f"{len(travel_m)} samples: the robot was not pushed")
    n = len(travel_m[0])
    for k, (row, counts) in enumerate(zip(travel_m, pivot_counts, strict=True)):
        if len(row) != n or len(counts) != n or not all(math.isfinite(v) for v in row):
            raise CalibrationError(step, f"sample {k} is malformed: {row} {counts}")
    final = travel_m[-1]
    for i in range(n):
        if final[i] < 0.0:
            raise CalibrationError(step, f"wheel {i} went {final[i]:+.2f} m: push the robot "
                                         "forwards, handle first (or its encoder counts "
                                         "backwards: run `calibrate encoders`)")
    mean_travel = _mean(final)
    if mean_travel < min_travel_m:
        raise CalibrationError(step, f"pushed only {mean_travel:.2f} m (need {min_travel_m} m): "
                                     "the person stopped pushing too soon")
    turn = math.degrees(heading_change_rad(final, caster_y_m))
    if abs(turn) > max_heading_change_deg:
        raise CalibrationError(step, f"the push was not straight: the robot turned {turn:+.1f}° "
                                     f"(limit ±{max_heading_change_deg}°)")
    half = 0.5 * mean_travel
    used = [k for k, row in enumerate(travel_m) if _mean(row) >= half]
    deg_per_count = 360.0 / pivot_counts_per_rev
    zeros, spreads = [], []
    for i in range(n):
        counts = [pivot_counts[k][i] for k in used]
        zeros.append(int(round(median(counts))))
        spread = _std(counts) * deg_per_count
        spreads.append(spread)
        if spread > max_spread_deg:
            raise CalibrationError(step, f"the push was not straight: caster {i} swung by "
                                         f"{spread:.2f}° (std; limit {max_spread_deg}°)")
    return PivotZero(zero_counts=tuple(zeros), spread_deg=tuple(spreads), travel_m=mean_travel,
                     heading_change_deg=turn)


# --------------------------------------------------------------------------- encoders


@dataclass(frozen=True)
class EncoderCheck:
    wheel_direction: tuple[int, ...]          # +1: counts up rolling forward
    wheel_counts_per_rev: tuple[float, ...]   # measured over the pushed distance
    wheel_error: tuple[float, ...]            # relative to the configured counts per rev
    pivot_direction: tuple[int, ...]          # +1: counts up turning as the geometry says
    turn_deg: float                           # the turn used for the pivot check
    problems: tuple[str, ...]

    @property
    def passed(self) -> bool:
        return not self.problems


def check_encoders(straight_wheel_counts: Sequence[int], distance_m: float,
                   turn_wheel_counts: Sequence[int], turn_pivot_counts: Sequence[float],
                   wheel_radius_m: float, wheel_counts_per_rev: int, pivot_counts_per_rev: int,
                   caster_x_m: Sequence[float], caster_y_m: Sequence[float],
                   tolerance: float = 0.03, min_turn_deg: float = 20.0) -> EncoderCheck:
    """Check all four encoders.

    *Straight*: the robot was pushed straight ahead by ``distance_m`` (measured, e.g. on a
    tape); ``straight_wheel_counts`` are the wheel counters' changes. A trailing caster's
    wheel rolls the same distance, so it must count up by distance/(2πr)·counts-per-rev.

    *Turn*: then pushed round to the left; ``turn_*`` are the changes over the turn, the
    pivot changes relative to the end of the straight part (casters aligned there). The
    turn's direction comes from the wheels (already checked); a trailing caster at ``c``
    (relative to the rigid wheel) swings to φ ≈ atan2(α̇·x_c, u − α̇·y_c), so its pivot
    must move with the sign of α̇·x_c."""
    problems = []
    n = len(straight_wheel_counts)
    directions, cprs, errors = [], [], []
    if not (distance_m > 0.0 and math.isfinite(distance_m)):
        raise CalibrationError("encoders", f"distance_m = {distance_m}: must be > 0")
    if not wheel_radius_m > 0.0:
        raise CalibrationError("encoders", f"wheel_radius_m = {wheel_radius_m}: must be > 0")
    revs = distance_m / (TWO_PI * wheel_radius_m)
    for i, d in enumerate(straight_wheel_counts):
        direction = 1 if d > 0 else -1
        directions.append(direction)
        cpr = abs(d) / revs
        cprs.append(cpr)
        err = cpr / wheel_counts_per_rev - 1.0
        errors.append(err)
        if abs(d) < 0.1 * revs * wheel_counts_per_rev:
            problems.append(f"wheel encoder {i} hardly counted ({d} counts for "
                            f"{distance_m:.2f} m): is it connected?")
            continue
        if direction < 0:
            problems.append(f"wheel encoder {i} counts backwards (swap its A/B channels)")
        if abs(err) > tolerance:
            problems.append(f"wheel encoder {i}: {cpr:.0f} counts/rev measured, "
                            f"{wheel_counts_per_rev} configured ({err:+.1%}; check the wheel "
                            "radius, the encoder resolution or the distance)")
    if (n == 2 and all(abs(e) > tolerance for e in errors)
            and abs(errors[0] - errors[1]) < 0.01):
        # both wheels agree with each other: more likely the distance than two encoders
        problems.append(f"both wheels read {errors[0]:+.1%}: was the robot pushed exactly "
                        f"{distance_m:.2f} m, from mark to mark?")
    # the turn, from the wheels with their measured directions applied
    travel = [directions[i] * turn_wheel_counts[i] / wheel_counts_per_rev * TWO_PI * wheel_radius_m
              for i in range(n)]
    turn = math.degrees(heading_change_rad(travel, caster_y_m))
    pivot_dirs = []
    if abs(turn) < min_turn_deg:
        problems.append(f"turned only {turn:+.1f}° after the straight part (need "
                        f"{min_turn_deg}°): the pivot directions are unchecked")
        pivot_dirs = [0] * n
    else:
        for i in range(n):
            expected = math.copysign(1.0, turn * caster_x_m[i])
            moved = turn_pivot_counts[i]
            if abs(moved) < pivot_counts_per_rev / 360.0:     # under a degree
                problems.append(f"pivot encoder {i} did not move during the turn")
                pivot_dirs.append(0)
                continue
            ok = (moved > 0) == (expected > 0)
            pivot_dirs.append(1 if ok else -1)
            if not ok:
                problems.append(f"pivot encoder {i} counts backwards (swap its A/B channels)")
    return EncoderCheck(wheel_direction=tuple(directions), wheel_counts_per_rev=tuple(cprs),
                        wheel_error=tuple(errors), pivot_direction=tuple(pivot_dirs),
                        turn_deg=turn, problems=tuple(problems))


# --------------------------------------------------------------------------- brakes


def brake_torques(force_n: float, moment_nm: float, speed_m_s: float, accel_m_s2: float,
                  pivot_rad: Sequence[float], damping_n_s_per_m: float, mass_kg: float,
                  wheel_radius_m: float, caster_x_m: Sequence[float],
                  caster_y_m: Sequence[float], turn_rate_rad_s: float = 0.0,
                  turn_accel_rad_s2: float = 0.0, inertia_kgm2: float = 0.0,
                  rot_damping_nms: float = 0.0) -> tuple[float, float]:
    """Both brakes' torque magnitudes from the person's push at (nearly) steady speed,
    going straight (two casters).

    Brake i pulls back at its pivot along its wheel's heading with T_i/r; with the body
    going (nearly) straight the balance along x and about the rigid wheel (eq. 8) is
    ``F − D·u − m·u̇ = Σ T_i cos φ_i / r`` and
    ``M − D_θ·α̇ − J·α̈ = Σ T_i (x_i sin φ_i − y_i cos φ_i) / r``, with c_i = (x_i, y_i)
    relative to w (the person's heading corrections after each current step leave small
    mean α̇, α̈ in a short window; their terms keep them out of the split).
    Two equations, two torques: the moment tells the brakes apart, the force adds them."""
    r = wheel_radius_m
    a00 = math.cos(pivot_rad[0]) / r
    a01 = math.cos(pivot_rad[1]) / r
    a10 = (caster_x_m[0] * math.sin(pivot_rad[0]) - caster_y_m[0] * math.cos(pivot_rad[0])) / r
    a11 = (caster_x_m[1] * math.sin(pivot_rad[1]) - caster_y_m[1] * math.cos(pivot_rad[1])) / r
    b0 = force_n - damping_n_s_per_m * speed_m_s - mass_kg * accel_m_s2
    b1 = moment_nm - rot_damping_nms * turn_rate_rad_s - inertia_kgm2 * turn_accel_rad_s2
    det = a00 * a11 - a01 * a10
    if abs(det) < 1e-9:
        raise CalibrationError("brake-curve", "the casters' moment arms are equal: the brakes "
                                              "cannot be told apart")
    return (b0 * a11 - a01 * b1) / det, (a00 * b1 - a10 * b0) / det


def fit_damping(speeds_m_s: Sequence[float], forces_n: Sequence[float],
                min_speed_span_m_s: float = 0.15) -> tuple[float, float]:
    """``F = D·u + S`` through (speed, force) points at steady speed with no current: the
    viscous part D (N·s/m) and the speed-independent drag S (N; the brakes' residual
    torques over r plus any rolling friction). Needs two speeds at least
    ``min_speed_span_m_s`` apart — at one speed the two cannot be told apart."""
    if len(speeds_m_s) != len(forces_n) or not all(
            math.isfinite(v) for v in list(speeds_m_s) + list(forces_n)):
        raise CalibrationError("brake-curve", f"{len(speeds_m_s)} speeds, {len(forces_n)} "
                                              "forces, all finite, are needed")
    if len(speeds_m_s) < 2 or max(speeds_m_s) - min(speeds_m_s) < min_speed_span_m_s:
        span = (max(speeds_m_s) - min(speeds_m_s)) if speeds_m_s else 0.0
        raise CalibrationError("brake-curve", f"the baseline speeds differ by {span:.2f} m/s "
                                              f"(need {min_speed_span_m_s}): walk slowly, then "
                                              "briskly, as asked")
    return line_fit(speeds_m_s, forces_n)


@dataclass(frozen=True)
class BrakeFit:
    residual_torque_nm: float        # mean branch at 0 A
    gain_nm_per_a: float             # slope of the mean branch below saturation
    hysteresis_nm: float             # falling − rising, mean over the levels where both exist
    current_a: tuple[float, ...]     # the monotone table for BrakeCurve (mean branch)
    torque_nm: tuple[float, ...]
    rising_nm: tuple[float, ...]     # measured, per level in current_a[1:] order …
    falling_nm: tuple[float, ...]    # … (nan where a branch has no point)
    fit_rms_nm: float                # scatter of the mean branch about the line
    saturated_from_a: float | None   # first current of the torque plateau, if reached


def _isotonic(values: Sequence[float]) -> list[float]:
    """Pool-adjacent-violators: the nearest non-decreasing sequence (least squares)."""
    blocks: list[list[float]] = []         # [sum, count]
    for v in values:
        blocks.append([v, 1.0])
        while len(blocks) > 1 and blocks[-2][0] / blocks[-2][1] > blocks[-1][0] / blocks[-1][1]:
            s, c = blocks.pop()
            blocks[-1][0] += s
            blocks[-1][1] += c
    out = []
    for s, c in blocks:
        out.extend([s / c] * int(c))
    return out


def fit_brake_curve(points: Sequence[tuple[float, bool, float]], brake: int,
                    nominal_gain_nm_per_a: float, max_torque_nm: float,
                    min_gain_fraction: float = 0.2) -> BrakeFit:
    """Fit one brake from ``(current_a, rising, torque_nm)`` points of a sweep up from 0 A
    to the top current and back down.

    A play band of width h puts the rising and falling branches at ∓h/2 about the
    hysteresis-free curve: h is the mean gap where both branches were measured, and the
    curve there is their mean. The ends have one branch each (the top is only reached
    rising, 0 A only left falling, the rising 0 A point still inside the band), so they
    are corrected by ±h/2. A straight line through the curve below the saturation plateau
    (levels within 3 % of ``max_torque_nm``, or where the rise per step drops under 60 % of
    the typical step) gives the gain and, extrapolated to 0 A, the residual torque. The
    table keeps the measured curve, made monotone, for the controller's current ↔ torque
    map."""
    step = "brake-curve"
    for c, _, t in points:
        if not (math.isfinite(c) and math.isfinite(t)):
            raise CalibrationError(step, f"brake {brake}: a non-finite measurement ({c} A, "
                                         f"{t} N·m)")
        if t < -0.05:
            raise CalibrationError(step, f"brake {brake}: {t:.3f} N·m measured at {c:.2f} A, "
                                         "below zero: the push was not steady or the F/T "
                                         "bias is off (run ft-bias first)")
    rising = {round(c, 6): t for c, up, t in points if up}
    falling = {round(c, 6): t for c, up, t in points if not up}
    levels = sorted(set(rising) | set(falling))
    if len(levels) < 4:
        raise CalibrationError(step, f"brake {brake}: {len(levels)} current levels (need 4)")
    values = list(rising.values()) + list(falling.values())
    span = max(values) - min(values)
    expected = nominal_gain_nm_per_a * (levels[-1] - levels[0])
    if span < min_gain_fraction * expected:
        raise CalibrationError(step, f"brake {brake} does not respond: its torque changed by "
                                     f"{span:.3f} N·m over {levels[0]:.2f}–{levels[-1]:.2f} A "
                                     f"(expected ≈ {expected:.2f}); check its coil, amplifier "
                                     "and wiring")
    both = [c for c in levels[1:] if c in rising and c in falling]
    # the band's width from the lower levels, far from the plateau: just below it the
    # falling branch can still sit on the plateau's band (τ_max − h/2) instead of its own
    low = [c for c in both if c <= 0.6 * levels[-1]] or both
    hysteresis = max(_mean([falling[c] - rising[c] for c in low]), 0.0) if low else 0.0
    half = 0.5 * hysteresis
    curve = []
    for c in levels[1:]:
        if (c in rising and c in falling
                and abs(falling[c] - rising[c] - hysteresis) <= 0.1 * hysteresis + 0.003):
            curve.append(0.5 * (rising[c] + falling[c]))
        elif c in rising:
            curve.append(rising[c] + half)
        else:
            curve.append(falling[c] - half)
    xs_all = list(levels[1:])
    end = len(xs_all)
    steps = [curve[k] - curve[k - 1] for k in range(1, len(curve))]
    typical = median(steps) if steps else 0.0
    for k, t in enumerate(curve):
        if t >= 0.97 * max_torque_nm or (k >= 1 and steps[k - 1] < 0.6 * typical):
            end = k
            break
    saturated = xs_all[end] if end < len(xs_all) else None
    if saturated is not None and end > 2:
        end -= 1          # the level below the plateau: its falling point may sit on its band
    xs, ys = xs_all[:end], curve[:end]
    if len(xs) < 2:
        raise CalibrationError(step, f"brake {brake}: saturated from {xs_all[min(end, 1)]:.2f} A, "
                                     "too few levels below the plateau to fit (use more levels)")
    gain, residual = line_fit(xs, ys)
    rms = math.sqrt(_mean([(y - residual - gain * x) ** 2 for x, y in zip(xs, ys, strict=True)]))
    if residual < 0.0:
        residual = 0.0
    # the table: residual at 0 A, then the measured curve, monotone and strictly increasing
    table = [max(t, 0.0) for t in _isotonic([residual] + curve)]
    currents = [0.0] + xs_all
    out_c, out_t = [currents[0]], [table[0]]
    for c, t in zip(currents[1:], table[1:], strict=True):
        if t > out_t[-1] + 1e-6:
            out_c.append(c)
            out_t.append(t)
    nan = float("nan")
    return BrakeFit(residual_torque_nm=residual, gain_nm_per_a=gain, hysteresis_nm=hysteresis,
                    current_a=tuple(out_c), torque_nm=tuple(out_t),
                    rising_nm=tuple(rising.get(c, nan) for c in xs_all),
                    falling_nm=tuple(falling.get(c, nan) for c in xs_all),
                    fit_rms_nm=rms, saturated_from_a=saturated)


# --------------------------------------------------------------------------- brake lag


#: the brake lags a calibration may report (s): below 20 ms no powder brake of this size
#: builds its torque even from a forcing current amplifier (a faster reading is a timing
#: fault, and would let the stop rule brake late); above 0.8 s the stop rule's planning
#: (controller.avoid.brake_lag_s ≤ 1 s with its margin) cannot cover it: the robot must
#: not run until the brake is fixed
BRAKE_LAG_RANGE_S = (0.02, 0.8)


@dataclass(frozen=True)
class BrakeLagFit:
    """One current step's fit: the brake force rising from ``force_before_n`` by
    ``force_step_n`` with the first-order time constant ``lag_s``; ``mass_kg`` the mass
    the travel's response to the push says (a check on the robot file's); ``rms_m`` the
    fit's residual on the robot's travel."""

    lag_s: float
    force_before_n: float
    force_step_n: float
    mass_kg: float
    rms_m: float


def _solve(a: list[list[float]], b: list[float]) -> list[float] | None:
    """Gaussian elimination with partial pivoting (None if singular)."""
    n = len(b)
    m = [row[:] + [b[i]] for i, row in enumerate(a)]
    for c in range(n):
        p = max(range(c, n), key=lambda r: abs(m[r][c]))
        if abs(m[p][c]) < 1e-300:
            return None
        m[c], m[p] = m[p], m[c]
        for r in range(c + 1, n):
            f = m[r][c] / m[c][c]
            for k in range(c, n + 1):
                m[r][k] -= f * m[c][k]
    x = [0.0] * n
    for r in range(n - 1, -1, -1):
        x[r] = (m[r][n] - math.fsum(m[r][k] * x[k] for k in range(r + 1, n))) / m[r][r]
    return x


def _integral(values: Sequence[float], dt: float) -> list[float]:
    """The running integral at each sample (0 at the first), by the trapezoid rule: the
    samples' own timing is known to a sample (the state is read, then the command
    written), and the symmetric rule halves that ambiguity."""
    out, total = [0.0], 0.0
    for k in range(1, len(values)):
        total += 0.5 * (values[k - 1] + values[k]) * dt
        out.append(total)
    return out[:len(values)]


def _least_squares(basis: Sequence[Sequence[float]], target: Sequence[float]
                   ) -> tuple[list[float], float] | None:
    """Coefficients and RMS residual; the columns scaled to unit norm first (the basis
    spans metres to seconds⁴·N), with a ridge far below any signal so that a collinear
    pair (a push that hardly varied) still solves."""
    n = len(target)
    norms = [math.sqrt(math.fsum(v * v for v in col)) or 1.0 for col in basis]
    cols = [[v / s for v in col] for col, s in zip(basis, norms, strict=True)]
    g = [[math.fsum(ci[k] * cj[k] for k in range(n)) for cj in cols] for ci in cols]
    for i in range(len(g)):
        g[i][i] += 1e-12
    rhs = [math.fsum(ci[k] * target[k] for k in range(n)) for ci in cols]
    coef = _solve(g, rhs)
    if coef is None:
        return None
    err = [target[k] - math.fsum(coef[j] * cols[j][k] for j in range(len(cols)))
           for k in range(n)]
    return ([c / s for c, s in zip(coef, norms, strict=True)],
            math.sqrt(math.fsum(e * e for e in err) / n))


def brake_lag_residual(period_s: float, travel_m: Sequence[float], force_n: Sequence[float],
                       step_index: int, damping_n_s_per_m: float, lag_s: float
                       ) -> tuple[float, float, float, float]:
    """For a trial lag: the least-squares (force before, force step, mass) and the fit's
    RMS on the travel. Twice integrated, the robot's x dynamics m·ẍ = F_h − D·ẋ − F_b
    (eq. 8) read ``x = x₀ + u₀·t + c·(∬F_h − D·∫(x − x₀)) − c·F₀·t²/2 − c·ΔF·∬s(t)``
    with ``c = 1/m`` and s the lag's unit rise: linear in (x₀, u₀, c, c·F₀, c·ΔF) given the
    lag and D, with no derivative of the measured travel. The mass is fitted, not taken
    from the robot file: the push's share of the travel scales with 1/m, and a wrong m
    would be taken up by the brake's terms and move the lag. D is given (the robot file's):
    fitted too, it took up the single brake's turn and read a slow brake's lag 10 % long;
    given 5 N·s/m wrong, it moves the lag by some 4 %."""
    n = len(travel_m)
    dt = period_s
    x0 = travel_m[0]
    t = [k * dt for k in range(n)]
    pushed = _integral(_integral(force_n, dt), dt)
    damped = _integral([x - x0 for x in travel_m], dt)
    driven = [pushed[k] - damping_n_s_per_m * damped[k] for k in range(n)]
    ramp = _integral(_integral([1.0] * n, dt), dt)
    rise = _integral(_integral(
        [0.0 if k < step_index else 1.0 - math.exp(-(k - step_index) * dt / lag_s)
         for k in range(n)], dt), dt)
    basis = [[1.0] * n, t, driven, [-v for v in ramp], [-v for v in rise]]
    solved = _least_squares(basis, travel_m)
    if solved is None:
        return (0.0, 0.0, math.inf, math.inf)
    coef, rms = solved
    c = coef[2]
    if not c > 0.0:
        return (0.0, 0.0, math.inf, rms)
    return (coef[3] / c, coef[4] / c, 1.0 / c, rms)


def fit_brake_lag(period_s: float, travel_m: Sequence[float], force_n: Sequence[float],
                  step_index: int, damping_n_s_per_m: float, min_lag_s: float = 0.005,
                  max_lag_s: float = 1.0, min_step_n: float = 5.0) -> BrakeLagFit:
    """A brake's torque lag from one current step while the robot is walked: the travel
    (the casters' mean, which is the rigid wheel's along x), the person's push along x
    (the F/T sensor; a constant bias is one with the force before the step) and the step's
    sample index. The brake's force along the travel is modelled as a first-order lag
    behind the step (its coil's own lag included, as the controller plans with it); the
    lag is the one whose least-squares fit of the travel is best (:func:`brake_lag_residual`,
    the mass fitted with it): a log-spaced scan, then golden-section refinement. A step that
    gave no force, a push the travel does not follow (no positive mass), or a lag at the
    search's bounds, is an error."""
    if not (len(travel_m) == len(force_n) and 0 < step_index < len(travel_m) - 10):
        raise CalibrationError("brake-lag", "too few samples around the current step")
    def cost(log_lag: float) -> float:
        return brake_lag_residual(period_s, travel_m, force_n, step_index,
                                  damping_n_s_per_m, math.exp(log_lag))[3]
    lo, hi = math.log(min_lag_s), math.log(max_lag_s)
    grid = [lo + (hi - lo) * k / 24 for k in range(25)]
    costs = [cost(g) for g in grid]
    best = min(range(len(grid)), key=costs.__getitem__)
    a, b = grid[max(best - 1, 0)], grid[min(best + 1, len(grid) - 1)]
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - ratio * (b - a), a + ratio * (b - a)
    fc, fd = cost(c), cost(d)
    for _ in range(30):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - ratio * (b - a)
            fc = cost(c)
        else:
            a, c, fc = c, d, fd
            d = a + ratio * (b - a)
            fd = cost(d)
    lag = math.exp(0.5 * (a + b))
    before, step, mass, rms = brake_lag_residual(period_s, travel_m, force_n, step_index,
                                                 damping_n_s_per_m, lag)
    if not math.isfinite(mass):
        raise CalibrationError("brake-lag", "the travel does not follow the push (no positive "
                                            "mass fits it): keep a hand on the handle and walk "
                                            "steadily")
    if step < min_step_n:
        raise CalibrationError("brake-lag", f"the current step gave {step:.1f} N of braking "
                                            f"(need ≥ {min_step_n:g} N): is the brake wired?")
    if lag <= min_lag_s * 1.05 or lag >= max_lag_s / 1.05:
        raise CalibrationError("brake-lag", f"the lag fits at the search's bound ({lag:.3f} s, "
                                            f"{min_lag_s:g}–{max_lag_s:g} s): keep walking "
                                            "steadily through each step")
    low, high = BRAKE_LAG_RANGE_S
    if lag < low:
        raise CalibrationError("brake-lag", f"a lag of {lag * 1000:.1f} ms is faster than a "
                                            f"powder brake builds its torque (≥ {low:g} s): "
                                            "check the amplifier and the loop's timing")
    if lag > high:
        raise CalibrationError("brake-lag", f"a lag of {lag:.3f} s is slower than the stop "
                                            f"rule can plan for (≤ {high:g} s): the brake or "
                                            "its amplifier needs fixing before the robot runs")
    return BrakeLagFit(lag_s=lag, force_before_n=before, force_step_n=step, mass_kg=mass,
                       rms_m=rms)
