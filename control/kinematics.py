"""Caster kinematics (paper eq. 1–6, corrected per derivations.md) and odometry.

Rolling without slip of a trailing caster with pivot velocity
``v_c = v_o + α̇ ẑ×c_i`` (robot-frame components) gives

    v_c = r·ω_w·h + s·(ω_s + α̇)·n   ⇔   r·ω_w = h·v_c ,  s·(ω_s + α̇) = n·v_c

with ``h = (cos φ, sin φ)``, ``n = (−sin φ, cos φ)``, ``ω_w`` the wheel rate and ``ω_s`` the
pivot rate *relative to the body* (what the pivot encoder measures). The inverse map is exact
and unique. The forward map stacks these two rows per caster and solves them by least
squares; the null space of one caster's rows is the rotation about its own contact point
``c_i − s·h_i``, so two casters with distinct contact points determine the twist uniquely.

The per-cycle functions take and return plain floats: for 2- to 4-vectors they are faster
than numpy and allocate no arrays. A twist is ``(v_x, v_y, α̇)`` of the frame origin in Σr
(m/s, m/s, rad/s).
"""

from __future__ import annotations

import math
from collections.abc import MutableSequence, Sequence

from .parameters import RobotParameters

Twist = tuple[float, float, float]


def caster_rates_from_twist(
    params: RobotParameters,
    twist: Sequence[float],
    pivot_angles_rad: Sequence[float],
    wheel_rates_out: MutableSequence[float],
    pivot_rates_out: MutableSequence[float],
) -> None:
    """Inverse kinematics: body twist → wheel rate ω_w and pivot rate ω_s of each caster.

    Exact for any layout. Writes ``wheel_rates_out[i]`` (rad/s, positive when the wheel
    rolls along ``h_i``) and ``pivot_rates_out[i]`` (rad/s, dφ_i/dt relative to the body).
    """
    vx, vy, wz = twist[0], twist[1], twist[2]
    r = params.wheel_radius_m
    s = params.caster_offset_m
    for i, (cx, cy) in enumerate(params.caster_pivots_m):
        vcx = vx - wz * cy
        vcy = vy + wz * cx
        c = math.cos(pivot_angles_rad[i])
        sn = math.sin(pivot_angles_rad[i])
        wheel_rates_out[i] = (c * vcx + sn * vcy) / r
        pivot_rates_out[i] = (c * vcy - sn * vcx) / s - wz


def twist_from_caster_rates(
    params: RobotParameters,
    pivot_angles_rad: Sequence[float],
    wheel_rates: Sequence[float],
    pivot_rates: Sequence[float],
    rigid_wheel_constraint: bool = True,
) -> Twist:
    """Forward kinematics by least squares over all casters (corrected eq. 1–6).

    Each caster contributes ``[h, h·(ẑ×c)]·q = r·ω_w`` and ``[n, n·(ẑ×c) − s]·q = s·ω_s``
    (both rows in m/s, so unweighted least squares is dimensionally consistent). With
    ``rigid_wheel_constraint`` the rigid wheel's no-lateral-slip condition (the y component
    of ``v_o + α̇ ẑ×w`` is zero, i.e. ``v_y = −α̇·w_x``) is imposed exactly and two unknowns
    ``(v_x, α̇)`` are fitted; otherwise all three.

    Exact on consistent data. Returns ``(nan, nan, nan)`` only if the rows are degenerate:
    all contact points coincide, which needs pivots closer than ``2s`` — rejected by
    :class:`RobotParameters` (two such casters would collide).
    """
    r = params.wheel_radius_m
    s = params.caster_offset_m
    wx, wy = params.rigid_wheel_m
    cos, sin = math.cos, math.sin
    if rigid_wheel_constraint:
        # The constraint: the rigid wheel's velocity v_o + α̇ ẑ×w has no y component,
        # v_y = −α̇·w_x; substituted (column 1 folded into column 2 with factor −w_x), so
        # only the (v_x, α̇) normal equations are accumulated (the 1 kHz path).
        a00 = a02 = a22 = b0 = b2 = 0.0
        for i, (cx, cy) in enumerate(params.caster_pivots_m):
            c = cos(pivot_angles_rad[i])
            sn = sin(pivot_angles_rad[i])
            rolling = r * wheel_rates[i]
            swivel = s * pivot_rates[i]
            # row 1: (c, sn, cx·sn − cy·c) · q = r ω_w
            m2 = (cx * sn - cy * c) - sn * wx
            a00 += c * c
            a02 += c * m2
            a22 += m2 * m2
            b0 += c * rolling
            b2 += m2 * rolling
            # row 2: (−sn, c, cx·c + cy·sn − s) · q = s ω_s
            m0 = -sn
            m2 = (cx * c + cy * sn - s) - c * wx
            a00 += m0 * m0
            a02 += m0 * m2
            a22 += m2 * m2
            b0 += m0 * swivel
            b2 += m2 * swivel
        det = a00 * a22 - a02 * a02
        if not abs(det) > 1e-300:
            return (math.nan, math.nan, math.nan)
        vx = (b0 * a22 - a02 * b2) / det
        wz = (a00 * b2 - a02 * b0) / det
        return (vx, -wz * wx, wz)
    # Normal equations accumulated in plain floats (symmetric 3×3).
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    b0 = b1 = b2 = 0.0
    for i, (cx, cy) in enumerate(params.caster_pivots_m):
        c = math.cos(pivot_angles_rad[i])
        sn = math.sin(pivot_angles_rad[i])
        rolling = r * wheel_rates[i]
        swivel = s * pivot_rates[i]
        # row 1: (c, sn, cx·sn − cy·c) · q = r ω_w
        m0, m1, m2 = c, sn, cx * sn - cy * c
        a00 += m0 * m0
        a01 += m0 * m1
        a02 += m0 * m2
        a11 += m1 * m1
        a12 += m1 * m2
        a22 += m2 * m2
        b0 += m0 * rolling
        b1 += m1 * rolling
        b2 += m2 * rolling
        # row 2: (−sn, c, cx·c + cy·sn − s) · q = s ω_s
        m0, m1, m2 = -sn, c, cx * c + cy * sn - s
        a00 += m0 * m0
        a01 += m0 * m1
        a02 += m0 * m2
        a11 += m1 * m1
        a12 += m1 * m2
        a22 += m2 * m2
        b0 += m0 * swivel
        b1 += m1 * swivel
        b2 += m2 * swivel
    # Symmetric 3×3 solve by cofactors.
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not abs(det) > 1e-300:
        return (math.nan, math.nan, math.nan)
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    vx = (c00 * b0 + c01 * b1 + c02 * b2) / det
    vy = (c01 * b0 + c11 * b1 + c12 * b2) / det
    wz = (c02 * b0 + c12 * b1 + c22 * b2) / det
    return (vx, vy, wz)


def kinematic_residual(
    params: RobotParameters,
    twist: Sequence[float],
    pivot_angles_rad: Sequence[float],
    wheel_rates: Sequence[float],
    pivot_rates: Sequence[float],
    out: MutableSequence[float],
    wheel_scratch: MutableSequence[float],
    pivot_scratch: MutableSequence[float],
) -> None:
    """How far measured caster rates are from one rigid-body twist: for each caster the
    rolling row ``r·(ω_w(q) − ω_w)`` into ``out[2i]`` and the swivel row ``s·(ω_s(q) − ω_s)``
    into ``out[2i+1]`` (m/s), with ``ω(q)`` the exact inverse kinematics of ``twist``
    (:func:`caster_rates_from_twist`). With ``twist`` the least-squares fit of the same
    rates (with the rigid wheel's constraint) this is the fit's residual: zero on rates that
    one planar motion without slip can produce, and not zero when a pivot angle is off (a
    slipping coupling, a wrong zero), a wheel slips, or a frame lies. The scratch lists
    (``caster_count`` each) avoid allocating."""
    caster_rates_from_twist(params, twist, pivot_angles_rad, wheel_scratch, pivot_scratch)
    r = params.wheel_radius_m
    s = params.caster_offset_m
    for i in range(len(wheel_scratch)):
        out[2 * i] = r * (wheel_scratch[i] - wheel_rates[i])
        out[2 * i + 1] = s * (pivot_scratch[i] - pivot_rates[i])


# --------------------------------------------------------------------------------------
# The paper's two-caster closed form, kept as an independent cross-check.


def paper_jacobian_terms(
    wheel_radius_m: float,
    caster_offset_m: float,
    pivot_distance_m: float,
    pivot_directions_rad: Sequence[float],
    pivot_angles_rad: Sequence[float],
    printed: bool = False,
) -> tuple[list[list[float]], list[list[float]]]:
    """``R`` (3×3, eq. 5) and ``[J_1 J_2]`` (3×4, eq. 4) for pivots ``c_i = L(cos θ_i, sin θ_i)``.

    With ``printed=False`` the errata of derivations.md are applied: the (3,2) entry of
    ``J_i`` is ``+s·cos(θ_i − φ_i)/(2L)``, and for a general layout ``R(1,3)`` gains
    ``−(L/2)Σ sin θ_i``, ``R(2,3)`` gains ``+(L/2)Σ cos θ_i`` and ``R(3,1) = −(1/2L)Σ sin θ_i``.
    With ``printed=True`` the equations are returned exactly as printed, for the errata
    tests. The forward kinematics is ``q̇ = R⁻¹ [J_1 J_2] ω`` (eq. 1, 6).
    """
    r, s, L = wheel_radius_m, caster_offset_m, pivot_distance_m
    thetas, phis = pivot_directions_rad, pivot_angles_rad
    J = [[0.0] * 4 for _ in range(3)]
    for i in range(2):
        th, ph = thetas[i], phis[i]
        J[0][2 * i] = 0.5 * r * math.cos(ph)
        J[0][2 * i + 1] = -0.5 * s * math.sin(ph)
        J[1][2 * i] = 0.5 * r * math.sin(ph)
        J[1][2 * i + 1] = 0.5 * s * math.cos(ph)
        J[2][2 * i] = -0.5 * r * math.sin(th - ph) / L
        sign = -1.0 if printed else 1.0
        J[2][2 * i + 1] = sign * 0.5 * s * math.cos(th - ph) / L
    sum_s_sin_phi = sum(s * math.sin(p) for p in phis)
    sum_s_cos_phi = sum(s * math.cos(p) for p in phis)
    sum_sin_th = sum(math.sin(t) for t in thetas)
    sum_cos_th = sum(math.cos(t) for t in thetas)
    sum_s_cos_d = sum(s * math.cos(t - p) for t, p in zip(thetas, phis, strict=False))
    R = [
        [1.0, 0.0, 0.5 * sum_s_sin_phi],
        [0.0, 1.0, -0.5 * sum_s_cos_phi],
        [0.0, sum_cos_th / (2 * L), 1.0 - sum_s_cos_d / (2 * L)],
    ]
    if not printed:
        R[0][2] -= 0.5 * L * sum_sin_th
        R[1][2] += 0.5 * L * sum_cos_th
        R[2][0] = -sum_sin_th / (2 * L)
    return R, J


def paper_forward_kinematics(
    wheel_radius_m: float,
    caster_offset_m: float,
    pivot_distance_m: float,
    pivot_directions_rad: Sequence[float],
    pivot_angles_rad: Sequence[float],
    caster_rates: Sequence[float],
    printed: bool = False,
) -> Twist:
    """Eq. (1): ``q̇ = R⁻¹ [J_1 J_2] ω`` with ``ω = (ω_w1, ω_s1, ω_w2, ω_s2)`` (eq. 3).

    Exact on consistent data when ``printed=False``; returns the twist of the origin.
    """
    R, J = paper_jacobian_terms(
        wheel_radius_m, caster_offset_m, pivot_distance_m,
        pivot_directions_rad, pivot_angles_rad, printed,
    )
    rhs = [sum(J[k][j] * caster_rates[j] for j in range(4)) for k in range(3)]
    return _solve3(R, rhs)


def _solve3(m: list[list[float]], b: list[float]) -> Twist:
    """Solve a general 3×3 system by Cramer's rule (cross-check code, not the hot path)."""
    def det3(a: list[list[float]]) -> float:
        return (
            a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0])
        )
    d = det3(m)
    out = []
    for col in range(3):
        mc = [row[:] for row in m]
        for k in range(3):
            mc[k][col] = b[k]
        out.append(det3(mc) / d)
    return (out[0], out[1], out[2])


# --------------------------------------------------------------------------------------
# Odometry


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle to [−π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def integrate_twist(
    pose: Sequence[float], twist: Sequence[float], dt_s: float
) -> tuple[float, float, float]:
    """World pose after moving with a constant body twist for ``dt_s``: exact SE(2) exponential.

    ``pose = (x, y, α)`` of the frame origin in the world (m, m, rad); the twist is in Σr.
    Uses the series of sin(θ)/θ and (1 − cos θ)/θ for small rotations, so it is exact to
    rounding for straight motion too.
    """
    x, y, alpha = pose[0], pose[1], pose[2]
    vx, vy, wz = twist[0], twist[1], twist[2]
    th = wz * dt_s
    if abs(th) < 1e-4:
        th2 = th * th
        a = 1.0 - th2 / 6.0 + th2 * th2 / 120.0        # sin θ / θ
        b = th / 2.0 - th * th2 / 24.0                  # (1 − cos θ) / θ
    else:
        a = math.sin(th) / th
        half = math.sin(0.5 * th)
        b = 2.0 * half * half / th                      # (1 − cos θ)/θ without cancellation
    # displacement in the start frame
    dx = (a * vx - b * vy) * dt_s
    dy = (b * vx + a * vy) * dt_s
    ca, sa = math.cos(alpha), math.sin(alpha)
    return (x + ca * dx - sa * dy, y + sa * dx + ca * dy, wrap_angle(alpha + th))


class Odometry:
    """Dead reckoning of the world pose from wheel and pivot encoder increments.

    Each :meth:`update` takes the wheel-angle increments over the step and the pivot angles
    at its start and end. The mean rates over the step and the mid-step pivot angles give
    the body twist by least squares (:func:`twist_from_caster_rates`); the twist is then
    integrated exactly over the step (:func:`integrate_twist`). For motion with a constant
    twist and constant pivot angles the result is exact whatever the step length.

    Preallocates its buffers; ``update`` allocates no arrays.
    """

    __slots__ = ("params", "x_m", "y_m", "heading_rad", "twist", "residual_m_s", "_mid",
                 "_wheel", "_pivot", "_pred_wheel", "_pred_pivot", "rigid_wheel_constraint")

    def __init__(
        self,
        params: RobotParameters,
        pose: Sequence[float] = (0.0, 0.0, 0.0),
        rigid_wheel_constraint: bool = True,
    ) -> None:
        n = params.caster_count
        self.params = params
        self.rigid_wheel_constraint = rigid_wheel_constraint
        self._mid = [0.0] * n
        self._wheel = [0.0] * n
        self._pivot = [0.0] * n
        self._pred_wheel = [0.0] * n
        self._pred_pivot = [0.0] * n
        # the fit's residual of the last step, two rows per caster (see kinematic_residual)
        self.residual_m_s = [0.0] * (2 * n)
        self.twist: Twist = (0.0, 0.0, 0.0)
        self.reset(pose)

    def reset(self, pose: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        """Set the world pose ``(x, y, α)`` of the frame origin and zero the twist."""
        self.x_m, self.y_m, self.heading_rad = float(pose[0]), float(pose[1]), float(pose[2])
        self.twist = (0.0, 0.0, 0.0)

    def update(
        self,
        wheel_increments_rad: Sequence[float],
        pivot_angles_start_rad: Sequence[float],
        pivot_angles_end_rad: Sequence[float],
        dt_s: float,
    ) -> tuple[float, float, float]:
        """Advance the pose over one step of ``dt_s`` seconds; returns the new world pose.

        A non-positive or non-finite ``dt_s``, or a non-finite increment or angle, leaves
        the pose unchanged (the caller's watchdog reports the bad sample).
        """
        if not dt_s > 0.0 or dt_s == math.inf:
            return (self.x_m, self.y_m, self.heading_rad)
        inv_dt = 1.0 / dt_s
        mid, wheel, pivot = self._mid, self._wheel, self._pivot
        check = 0.0
        for i in range(len(mid)):
            check += wheel_increments_rad[i] + pivot_angles_start_rad[i] + pivot_angles_end_rad[i]
        if check - check != 0.0:
            # one bad sample must not poison the pose for good: skip the step
            return (self.x_m, self.y_m, self.heading_rad)
        pi, two_pi = math.pi, 2.0 * math.pi
        for i in range(len(mid)):
            # wrap_angle, inline (the 1 kHz path)
            dphi = (pivot_angles_end_rad[i] - pivot_angles_start_rad[i] + pi) % two_pi - pi
            mid[i] = pivot_angles_start_rad[i] + 0.5 * dphi
            wheel[i] = wheel_increments_rad[i] * inv_dt
            pivot[i] = dphi * inv_dt
        self.twist = twist_from_caster_rates(
            self.params, mid, wheel, pivot, self.rigid_wheel_constraint
        )
        kinematic_residual(self.params, self.twist, mid, wheel, pivot, self.residual_m_s,
                           self._pred_wheel, self._pred_pivot)
        self.x_m, self.y_m, self.heading_rad = integrate_twist(
            (self.x_m, self.y_m, self.heading_rad), self.twist, dt_s
        )
        return (self.x_m, self.y_m, self.heading_rad)
