"""The carried mass and the unexplained force along the robot's axis, from free rolling.

The robot is an object carrier: its mass is the robot's plus an unknown load, and a floor's
slope adds gravity that no sensor measures. Both decide how far the brakes need to stop it
(the stop rule, :func:`control.laws.braking_distance`). Along the rigid wheel's axis, with
no brake current asked for (only the brakes' residual drag acts),

    m·u̇ = F_h + d₀ − c·u

with ``u`` the rigid wheel's speed along body x, ``F_h`` the person's force along x (the
F/T sensor), ``c`` the rolling drag and ``d₀`` everything else: gravity on a slope, the
brakes' residual drag. Integrated over a window of length ``T`` (no differentiated, noisy
speed is needed):

    Δu = (1/m)·∫F_h dt + (d₀/m)·T − (c/m)·∫u dt

linear in ``θ = (1/m, d₀/m, c/m)``. A Kalman filter estimates θ as a random walk: the
mass barely drifts (a load changes while the robot stands, see ``rest_s``), ``d₀/m``
drifts by ``bias_walk_m_s2`` per √s (gravity changes with the heading across a slope). It
starts from the prior ``(1/m_max, 0, 0)``, the robot with its rated load on a level floor.
Windows in which any brake was asked for current, or that was asked within ``settle_s``
before (the torque decays with the brake's lag), are skipped: the brakes' force there is
not known well enough.

The mass needs a change of push to be seen (starting off, hesitating). A steady walk, or a
person pushing with a constant force while the robot speeds up, only tells ``F_h + d``
(the regressors are then collinear), and the filter's covariance keeps 1/m uncertain: the
estimate carries a two-sigma band (``inverse_mass_low`` / ``_high``), and the stop rule
brakes the heavy end and pushes the light end. A robot standing still for ``rest_s`` may
have been loaded or unloaded: the mass's band widens back to the prior's.

The estimates are clamped to ``[m_robot, m_max]``, ``|d₀| ≤ m·g·sin(max_slope)`` and
``0 ≤ c ≤ max_drag``. Plain floats and preallocated lists: it runs in the control cycle.
"""

from __future__ import annotations

import math

from .errors import ParameterError

GRAVITY_M_S2 = 9.80665


class LoadEstimator:
    """``update(t, u, F_h, braking)`` each cycle; ``mass_kg``, ``inverse_mass_low`` /
    ``_high``, ``accel_bias_m_s2`` (d₀/m) and ``disturbance_n`` (d₀) out."""

    __slots__ = ("robot_mass_kg", "max_mass_kg", "window_s", "settle_s", "rest_s",
                 "max_disturbance_n", "max_drag_n_s_per_m", "_noise", "_prior", "_walk",
                 "theta", "P", "_x", "_px", "_start_t", "_start_u", "_impulse", "_travel",
                 "_last_t", "_last_f", "_last_u", "_free_since", "_moving_t", "updates",
                 "mass_kg", "disturbance_n", "drag_n_s_per_m", "inverse_mass",
                 "inverse_mass_low", "inverse_mass_high", "accel_bias_m_s2", "_min_inv",
                 "_max_inv", "_max_bias")

    def __init__(self, robot_mass_kg: float, max_load_kg: float, window_s: float = 0.2,
                 settle_s: float = 0.5, rest_s: float = 3.0, max_slope_deg: float = 10.0,
                 max_drag_n_s_per_m: float = 50.0, speed_noise_m_s: float = 0.01,
                 bias_walk_m_s2: float = 0.1) -> None:
        for name, value in (("robot_mass_kg", robot_mass_kg), ("window_s", window_s),
                            ("rest_s", rest_s), ("speed_noise_m_s", speed_noise_m_s)):
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(name, value, "must be finite and > 0")
        for name, value in (("max_load_kg", max_load_kg), ("settle_s", settle_s),
                            ("max_slope_deg", max_slope_deg),
                            ("max_drag_n_s_per_m", max_drag_n_s_per_m),
                            ("bias_walk_m_s2", bias_walk_m_s2)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(name, value, "must be finite and ≥ 0")
        self.robot_mass_kg = float(robot_mass_kg)
        self.max_mass_kg = float(robot_mass_kg + max_load_kg)
        self.window_s = float(window_s)
        self.settle_s = float(settle_s)
        self.rest_s = float(rest_s)
        self.max_disturbance_n = (self.max_mass_kg * GRAVITY_M_S2
                                  * math.sin(math.radians(min(max_slope_deg, 45.0))))
        self.max_drag_n_s_per_m = float(max_drag_n_s_per_m)
        self._min_inv = 1.0 / self.max_mass_kg
        self._max_inv = 1.0 / self.robot_mass_kg
        self._max_bias = self.max_disturbance_n / self.max_mass_kg
        # how well a window's Δu is known (encoder quantisation, what the model leaves
        # out: the turn, a brake's torque still decaying)
        self._noise = float(speed_noise_m_s) ** 2
        # the prior's spread: 1/m anywhere between the two masses, d₀/m up to the slope's
        # g·sin, c/m up to the drag's bound on the lightest robot
        self._prior = (max(self._max_inv - self._min_inv, 1e-6) ** 2,
                       max(self._max_bias, 1e-3) ** 2,
                       max(self.max_drag_n_s_per_m / self.robot_mass_kg, 1e-3) ** 2)
        # random walk per window: d₀/m by bias_walk per √s, the others by a hundredth of
        # their prior spread per √s
        self._walk = (self._prior[0] * 1e-4 * window_s,
                      bias_walk_m_s2 ** 2 * window_s,
                      self._prior[2] * 1e-4 * window_s)
        self.theta = [0.0, 0.0, 0.0]
        self.P = [[0.0] * 3 for _ in range(3)]
        self._x = [0.0, 0.0, 0.0]
        self._px = [0.0, 0.0, 0.0]
        self._start_t = self._start_u = self._impulse = self._travel = 0.0
        self._last_t = self._last_f = self._last_u = 0.0
        self._free_since = math.inf
        self._moving_t = -math.inf
        self.updates = 0
        self.mass_kg = self.max_mass_kg
        self.disturbance_n = self.drag_n_s_per_m = self.accel_bias_m_s2 = 0.0
        self.inverse_mass = self.inverse_mass_low = self.inverse_mass_high = self._min_inv
        self.reset()

    def reset(self) -> None:
        """Back to the prior: the rated load on a level floor, no drag."""
        th = self.theta
        th[0], th[1], th[2] = self._min_inv, 0.0, 0.0
        for i in range(3):
            row = self.P[i]
            for j in range(3):
                row[j] = self._prior[i] if i == j else 0.0
        self._start_t = math.nan
        self._free_since = math.inf
        self._moving_t = math.nan
        self.updates = 0
        self._publish()

    def update(self, t_s: float, speed_m_s: float, push_n: float, braking: bool) -> None:
        """One cycle: the time, the rigid wheel's speed along x, the person's force along x
        and whether any brake was asked for current."""
        if not (math.isfinite(t_s) and math.isfinite(speed_m_s) and math.isfinite(push_n)):
            self._start_t = math.nan              # a bad sample breaks the window
            return
        # standing still long enough to be loaded or unloaded: the mass is open again
        if abs(speed_m_s) > 0.01 or self._moving_t != self._moving_t:
            self._moving_t = t_s
        elif t_s - self._moving_t >= self.rest_s:
            self._moving_t = t_s
            self._widen_mass()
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
            self._impulse = self._travel = 0.0
            self._last_f = push_n
            return
        dt = t_s - self._last_t
        if not dt > 0.0:
            return
        self._impulse += 0.5 * (push_n + self._last_f) * dt     # trapezoids
        self._travel += 0.5 * (speed_m_s + self._last_u) * dt
        self._last_t = t_s
        self._last_f = push_n
        self._last_u = speed_m_s
        span = t_s - self._start_t
        if span < self.window_s:
            return
        x = self._x
        x[0], x[1], x[2] = self._impulse, span, -self._travel
        self._step(speed_m_s - self._start_u)
        self._start_t = t_s                       # the next window starts here
        self._start_u = speed_m_s
        self._impulse = self._travel = 0.0

    def _widen_mass(self) -> None:
        """1/m's variance back to the prior's (its correlations scaled with it)."""
        P = self.P
        if P[0][0] <= 0.0:
            return
        scale = math.sqrt(self._prior[0] / P[0][0])
        if scale <= 1.0:
            return
        for j in range(3):
            P[0][j] *= scale
            P[j][0] *= scale
        self._publish()

    def _step(self, y: float) -> None:
        """One Kalman step: the random walk, then the window's observation Δu = x·θ."""
        P, x, px, th = self.P, self._x, self._px, self.theta
        walk = self._walk
        for i in range(3):
            P[i][i] += walk[i]
        for i in range(3):
            row = P[i]
            px[i] = row[0] * x[0] + row[1] * x[1] + row[2] * x[2]
        denom = self._noise + x[0] * px[0] + x[1] * px[1] + x[2] * px[2]
        err = y - (th[0] * x[0] + th[1] * x[1] + th[2] * x[2])
        for i in range(3):
            th[i] += px[i] / denom * err
        for i in range(3):
            row = P[i]
            ki = px[i] / denom
            for j in range(3):
                row[j] -= ki * px[j]
        # never wider than the prior (no excitation for long): the band stays bounded
        prior = self._prior
        for i in range(3):
            if P[i][i] > prior[i]:
                scale = math.sqrt(prior[i] / P[i][i])
                for j in range(3):
                    P[i][j] *= scale
                    P[j][i] *= scale
        self.updates += 1
        self._publish()

    def _publish(self) -> None:
        """The clamped estimates, and 1/m's two-sigma band."""
        th = self.theta
        lo, hi = self._min_inv, self._max_inv
        var = self.P[0][0]
        sigma = math.sqrt(var) if var > 0.0 else 0.0
        inv = th[0]
        self.inverse_mass = lo if inv < lo else (hi if inv > hi else inv)
        low, high = inv - 2.0 * sigma, inv + 2.0 * sigma
        self.inverse_mass_low = lo if low < lo else (hi if low > hi else low)
        self.inverse_mass_high = lo if high < lo else (hi if high > hi else high)
        mass = 1.0 / self.inverse_mass
        self.mass_kg = mass
        cap = self._max_bias
        bias = th[1]
        self.accel_bias_m_s2 = -cap if bias < -cap else (cap if bias > cap else bias)
        self.disturbance_n = self.accel_bias_m_s2 * mass
        c = th[2] * mass
        top = self.max_drag_n_s_per_m
        self.drag_n_s_per_m = 0.0 if c < 0.0 else (top if c > top else c)
