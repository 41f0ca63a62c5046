"""The carried mass and the slope, from free rolling.

The robot is an object carrier: its mass is the robot's plus an unknown load, and a floor's
slope adds gravity that no sensor measures. Both decide how far the brakes need to stop it
(the stop rule, :func:`control.laws.braking_distance`). Along the rigid wheel's axis, with
no brake current asked for (only the brakes' small residual drag acts),

    m·u̇ = F_h + m·(s_x·cos α + s_y·sin α) − c·u

with ``u`` the rigid wheel's speed along body x, ``F_h`` the person's force along x (the
F/T sensor), ``α`` the heading, ``(s_x, s_y)`` the slope's gravity per unit mass in the
*world* frame (``g·sin θ`` towards the downhill direction: it does not change when the
robot turns, while its share along the robot's axis does) and ``c`` the rolling drag (the
residual drag, a few newtons, goes into it and into the slope). Integrated over a window of
length ``T`` (no differentiated, noisy speed is needed):

    Δu = (1/m)·∫F_h dt + s_x·∫cos α dt + s_y·∫sin α dt − (c/m)·∫u dt

linear in ``θ = (1/m, s_x, s_y, c/m)``. A Kalman filter estimates θ as a random walk (per
second of time, not per window: a filter kept blind by the brakes grows less sure), from
the prior ``(1/m_max, 0, 0, 0)``: the robot with its rated load on a level floor. Windows
in which any brake was asked for current, or that was asked within ``settle_s`` before (the
torque decays with the brake's lag), are skipped: the brakes' force there is not known well
enough.

The mass needs a change of push to be seen (starting off, hesitating), and the slope's two
components a change of heading. A steady walk, or a person pushing with a constant force
while the robot speeds up, only tells the sum of push and slope along the axis (the
regressors are then collinear), and the filter's covariance keeps 1/m uncertain: the
estimate carries a two-sigma band (``inverse_mass_low`` / ``_high``), and the stop rule
brakes the heaviest mass it allows. The band opens again to the prior's when the robot has
stood still for ``rest_s`` (a load put on or taken off) and whenever a window disagrees
with the estimate beyond ``reopen_sigma`` standard deviations (a load that changed while
rolling, a hand pushing on the load rather than the handle).

The estimates are clamped to ``[m_robot, m_max]``, ``|s| ≤ g·sin(max_slope)`` per axis and
``0 ≤ c ≤ max_drag``; a non-finite estimate (overflow) goes back to the prior. What it
cannot see: an F/T sensor whose scale is wrong makes the mass wrong by the same factor
(the calibration's job). Plain floats and preallocated lists: it runs in the control cycle.
"""

from __future__ import annotations

import math

from .errors import ParameterError

GRAVITY_M_S2 = 9.80665
N = 4                       # θ = (1/m, s_x, s_y, c/m)


class LoadEstimator:
    """``update(t, u, F_h, heading, braking)`` each cycle; ``mass_kg``, ``inverse_mass``
    with its band ``inverse_mass_low`` / ``_high``, the slope ``slope_x_m_s2`` /
    ``slope_y_m_s2`` (world), ``accel_bias_m_s2`` (the slope along the robot's axis at the
    last heading) and ``disturbance_n`` (that, times the mass) out."""

    __slots__ = ("robot_mass_kg", "max_mass_kg", "window_s", "settle_s", "rest_s",
                 "reopen_sigma", "max_slope_m_s2", "max_drag_n_s_per_m", "_noise", "_prior",
                 "_walk", "theta", "P", "_x", "_px", "_start_t", "_start_u", "_impulse",
                 "_cos", "_sin", "_travel", "_last_t", "_last_f", "_last_u", "_last_c",
                 "_last_s", "_step_t", "_free_since", "_moving_t", "_heading", "updates",
                 "reopened", "mass_kg", "disturbance_n", "drag_n_s_per_m", "inverse_mass",
                 "inverse_mass_low", "inverse_mass_high", "accel_bias_m_s2", "slope_x_m_s2",
                 "slope_y_m_s2", "_min_inv", "_max_inv")

    def __init__(self, robot_mass_kg: float, max_load_kg: float, window_s: float = 0.2,
                 settle_s: float = 0.9, rest_s: float = 3.0, max_slope_deg: float = 10.0,
                 max_drag_n_s_per_m: float = 50.0, speed_noise_m_s: float = 0.01,
                 slope_walk_m_s2: float = 0.02, mass_walk: float = 0.05,
                 reopen_sigma: float = 4.0) -> None:
        for name, value in (("robot_mass_kg", robot_mass_kg), ("window_s", window_s),
                            ("rest_s", rest_s), ("speed_noise_m_s", speed_noise_m_s),
                            ("reopen_sigma", reopen_sigma)):
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(name, value, "must be finite and > 0")
        for name, value in (("max_load_kg", max_load_kg), ("settle_s", settle_s),
                            ("max_slope_deg", max_slope_deg),
                            ("max_drag_n_s_per_m", max_drag_n_s_per_m),
                            ("slope_walk_m_s2", slope_walk_m_s2), ("mass_walk", mass_walk)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(name, value, "must be finite and ≥ 0")
        self.robot_mass_kg = float(robot_mass_kg)
        self.max_mass_kg = float(robot_mass_kg + max_load_kg)
        self.window_s = float(window_s)
        self.settle_s = float(settle_s)
        self.rest_s = float(rest_s)
        self.reopen_sigma = float(reopen_sigma)
        self.max_slope_m_s2 = GRAVITY_M_S2 * math.sin(math.radians(min(max_slope_deg, 45.0)))
        self.max_drag_n_s_per_m = float(max_drag_n_s_per_m)
        self._min_inv = 1.0 / self.max_mass_kg
        self._max_inv = 1.0 / self.robot_mass_kg
        # how well a window's Δu is known (encoder quantisation, what the model leaves
        # out: the turn, the residual drag, a brake's torque still decaying)
        self._noise = float(speed_noise_m_s) ** 2
        # the prior's spread: 1/m anywhere between the two masses, each slope component up
        # to g·sin(max_slope), c/m up to the drag's bound on the lightest robot
        spread = max(self._max_inv - self._min_inv, 1e-6)
        slope = max(self.max_slope_m_s2, 1e-3)
        self._prior = (spread ** 2, slope ** 2, slope ** 2,
                       max(self.max_drag_n_s_per_m / self.robot_mass_kg, 1e-3) ** 2)
        # random walk per second: 1/m by mass_walk of its spread per √s, the slope by
        # slope_walk per √s (an uneven floor), the drag by a hundredth of its spread
        self._walk = ((mass_walk * spread) ** 2, slope_walk_m_s2 ** 2, slope_walk_m_s2 ** 2,
                      self._prior[3] * 1e-4)
        self.theta = [0.0] * N
        self.P = [[0.0] * N for _ in range(N)]
        self._x = [0.0] * N
        self._px = [0.0] * N
        self._start_t = self._start_u = self._impulse = self._travel = 0.0
        self._cos = self._sin = 0.0
        self._last_t = self._last_f = self._last_u = self._last_c = self._last_s = 0.0
        self._step_t = math.nan
        self._free_since = math.inf
        self._moving_t = math.nan
        self._heading = 0.0
        self.updates = 0
        self.reopened = 0
        self.mass_kg = self.max_mass_kg
        self.disturbance_n = self.drag_n_s_per_m = self.accel_bias_m_s2 = 0.0
        self.slope_x_m_s2 = self.slope_y_m_s2 = 0.0
        self.inverse_mass = self.inverse_mass_low = self.inverse_mass_high = self._min_inv
        self.reset()

    def reset(self) -> None:
        """Back to the prior: the rated load on a level floor, no drag."""
        th = self.theta
        th[0] = self._min_inv
        th[1] = th[2] = th[3] = 0.0
        for i in range(N):
            row = self.P[i]
            for j in range(N):
                row[j] = self._prior[i] if i == j else 0.0
        self._start_t = math.nan
        self._step_t = math.nan
        self._free_since = math.inf
        self._moving_t = math.nan
        self.updates = 0
        self._publish()

    def update(self, t_s: float, speed_m_s: float, push_n: float, heading_rad: float,
               braking: bool) -> None:
        """One cycle: the time, the rigid wheel's speed along x, the person's force along x,
        the heading (world) and whether any brake was asked for current."""
        if not (math.isfinite(t_s) and math.isfinite(speed_m_s) and math.isfinite(push_n)
                and math.isfinite(heading_rad)):
            self._start_t = math.nan              # a bad sample breaks the window
            return
        c, s = math.cos(heading_rad), math.sin(heading_rad)
        if heading_rad != self._heading:
            self._heading = heading_rad
            self._along(c, s)
        # standing still long enough to be loaded or unloaded: the mass is open again
        if abs(speed_m_s) > 0.01 or self._moving_t != self._moving_t:
            self._moving_t = t_s
        elif t_s - self._moving_t >= self.rest_s:
            self._moving_t = t_s
            self._reopen_mass()
        if braking:
            self._free_since = math.inf
            self._start_t = math.nan
            return
        if self._free_since == math.inf:
            self._free_since = t_s
        if t_s - self._free_since < self.settle_s:
            return                                # the brakes' torque is still decaying
        if self._start_t != self._start_t:        # NaN: open a window here
            self._start_t = self._last_t = t_s
            self._start_u = self._last_u = speed_m_s
            self._impulse = self._travel = self._cos = self._sin = 0.0
            self._last_f, self._last_c, self._last_s = push_n, c, s
            return
        dt = t_s - self._last_t
        if not dt > 0.0:
            return
        half = 0.5 * dt                           # trapezoids
        self._impulse += (push_n + self._last_f) * half
        self._travel += (speed_m_s + self._last_u) * half
        self._cos += (c + self._last_c) * half
        self._sin += (s + self._last_s) * half
        self._last_t = t_s
        self._last_f, self._last_u, self._last_c, self._last_s = push_n, speed_m_s, c, s
        span = t_s - self._start_t
        if span < self.window_s:
            return
        x = self._x
        x[0], x[1], x[2], x[3] = self._impulse, self._cos, self._sin, -self._travel
        self._step(t_s, speed_m_s - self._start_u)
        self._start_t = t_s                       # the next window starts here
        self._start_u = speed_m_s
        self._impulse = self._travel = self._cos = self._sin = 0.0

    def _reopen_mass(self) -> None:
        """1/m's variance back to the prior's (its correlations scaled with it)."""
        P = self.P
        if P[0][0] <= 0.0:
            return
        scale = math.sqrt(self._prior[0] / P[0][0])
        if scale <= 1.0:
            return
        for j in range(N):
            P[0][j] *= scale
            P[j][0] *= scale
        self.reopened += 1
        self._publish()

    def _step(self, t_s: float, y: float) -> None:
        """One Kalman step: the random walk since the last step, then the window's
        observation Δu = x·θ."""
        P, x, px, th = self.P, self._x, self._px, self.theta
        elapsed = self.window_s if self._step_t != self._step_t else t_s - self._step_t
        self._step_t = t_s
        walk = self._walk
        for i in range(N):
            P[i][i] += walk[i] * elapsed
        for i in range(N):
            row = P[i]
            px[i] = row[0] * x[0] + row[1] * x[1] + row[2] * x[2] + row[3] * x[3]
        denom = self._noise + x[0] * px[0] + x[1] * px[1] + x[2] * px[2] + x[3] * px[3]
        err = y - (th[0] * x[0] + th[1] * x[1] + th[2] * x[2] + th[3] * x[3])
        if err * err > self.reopen_sigma * self.reopen_sigma * denom:
            # the window disagrees with the estimate beyond what its uncertainty allows:
            # the mass (the load changed, the push is not all on the handle) is open again
            self._reopen_mass()
            for i in range(N):
                row = P[i]
                px[i] = row[0] * x[0] + row[1] * x[1] + row[2] * x[2] + row[3] * x[3]
            denom = self._noise + x[0] * px[0] + x[1] * px[1] + x[2] * px[2] + x[3] * px[3]
        for i in range(N):
            th[i] += px[i] / denom * err
        for i in range(N):
            row = P[i]
            ki = px[i] / denom
            for j in range(N):
                row[j] -= ki * px[j]
        # never wider than the prior (no excitation for long): the band stays bounded
        prior = self._prior
        for i in range(N):
            if P[i][i] > prior[i]:
                scale = math.sqrt(prior[i] / P[i][i])
                for j in range(N):
                    P[i][j] *= scale
                    P[j][i] *= scale
        self.updates += 1
        finite = True
        for i in range(N):
            if not (math.isfinite(th[i]) and math.isfinite(P[i][i])):
                finite = False
        if not finite:
            self.reset()                          # an overflow: back to the prior
            return
        self._publish()

    def _publish(self) -> None:
        """The clamped estimates, and 1/m's two-sigma band."""
        th = self.theta
        lo, hi = self._min_inv, self._max_inv
        var = self.P[0][0]
        sigma = math.sqrt(var) if var > 0.0 else 0.0
        inv = th[0]
        self.inverse_mass = lo if not inv > lo else (hi if inv > hi else inv)
        low, high = inv - 2.0 * sigma, inv + 2.0 * sigma
        self.inverse_mass_low = lo if not low > lo else (hi if low > hi else low)
        self.inverse_mass_high = lo if not high > lo else (hi if high > hi else high)
        mass = 1.0 / self.inverse_mass
        self.mass_kg = mass
        cap = self.max_slope_m_s2
        sx, sy = th[1], th[2]
        self.slope_x_m_s2 = -cap if sx < -cap else (cap if sx > cap else sx)
        self.slope_y_m_s2 = -cap if sy < -cap else (cap if sy > cap else sy)
        c = th[3] * mass
        top = self.max_drag_n_s_per_m
        self.drag_n_s_per_m = 0.0 if not c > 0.0 else (top if c > top else c)
        self._along(math.cos(self._heading), math.sin(self._heading))

    def _along(self, cos_heading: float, sin_heading: float) -> None:
        """The slope along the robot's axis at the last heading, and its force."""
        bias = self.slope_x_m_s2 * cos_heading + self.slope_y_m_s2 * sin_heading
        self.accel_bias_m_s2 = bias
        self.disturbance_n = bias * self.mass_kg
