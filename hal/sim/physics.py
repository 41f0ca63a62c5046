"""Planar rigid-body physics of the robot and its powder brakes (paper eq. 8–9).

Written from first principles and on its own: it shares only the geometry object with the
controller, never its kinematics or allocation, so a mistake in one cannot hide in the
other.

Model
-----
* The mass is lumped at the rigid wheel ``w`` (the paper's assumption), which rolls along
  the body x axis without lateral slip. The generalised velocities are ``u`` (speed of
  ``w`` along x) and ``α̇``; the lateral constraint force at ``w`` has no moment about ``w``,
  so eq. (8) holds exactly: ``m·u̇ + D·u = f``, ``J·α̈ + D_θ·α̇ = n``.
* Each trailing caster is massless and swivels freely, so its contact transmits force only
  along the wheel heading ``h`` and its pivot angle follows from rolling without slip:
  ``φ̇ = (n·v_c)/s − α̇`` with ``v_c`` the pivot's velocity.
* The brake's torque opposes the wheel's rotation. Its magnitude follows the coil current
  through two first-order lags (amplifier/coil, then powder), plus an optional play
  (hysteresis) band, saturates at the brake's τ_max and never drops below the residual
  torque. At rest the sign is smoothly regularised: ``τ = −T·sat(ω/ω_ε)``, a stiff damper
  inside ``|ω| < ω_ε`` that holds the wheel (creep ≤ ω_ε). The stiff part is integrated
  linearly-implicitly (its Jacobian is in the step), so the 1 kHz step stays stable.
* The person's force acts at the handle; its component along x and its moment about ``w``
  drive the robot, the lateral component is taken by the rigid wheel.
* The floor may slope (:class:`Floor`): gravity's pull along the floor, ``m·g·sin θ``
  downhill, acts at the lumped mass (at ``w``), so only its part along x drives the robot.
  The casters and the rigid wheel share the weight evenly, and its tyre transmits at most ``μ·N``: a
  brake torque beyond ``μ·N·r`` locks the wheel (the floor's friction, not the brake, sets
  the force, and the encoder stops turning while the robot slides on); below that the tyre
  creeps, the wheel turning slower than it rolls by ``slip_at_limit`` × (force / μN).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from control import RobotParameters

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class Floor:
    """The floor under the simulated robot (defaults: level, tyres that never slip)."""

    slope_rad: float = 0.0
    downhill_rad: float = 0.0        # world direction the floor falls away towards
    friction: float = math.inf       # tyre-floor μ of the casters
    slip_at_limit: float = 0.0       # creep ratio of a caster tyre at the friction limit


@dataclass(frozen=True)
class BrakeTruth:
    """The simulated brakes' true properties (may differ from the controller's belief)."""

    residual_torque_nm: float
    gain_nm_per_a: float
    max_torque_nm: float
    current_lag_s: float
    torque_lag_s: float
    hysteresis_nm: float
    rest_band_rad_s: float


class RobotPhysics:
    """State and integrator of the robot. World pose ``(x_m, y_m, heading_rad)`` is that of
    the frame origin (midway between the pivots); pivot angles relative to the body."""

    def __init__(self, params: RobotParameters, brakes: BrakeTruth | tuple[BrakeTruth, ...],
                 pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
                 pivot_angles_rad: tuple[float, ...] | None = None,
                 floor: Floor | None = None) -> None:
        n = params.caster_count
        self.params = params
        floor = floor or Floor()
        self.floor = floor
        # gravity along the floor, and the most torque a caster's tyre passes to the floor
        self.downhill_force_n = params.mass_kg * GRAVITY_M_S2 * math.sin(floor.slope_rad)
        self.downhill_rad = floor.downhill_rad
        # the weight shared by the casters and the rigid wheel
        normal = params.mass_kg * GRAVITY_M_S2 * math.cos(floor.slope_rad) / (n + 1)
        self.grip_torque_nm = floor.friction * normal * params.wheel_radius_m
        self.slip_at_limit = floor.slip_at_limit
        self.skidding = [False] * n
        # one truth for every brake, or one each (brakes of one model still differ)
        self.brakes = tuple(brakes) if isinstance(brakes, (tuple, list)) else (brakes,) * n
        if len(self.brakes) != n:
            raise ValueError(f"{len(self.brakes)} brake truths for {n} casters")
        self.n = n
        self.r = params.wheel_radius_m
        self.s = params.caster_offset_m
        self.wx, self.wy = params.rigid_wheel_m
        # pivot positions relative to the rigid wheel
        self.rel_x = [cx - self.wx for cx, _ in params.caster_pivots_m]
        self.rel_y = [cy - self.wy for _, cy in params.caster_pivots_m]
        self.mass = params.mass_kg
        self.inertia = params.inertia_kgm2
        self.damping = params.damping_n_s_per_m
        self.damping_rot = params.damping_n_m_s_per_rad
        self.x_m, self.y_m, self.heading_rad = pose
        self.speed_m_s = 0.0          # u, of the rigid wheel along body x
        self.turn_rate_rad_s = 0.0    # α̇
        self.pivot_angle_rad = list(pivot_angles_rad) if pivot_angles_rad else [0.0] * n
        self.wheel_angle_rad = [0.0] * n
        self.wheel_rate_rad_s = [0.0] * n
        self.coil_current_a = [0.0] * n
        self.torque_magnitude_nm = [b.residual_torque_nm for b in self.brakes]
        self._hyst_nm = [b.residual_torque_nm for b in self.brakes]
        self.brake_torque_nm = [0.0] * n      # signed torque on each wheel, last step
        self.brake_force_n = 0.0              # generalised brake force, last step
        self.brake_moment_nm = 0.0
        self.work_j = 0.0                     # energy the brakes took out (≥ 0)
        self._update_wheel_rates()

    def settle(self, current_a: Sequence[float]) -> None:
        """Coil currents and torque magnitudes as if ``current_a`` had been applied for long."""
        for i, b in enumerate(self.brakes):
            current = max(current_a[i], 0.0)
            self.coil_current_a[i] = current
            torque = min(b.residual_torque_nm + b.gain_nm_per_a * current, b.max_torque_nm)
            self.torque_magnitude_nm[i] = self._hyst_nm[i] = torque

    # ------------------------------------------------------------------ kinematics
    def pivot_velocity(self, i: int, u: float, wz: float) -> tuple[float, float]:
        """Body-frame velocity of pivot i: v_w + α̇ ẑ × (c_i − w), with v_w = (u, 0)."""
        return (u - wz * self.rel_y[i], wz * self.rel_x[i])

    def _update_wheel_rates(self) -> None:
        u, wz = self.speed_m_s, self.turn_rate_rad_s
        for i in range(self.n):
            vx, vy = self.pivot_velocity(i, u, wz)
            phi = self.pivot_angle_rad[i]
            self.wheel_rate_rad_s[i] = (math.cos(phi) * vx + math.sin(phi) * vy) / self.r

    def origin_velocity(self) -> tuple[float, float, float]:
        """Body twist of the frame origin (v_x, v_y, α̇)."""
        u, wz = self.speed_m_s, self.turn_rate_rad_s
        # o − w = (−w_x, −w_y); v_o = v_w + α̇ ẑ×(o − w)
        return (u + wz * self.wy, -wz * self.wx, wz)

    # ------------------------------------------------------------------- dynamics
    def step(self, dt: float, current_command_a: Sequence[float], handle_force_x_n: float,
             handle_force_y_n: float, handle_moment_nm: float, handle_x_m: float,
             handle_y_m: float) -> None:
        """Advance by ``dt`` with the coil current commands and the person's wrench at the
        handle (body frame: force components and moment about the vertical axis)."""
        n = self.n
        # 1. coil currents and torque magnitudes (exact first-order lags over dt)
        for i in range(n):
            b = self.brakes[i]
            kc = 1.0 - math.exp(-dt / b.current_lag_s) if b.current_lag_s > 0 else 1.0
            kt = 1.0 - math.exp(-dt / b.torque_lag_s) if b.torque_lag_s > 0 else 1.0
            cmd = current_command_a[i]
            self.coil_current_a[i] += (cmd - self.coil_current_a[i]) * kc
            static = b.residual_torque_nm + b.gain_nm_per_a * max(self.coil_current_a[i], 0.0)
            if static > b.max_torque_nm:
                static = b.max_torque_nm
            if b.hysteresis_nm > 0.0:          # play operator: follows only beyond ±h/2
                half = 0.5 * b.hysteresis_nm
                if static > self._hyst_nm[i] + half:
                    self._hyst_nm[i] = static - half
                elif static < self._hyst_nm[i] - half:
                    self._hyst_nm[i] = static + half
                static = max(self._hyst_nm[i], b.residual_torque_nm)
            self.torque_magnitude_nm[i] += (static - self.torque_magnitude_nm[i]) * kt

        # 2. generalised forces at the current velocity, and the brake Jacobian
        u, wz = self.speed_m_s, self.turn_rate_rad_s
        person_f = handle_force_x_n
        # moment about w of the handle force, plus the person's pure moment
        person_n = ((handle_x_m - self.wx) * handle_force_y_n
                    - (handle_y_m - self.wy) * handle_force_x_n + handle_moment_nm)
        force = person_f - self.damping * u
        if self.downhill_force_n:
            force += self.downhill_force_n * math.cos(self.downhill_rad - self.heading_rad)
        moment = person_n - self.damping_rot * wz
        k00 = -self.damping
        k11 = -self.damping_rot
        k01 = 0.0
        brake_f = brake_n = 0.0
        for i in range(n):
            eps = self.brakes[i].rest_band_rad_s
            phi = self.pivot_angle_rad[i]
            c, s = math.cos(phi), math.sin(phi)
            vx, vy = self.pivot_velocity(i, u, wz)
            omega = (c * vx + s * vy) / self.r
            mag = self.torque_magnitude_nm[i]
            # the tyre passes at most μ·N·r; a moving wheel braked beyond that locks
            grip = self.grip_torque_nm
            self.skidding[i] = mag > grip and abs(omega) > eps
            if mag > grip:
                mag = grip
            ratio = omega / eps
            if ratio > 1.0:
                tau, slope = -mag, 0.0
            elif ratio < -1.0:
                tau, slope = mag, 0.0
            else:
                tau, slope = -mag * ratio, -mag / eps
            self.brake_torque_nm[i] = tau
            # force on the robot at the pivot, along h; its x part and moment about w
            fx, fy = tau / self.r * c, tau / self.r * s
            fn = self.rel_x[i] * fy - self.rel_y[i] * fx
            brake_f += fx
            brake_n += fn
            # ∂ω/∂(u, α̇): the wheel rate's sensitivity, from v_c = (u − α̇ y, α̇ x)
            du = c / self.r
            dw = (-c * self.rel_y[i] + s * self.rel_x[i]) / self.r
            # generalised force of this brake is τ·(fx, fn)/τ = τ·(du, dw) (power duality),
            # so its Jacobian is slope·(du, dw)(du, dw)ᵀ
            k00 += slope * du * du
            k01 += slope * du * dw
            k11 += slope * dw * dw
        force += brake_f
        moment += brake_n
        self.brake_force_n = brake_f
        self.brake_moment_nm = brake_n
        # 3. linearly implicit Euler: (M − dt·K) Δv = dt·F
        a00 = self.mass - dt * k00
        a01 = -dt * k01
        a11 = self.inertia - dt * k11
        det = a00 * a11 - a01 * a01
        du_ = dt * (a11 * force - a01 * moment) / det
        dwz = dt * (a00 * moment - a01 * force) / det
        u_new = u + du_
        wz_new = wz + dwz
        # 4. pose: the rigid wheel moves along its heading on an arc (u, α̇ constant over dt)
        self._integrate_pose(0.5 * (u + u_new), 0.5 * (wz + wz_new), dt)
        self.speed_m_s = u_new
        self.turn_rate_rad_s = wz_new
        # 5. casters swivel and roll with the new velocities
        for i in range(n):
            phi = self.pivot_angle_rad[i]
            c, s = math.cos(phi), math.sin(phi)
            vx, vy = self.pivot_velocity(i, u_new, wz_new)
            swivel = (c * vy - s * vx) / self.s - wz_new
            phi += swivel * dt
            self.pivot_angle_rad[i] = phi
            # the wheel rate of the new state (new velocities, new pivot angle)
            omega = (math.cos(phi) * vx + math.sin(phi) * vy) / self.r
            rolled = 0.5 * (omega + self.wheel_rate_rad_s[i]) * dt
            if self.skidding[i]:
                rolled = 0.0                   # locked: the encoder stands, the robot slides
            elif self.slip_at_limit:
                # braking creep: the tyre turns slower than it rolls, in proportion to load
                use = abs(self.brake_torque_nm[i]) / self.grip_torque_nm
                rolled *= 1.0 - self.slip_at_limit * (use if use < 1.0 else 1.0)
            self.wheel_angle_rad[i] += rolled
            if not self.skidding[i]:       # a locked wheel's brake does no work: the tyre does
                self.work_j -= (self.brake_torque_nm[i] * 0.5
                                * (omega + self.wheel_rate_rad_s[i]) * dt)
            self.wheel_rate_rad_s[i] = omega

    def _integrate_pose(self, u: float, wz: float, dt: float) -> None:
        alpha = self.heading_rad
        ca, sa = math.cos(alpha), math.sin(alpha)
        # world position of the rigid wheel
        px = self.x_m + ca * self.wx - sa * self.wy
        py = self.y_m + sa * self.wx + ca * self.wy
        dth = wz * dt
        if abs(dth) > 1e-9:
            radius = u / wz
            px += radius * (math.sin(alpha + dth) - sa)
            py += radius * (ca - math.cos(alpha + dth))
        else:
            px += u * dt * math.cos(alpha + 0.5 * dth)
            py += u * dt * math.sin(alpha + 0.5 * dth)
        alpha += dth
        ca, sa = math.cos(alpha), math.sin(alpha)
        self.x_m = px - (ca * self.wx - sa * self.wy)
        self.y_m = py - (sa * self.wx + ca * self.wy)
        self.heading_rad = math.atan2(math.sin(alpha), math.cos(alpha))

    def point_world(self, bx: float, by: float) -> tuple[float, float]:
        """World position of a body-frame point."""
        ca, sa = math.cos(self.heading_rad), math.sin(self.heading_rad)
        return (self.x_m + ca * bx - sa * by, self.y_m + sa * bx + ca * by)

    def gravity_force_n(self) -> float:
        """The slope's force on the robot along its x axis (N)."""
        if not self.downhill_force_n:
            return 0.0
        return self.downhill_force_n * math.cos(self.downhill_rad - self.heading_rad)

    def full_brake_force_n(self) -> float:
        """What all brakes at their rated current would hold along x with the casters
        where they are, the tyres' grip permitting: Σ min(τ_i(I_rated), μ·N·r)/r·|cos φ_i|
        (N; τ_i with each brake's true gain and residual, at most its τ_max)."""
        total = 0.0
        rated = self.params.brake_rated_current_a
        for i in range(self.n):
            b = self.brakes[i]
            torque = min(b.residual_torque_nm + b.gain_nm_per_a * rated, b.max_torque_nm,
                         self.grip_torque_nm)
            total += torque / self.r * abs(math.cos(self.pivot_angle_rad[i]))
        return total

    def kinetic_energy_j(self) -> float:
        return (0.5 * self.mass * self.speed_m_s ** 2
                + 0.5 * self.inertia * self.turn_rate_rad_s ** 2)


def nearest_clearance(physics: RobotPhysics, footprint: tuple[float, float, float, float],
                      obstacles: Sequence[tuple[float, float, float]]) -> float:
    """The smallest distance from the robot's body-frame rectangle ``footprint``
    ``(x_min, x_max, y_min, y_max)`` to the surface of any circular obstacle ``(x, y,
    radius)``; negative when they overlap, ``inf`` with none. The simulator's own (the
    controller's is :func:`control.laws.footprint_clearance`, which a test holds it to),
    the heading's sine and cosine taken once for all obstacles: it is asked every cycle."""
    ca, sa = math.cos(physics.heading_rad), math.sin(physics.heading_rad)
    x, y = physics.x_m, physics.y_m
    x0, x1, y0, y1 = footprint
    best = math.inf
    for ox, oy, radius in obstacles:
        dx, dy = ox - x, oy - y
        bx, by = ca * dx + sa * dy, -sa * dx + ca * dy
        ex = x0 - bx if bx < x0 else (bx - x1 if bx > x1 else 0.0)
        ey = y0 - by if by < y0 else (by - y1 if by > y1 else 0.0)
        if ex == 0.0 and ey == 0.0:
            c = -min(bx - x0, x1 - bx, by - y0, y1 - by) - radius
        else:
            c = math.hypot(ex, ey) - radius
        if c < best:
            best = c
    return best
