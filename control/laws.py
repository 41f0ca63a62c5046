"""Control laws as a virtual force at the representative point (paper eq. 19–30).

Both laws produce a world-frame force ``F`` at ``P = w + R·e_x``; it is mapped to the
desired brake wrench about the rigid wheel (derivations.md, "Control laws"):

    F_d = [F·e_x ,  R·(F·e_y)]

which reproduces eq. (22)–(23) exactly for ``F = (0, f_p)``; the lateral part of ``F`` along
``e_y`` at ``P`` is a moment ``R·F·e_y`` about ``w``, the rest is taken by the rigid wheel.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .parameters import RobotParameters


def virtual_force_to_wrench(
    force_world_n: Sequence[float], heading_rad: float, representative_distance_m: float
) -> tuple[float, float]:
    """Map a world force at P to ``F_d = (f, n)``: force along x (N), moment about w (N·m)."""
    fx, fy = force_world_n[0], force_world_n[1]
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return (fx * c + fy * s, representative_distance_m * (-fx * s + fy * c))


def printed_wrench_eq27_30(
    force_world_n: Sequence[float], heading_rad: float, representative_distance_m: float
) -> tuple[float, float]:
    """Eq. (27)–(30) exactly as printed, kept only to show its erratum in the tests.

    ``f = −F_R cos Δα``, ``n = R F_R sin Δα``, ``Δα = α − atan(F_x/F_y)``: quadrant-ambiguous
    (F and −F give the same Δα) and inconsistent with eq. (22)–(23).
    """
    fx, fy = force_world_n[0], force_world_n[1]
    magnitude = math.hypot(fx, fy)
    delta = heading_rad - math.atan(fx / fy)
    return (-magnitude * math.cos(delta), representative_distance_m * magnitude * math.sin(delta))


# ------------------------------------------------------------------------ path tracking


def path_reference(
    x_m: float, x_rate_m_s: float, period_m: float = 4.0, amplitude_m: float = 0.25
) -> tuple[float, float]:
    """Desired lateral position and velocity on the cosine path (eq. 19, 20).

    ``y_des = b·cos(2πx/a) − b``, ``ẏ_des = −(2πb·ẋ/a)·sin(2πx/a)`` (erratum: the printed
    eq. 20 has the wrong sign). Defaults ``a = 4.0 m``, ``b = 0.25 m``: the printed
    ``b = 4.0 m, a = 0.25 m`` are swapped (derivations.md).
    """
    k = 2.0 * math.pi / period_m
    return (
        amplitude_m * math.cos(k * x_m) - amplitude_m,
        -amplitude_m * k * x_rate_m_s * math.sin(k * x_m),
    )


def path_force(
    y_m: float, y_rate_m_s: float, y_des_m: float, y_rate_des_m_s: float,
    kp_n_per_m: float, kd_n_s_per_m: float,
) -> tuple[float, float]:
    """The world force ``F = (0, f_p)`` of eq. (21), ``f_p = −K_p(y − y_des) − K_d(ẏ − ẏ_des)``."""
    return (0.0, -kp_n_per_m * (y_m - y_des_m) - kd_n_s_per_m * (y_rate_m_s - y_rate_des_m_s))


# ------------------------------------------------------------------ potential field


def potential(distance_m: float, influence_m: float, gain: float) -> float:
    """Eq. (24): ``U = k(1 + cos(πρ/ρ0))`` for ``ρ ≤ ρ0``, else 0 (ρ clamped at 0)."""
    if distance_m > influence_m:
        return 0.0
    rho = max(distance_m, 0.0)
    return gain * (1.0 + math.cos(math.pi * rho / influence_m))


def potential_force(
    point_m: Sequence[float],
    obstacles: Sequence[Sequence[float]],
    influence_m: float,
    gain: float,
    inflation_m: float = 0.0,
) -> tuple[float, float]:
    """``F = −∇U`` at ``point_m`` (world), summed over circular obstacles (eq. 25–26).

    Each obstacle is ``(x, y, radius)``; ``ρ`` is the distance from the point to its surface.
    Erratum eq. (26): ``F = (kπ/ρ0)·sin(πρ/ρ0)·∇ρ`` with ``∇ρ`` the unit vector from the
    nearest obstacle point to P (the printed factor ``ρ`` should be that unit vector).
    Summing per-obstacle potentials (rather than taking only the nearest) keeps F continuous
    where two obstacles are equally near; with one obstacle within ρ0 the two agree.
    Inside an obstacle's centre the direction is undefined and that obstacle adds nothing.
    ``inflation_m`` grows every obstacle by that much (a configuration-space margin for the
    robot's body, which trails P; 0 = the paper's ρ).
    """
    px, py = point_m[0], point_m[1]
    fx = fy = 0.0
    scale = gain * math.pi / influence_m
    for ox, oy, radius in obstacles:
        dx, dy = px - ox, py - oy
        centre_distance = math.hypot(dx, dy)
        rho = centre_distance - radius - inflation_m
        if rho > influence_m or centre_distance == 0.0:
            continue
        magnitude = scale * math.sin(math.pi * max(rho, 0.0) / influence_m)
        fx += magnitude * dx / centre_distance
        fy += magnitude * dy / centre_distance
    return (fx, fy)


def representative_point(
    pose: Sequence[float], rigid_wheel_m: Sequence[float], representative_distance_m: float
) -> tuple[float, float]:
    """World position of ``P = w + R·e_x`` for the frame-origin pose ``(x, y, α)``."""
    x, y, alpha = pose[0], pose[1], pose[2]
    c, s = math.cos(alpha), math.sin(alpha)
    px = rigid_wheel_m[0] + representative_distance_m
    py = rigid_wheel_m[1]
    return (x + c * px - s * py, y + s * px + c * py)


def representative_point_velocity(
    twist: Sequence[float], heading_rad: float, rigid_wheel_m: Sequence[float],
    representative_distance_m: float,
) -> tuple[float, float]:
    """World velocity of ``P = w + R·e_x`` for the body twist ``(v_x, v_y, α̇)`` of the frame
    origin: the body velocity of P, ``v_o + α̇ ẑ × p``, rotated by the heading α."""
    wz = twist[2]
    px = rigid_wheel_m[0] + representative_distance_m
    py = rigid_wheel_m[1]
    bvx = twist[0] - wz * py
    bvy = twist[1] + wz * px
    c, s = math.cos(heading_rad), math.sin(heading_rad)
    return (c * bvx - s * bvy, s * bvx + c * bvy)


# ------------------------------------------------------------------------- stop rule


def footprint_clearance(
    pose: Sequence[float],
    footprint_m: Sequence[float],
    obstacles: Sequence[Sequence[float]],
) -> float:
    """Smallest distance from the robot's footprint to any obstacle's surface (m).

    ``pose`` is the frame origin's world pose ``(x, y, α)``; ``footprint_m`` the body-frame
    rectangle ``(x_min, x_max, y_min, y_max)``; obstacles are circles ``(x, y, radius)``.
    Negative when they overlap; ``inf`` with no obstacles. This is what the stop rule uses:
    the potential's force vanishes at contact (derivations.md, "Weakness"), so an
    independent rule brakes to a stop when this falls below a clearance.
    """
    x, y, alpha = pose[0], pose[1], pose[2]
    c, s = math.cos(alpha), math.sin(alpha)
    x0, x1, y0, y1 = footprint_m[0], footprint_m[1], footprint_m[2], footprint_m[3]
    best = math.inf
    for ox, oy, radius in obstacles:
        dx, dy = ox - x, oy - y
        bx, by = c * dx + s * dy, -s * dx + c * dy
        gap_x = x0 - bx if bx < x0 else (bx - x1 if bx > x1 else 0.0)
        gap_y = y0 - by if by < y0 else (by - y1 if by > y1 else 0.0)
        if gap_x == 0.0 and gap_y == 0.0:
            d = -min(bx - x0, x1 - bx, by - y0, y1 - by) - radius
        else:
            d = math.hypot(gap_x, gap_y) - radius
        if d < best:
            best = d
    return best


def braking_capacity_n(
    params: RobotParameters,
    pivot_angles_rad: Sequence[float],
    twist: Sequence[float],
    min_speed_m_s: float = 0.05,
) -> float:
    """The force all brakes at τ_max exert against the travel, from the casters' true
    geometry (N).

    Brake i resists its wheel's rolling: a force ``F = τ_max/r`` along its heading
    ``h_i = (cos φ_i, sin φ_i)``, against the sign of its rolling speed ``h_i·v_ci`` (``v_ci``
    the body twist at its pivot, the turn included). The capacity is the net of these
    forces against the travel direction ``u`` of the body origin,
    ``Σ F·sign(h_i·v_ci)·(h_i·u)``, clipped to ``[0, n·F]``: a brake whose wheel turns the
    other way (a spin) pushes along the travel and counts against it, and energy taken out
    of a turn never counts as stopping the travel. Not turning, that is ``Σ F·|h_i·u|``:
    80 N → 69 N with both casters at 30° on the paper robot. Below ``min_speed_m_s`` the
    direction is not known: the casters' projections on the body's x axis. Trailing
    casters swing towards the travel as the robot rolls, so the capacity of the current
    angles is the worst of the braking time while the travel keeps its direction."""
    f = params.brake_max_torque_nm / params.wheel_radius_m
    top = f * params.caster_count
    vx, vy, wz = twist[0], twist[1], twist[2]
    speed = math.hypot(vx, vy)
    total = 0.0
    if speed < min_speed_m_s:
        for phi in pivot_angles_rad:
            total += f * abs(math.cos(phi))
        return total
    ux, uy = vx / speed, vy / speed
    for i, (cx, cy) in enumerate(params.caster_pivots_m):
        c, s = math.cos(pivot_angles_rad[i]), math.sin(pivot_angles_rad[i])
        rolling = c * (vx - wz * cy) + s * (vy + wz * cx)
        along = c * ux + s * uy
        if rolling > 0.0:
            total += f * along
        elif rolling < 0.0:
            total -= f * along
    return 0.0 if total < 0.0 else (top if total > top else total)


def stopping_distance(
    closing_speed_m_s: float,
    push_n: float,
    max_brake_force_n: float,
    mass_kg: float,
    brake_lag_s: float,
    min_deceleration_m_s2: float = 0.2,
) -> float:
    """Distance the robot closes in on an obstacle before the brakes stop it (m).

    The stop rule adds this to its clearance: ``v·t_lag`` while the brakes build up, then
    ``v²/(2a)`` with ``a = (F_brake,max − |F_push|)/m``. If the person out-pushes the brakes,
    ``a`` is floored at ``min_deceleration_m_s2``, so the rule acts as early as it can. Only
    the closing speed (how fast the clearance shrinks) counts: passing is not approaching.
    """
    return braking_distance(closing_speed_m_s, (max_brake_force_n - abs(push_n)) / mass_kg,
                            brake_lag_s, min_deceleration_m_s2)


def braking_distance(
    closing_speed_m_s: float,
    deceleration_m_s2: float,
    brake_lag_s: float,
    min_deceleration_m_s2: float = 0.2,
) -> float:
    """``v·t_lag + v²/(2a)``: the distance closed at ``closing_speed_m_s`` while the brakes
    build up over their lag and then decelerate the robot at ``deceleration_m_s2`` (floored
    at ``min_deceleration_m_s2``: a push the brakes cannot beat makes the rule act as early
    as it can). A first-order lag of time constant τ loses exactly ``v·τ`` of travel."""
    v = closing_speed_m_s if closing_speed_m_s > 0.0 else 0.0
    decel = deceleration_m_s2
    if not decel >= min_deceleration_m_s2:          # (a NaN is the floor too)
        decel = min_deceleration_m_s2
    return v * brake_lag_s + v * v / (2.0 * decel)


def barrier_distance_m(closing_speed_m_s: float, deceleration_m_s2: float,
                       brake_lag_s: float, lag_accel_m_s2: float = 0.0,
                       min_deceleration_m_s2: float = 0.2) -> float:
    """The stop barrier's stopping distance: the robot may go on accelerating at
    ``lag_accel_m_s2`` (the push and the slope, no brake yet) over the brakes' lag τ, then
    decelerates at ``a`` from the speed it reached:
    ``v·τ + ½·a_p·τ² + (v + a_p·τ)²/(2a)`` (with ``a_p`` = 0: :func:`braking_distance`)."""
    v = closing_speed_m_s if closing_speed_m_s > 0.0 else 0.0
    decel = deceleration_m_s2
    if not decel >= min_deceleration_m_s2:
        decel = min_deceleration_m_s2
    ap = lag_accel_m_s2 if lag_accel_m_s2 > 0.0 else 0.0
    reached = v + ap * brake_lag_s
    return v * brake_lag_s + 0.5 * ap * brake_lag_s * brake_lag_s + reached * reached / (
        2.0 * decel)


def barrier_deceleration_m_s2(
    barrier_m: float,
    closing_speed_m_s: float,
    deceleration_m_s2: float,
    brake_lag_s: float,
    rate_per_s: float,
    lag_accel_m_s2: float = 0.0,
    min_deceleration_m_s2: float = 0.2,
) -> float:
    """The least deceleration that keeps the stop barrier ``h = c − c_min − d(v)`` (``d``
    the :func:`barrier_distance_m` at the closing speed ``v``) from falling faster than
    ``−γ·h`` (Ames et al., IEEE TAC 2017: ``ḣ ≥ −γ·h`` keeps ``h ≥ 0``): with ``ċ = −v``
    and ``d′(v) = τ + (v + a_p·τ)/a``, ``ḣ = −v − d′(v)·v̇``, so

        v̇ ≤ −(v − γ·h)/(τ + (v + a_p·τ)/a),

    i.e. a deceleration of at least that when positive, else none
    (docs/control.md#the-stop-barrier). ``a`` and ``a_p`` are taken as constant."""
    v = closing_speed_m_s if closing_speed_m_s > 0.0 else 0.0
    decel = deceleration_m_s2
    if not decel >= min_deceleration_m_s2:
        decel = min_deceleration_m_s2
    ap = lag_accel_m_s2 if lag_accel_m_s2 > 0.0 else 0.0
    need = v - rate_per_s * barrier_m
    if not (need > 0.0 and v > 0.0):
        # (standing, there is nothing to decelerate: inside d(0) — a shown push the lag
        # would let act — no braking lifts h, and the barrier asks braking against any
        # motion there, holding the robot off)
        return 0.0
    return need / (brake_lag_s + (v + ap * brake_lag_s) / decel)


# ------------------------------------------------------------- moment-first path law


def cosine_path_shape(x_m: float, period_m: float, amplitude_m: float
                      ) -> tuple[float, float, float]:
    """``(θ_p, κ, κ′)`` of the path ``y = b·cos(kx) − b`` (eq. 19) at ``x``: its angle
    ``atan(y′)`` (rad), its signed curvature ``y″/(1 + y′²)^{3/2}`` (1/m, + turning left
    walked along +x) and the curvature's rate per metre of arc ``dκ/ds`` (1/m²)."""
    k = 2.0 * math.pi / period_m
    s, c = math.sin(k * x_m), math.cos(k * x_m)
    y1 = -amplitude_m * k * s
    y2 = -amplitude_m * k * k * c
    y3 = amplitude_m * k * k * k * s
    g = 1.0 + y1 * y1
    root = math.sqrt(g)
    kappa = y2 / (g * root)
    # dκ/dx = (y‴·g − 3·y′·y″²)/g^{5/2}; ds/dx = √g
    kappa_rate = (y3 * g - 3.0 * y1 * y2 * y2) / (g * g * root) / root
    return (math.atan(y1), kappa, kappa_rate)


def path_error_state(px: float, py: float, pvx: float, pvy: float, period_m: float,
                     amplitude_m: float) -> tuple[float, float, float, float]:
    """P's error from the cosine path, to first order in e·κ: ``(e, ė, θ_p, v_t)`` — the
    normal distance ``(y − y_ref(x))·cos θ_p`` (+ left), its rate ``v_P·n_p``, the path's
    angle at P's x and P's speed along the path ``v_P·t_p``."""
    theta, _, _ = cosine_path_shape(px, period_m, amplitude_m)
    y_ref = path_reference(px, 0.0, period_m, amplitude_m)[0]
    ct, st = math.cos(theta), math.sin(theta)
    return ((py - y_ref) * ct, -pvx * st + pvy * ct, theta, pvx * ct + pvy * st)


def path_yaw_acceleration(
    lateral_error_m: float,
    lateral_rate_m_s: float,
    relative_heading_rad: float,
    speed_m_s: float,
    yaw_rate_rad_s: float,
    tangential_speed_m_s: float,
    curvature_per_m: float,
    representative_distance_m: float,
    kp_per_s2: float,
    kd_per_s: float,
    max_approach_m_s: float = math.inf,
) -> float:
    """The yaw acceleration α̈ that gives P's error normal to the path the dynamics
    ``ë = −k_d·(ė − ė_d)``, ``ė_d = −(k_p/k_d)·e`` clipped to ``±max_approach_m_s``
    (unclipped: ``ë = −k_p·e − k_d·ė``; docs/control.md#the-moment-first-path-law). The
    clip bounds the angle P comes back to the path at, so a large error is closed along a
    straight line at that angle rather than by a turn the brakes cannot stop in time.

    The rigid wheel ``w`` rolls along the heading at ``u`` (no side slip), so
    ``P = w + R·e_x`` accelerates as ``a_P = (u̇ − Rα̇²)·e_x + (uα̇ + Rα̈)·e_y``. With
    ``β = α − θ_p`` the heading relative to the path, the normal component is
    ``a_n = (u̇ − Rα̇²)·sin β + (uα̇ + Rα̈)·cos β`` and the error's second derivative
    ``ë = a_n − κ·v_t²`` (``v_t`` P's speed along the path: the path's own centripetal
    term, the curvature feedforward). Solving for α̈ (``u̇`` is the person's and left out;
    ``cos β`` is floored at 0.2, beyond which no moment turns P usefully):

        α̈ = [−k_p·e − k_d·ė + κ·v_t² + Rα̇²·sin β − uα̇·cos β] / (R·cos β)
    """
    cb = math.cos(relative_heading_rad)
    if cb < 0.2:
        cb = 0.2
    sb = math.sin(relative_heading_rad)
    r = representative_distance_m
    approach = -kp_per_s2 / kd_per_s * lateral_error_m if kd_per_s > 0.0 else 0.0
    if approach > max_approach_m_s:
        approach = max_approach_m_s
    elif approach < -max_approach_m_s:
        approach = -max_approach_m_s
    wanted = (-kd_per_s * (lateral_rate_m_s - approach)
              + curvature_per_m * tangential_speed_m_s * tangential_speed_m_s
              + r * yaw_rate_rad_s * yaw_rate_rad_s * sb
              - speed_m_s * yaw_rate_rad_s * cb)
    return wanted / (r * cb)
