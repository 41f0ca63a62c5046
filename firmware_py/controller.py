"""The controller: one :meth:`Controller.step` = read → estimate → control → allocate → write.

It talks to the robot only through the HAL roles and computes with the pure functions of
``control/``: it cannot tell the simulator from hardware. Its pose comes from odometry of
the encoder counts, never from a simulator's true state.

Per step:

1. **read** the encoder counts, the F/T sample and the amplifiers' status at the clock's time;
2. **estimate** wheel increments (counter wrap handled), pivot angles, the world pose by
   odometry, wheel and pivot rates over a short window (a 1 ms count difference is far too
   coarse at 10 000 counts/rev), the body twist, and the person's wrench F_h about the
   rigid wheel from the F/T sample;
3. **control**: the configured law gives a virtual force at P and so F_d (eq. 19–30,
   derivations.md); the stop rule overrides it when the footprint is too close to an
   obstacle;
4. **allocate** feasible brake torques for F_d in the wheels' motion (eq. 7, 15–18);
5. **write** the coil currents from the brake curve.

A HAL error in any read, or a non-finite estimate, puts the controller in its fault state:
every brake holds the amplifier's safe current until :meth:`reset`. (The firmware loop
adds the state machine and watchdogs around this.)

All buffers are allocated in ``__init__``; ``step`` allocates no arrays.
"""

from __future__ import annotations

import math
from typing import Sequence

from control import (BrakeAllocator, BrakeCurve, MotionClassifier, Odometry, RobotParameters,
                     twist_from_caster_rates, wrap_angle)
from control.allocation import CLIPPED
from control.laws import (footprint_clearance, path_force, path_reference, potential_force,
                          stopping_distance, virtual_force_to_wrench)
from hal.errors import CorruptData, HalError
from hal.interfaces import RobotIO

from .config import ControllerConfig

TWO_PI = 2.0 * math.pi

# report.mode values
MODE_STARTING = "starting"
MODE_RUNNING = "running"
MODE_STOPPING = "stop_rule"
MODE_HANDS_OFF = "hands_off"
MODE_FAULT = "fault"


class ControllerReport:
    """Everything one step computed; one instance, rewritten every step (telemetry source)."""

    __slots__ = ("time_s", "dt_s", "pose", "twist", "point_p", "pivot_angle_rad",
                 "wheel_rate_rad_s", "human_force_n", "human_moment_nm", "desired_force_n",
                 "desired_moment_nm", "achieved_force_n", "achieved_moment_nm", "brake_torque_nm",
                 "current_a", "motion_signs", "flags", "mode", "fault", "clearance_m",
                 "lateral_error_m", "steps")

    def __init__(self, n: int) -> None:
        self.time_s = 0.0
        self.dt_s = 0.0
        self.pose = [0.0, 0.0, 0.0]
        self.twist = [0.0, 0.0, 0.0]
        self.point_p = [0.0, 0.0]
        self.pivot_angle_rad = [0.0] * n
        self.wheel_rate_rad_s = [0.0] * n
        self.human_force_n = 0.0
        self.human_moment_nm = 0.0
        self.desired_force_n = 0.0
        self.desired_moment_nm = 0.0
        self.achieved_force_n = 0.0
        self.achieved_moment_nm = 0.0
        self.brake_torque_nm = [0.0] * n
        self.current_a = [0.0] * n
        self.motion_signs = [0] * n
        self.flags = 0
        self.mode = MODE_STARTING
        self.fault: HalError | None = None
        self.clearance_m = math.inf
        self.lateral_error_m = 0.0
        self.steps = 0


class Controller:
    """Brake controller for one robot behind a :class:`~hal.interfaces.RobotIO`."""

    def __init__(self, params: RobotParameters, io: RobotIO, config: ControllerConfig,
                 brake_curve: "BrakeCurve | Sequence[BrakeCurve] | None" = None) -> None:
        n = params.caster_count
        if io.encoders.caster_count != n or io.brakes.brake_count != n:
            raise ValueError(f"robot has {n} casters but the backend provides "
                             f"{io.encoders.caster_count} encoders / {io.brakes.brake_count} brakes")
        self.params = params
        self.io = io
        self.config = config
        self.n = n
        # one current ↔ torque map per brake (the calibration's), or the nominal linear one
        if brake_curve is None:
            brake_curve = BrakeCurve.linear(params.brake_residual_torque_nm,
                                            params.brake_max_torque_nm,
                                            params.brake_rated_current_a)
        curves = [brake_curve] * n if isinstance(brake_curve, BrakeCurve) else list(brake_curve)
        if len(curves) != n:
            raise ValueError(f"{len(curves)} brake curves for {n} brakes")
        self.curves = curves
        self.curve = curves[0]
        self.allocator = BrakeAllocator(params, weight=config.allocation_weight,
                                        regularisation=config.regularisation)
        self.classifier = MotionClassifier(n, config.start_threshold_rad_s,
                                           config.stop_threshold_rad_s)
        self.odometry = Odometry(params, config.start_pose)
        self.report = ControllerReport(n)
        enc = io.encoders
        self._wheel_rad_per_count = TWO_PI / enc.wheel_counts_per_rev
        self._pivot_rad_per_count = TWO_PI / enc.pivot_counts_per_rev
        self._modulus = enc.counter_modulus
        self._half_modulus = enc.counter_modulus // 2
        zero = config.pivot_zero_counts or (0,) * n
        self._pivot_zero = list(zero)
        # last counts and the rate window (ring buffers of cumulative angles and times)
        self._last_wheel_counts = [0] * n
        self._wheel_total_rad = [0.0] * n
        self._pivot_prev_rad = [0.0] * n
        self._pivot_now_rad = [0.0] * n
        self._increments = [0.0] * n
        k = config.rate_window + 1
        self._window = k
        self._ring_time = [0.0] * k
        self._ring_wheel = [[0.0] * n for _ in range(k)]
        self._ring_pivot = [[0.0] * n for _ in range(k)]       # unwrapped pivot angles
        self._pivot_unwrapped = [0.0] * n
        self._ring_head = 0
        self._ring_count = 0
        self._pivot_rate = [0.0] * n
        self._currents = [0.0] * n
        self._last_time = -math.inf
        self._started = False
        self._stop_latched = False
        # cached configuration (nothing reads config inside step)
        self._handle_x, self._handle_y = config.handle_m
        self._ft_cos = math.cos(config.ft_mount_yaw_rad)
        self._ft_sin = math.sin(config.ft_mount_yaw_rad)
        self._ft_bias = list(config.ft_bias)
        self._wx, self._wy = params.rigid_wheel_m
        self._px = params.rigid_wheel_m[0] + params.representative_distance_m
        self._py = params.rigid_wheel_m[1]
        self._R = params.representative_distance_m
        self._law = config.law
        self._path = config.path
        self._avoid = config.avoid
        self._obstacles = config.obstacles
        self._footprint = config.footprint_m
        self._brakes_enabled = config.brakes_enabled
        self._tau_max = params.brake_max_torque_nm
        # all brakes at τ_max, casters aligned with the motion
        self._max_brake_force_n = n * params.brake_max_torque_nm / params.wheel_radius_m
        self._brake_lag_s = config.avoid.brake_lag_s
        self._max_wheel_rate = config.max_wheel_rate_rad_s
        self._hands_off_force = config.hands_off_force_n
        self._hands_off_time = config.hands_off_time_s
        self._hands_on_since = 0.0
        self._hands_last_on = -math.inf
        self.hold_on_fault = True
        self._clear_ring = [math.inf] * k
        self._clear_time = [-math.inf] * k
        self._clear_head = 0

    # --------------------------------------------------------------------- control
    def reset(self, pose: tuple[float, float, float] | None = None) -> None:
        """Forget all history (after a fault, or to start again): the next step re-reads the
        encoders as its reference, so nothing jumps. ``pose`` resets the odometry."""
        self.odometry.reset(pose if pose is not None else self.config.start_pose)
        self.classifier.reset()
        self._started = False
        self._ring_count = 0
        self._stop_latched = False
        self._hands_last_on = -math.inf
        rep = self.report
        rep.mode = MODE_STARTING
        rep.fault = None

    def step(self) -> ControllerReport:
        """One control cycle through the HAL; returns the (reused) report."""
        io = self.io
        rep = self.report
        now = io.clock.now()
        rep.time_s = now
        rep.steps += 1
        if rep.mode == MODE_FAULT:
            if self.hold_on_fault:
                self._hold()
            return rep
        try:
            enc = io.encoders.read(now)
            ft = io.ft_sensor.read(now)
            io.brakes.read(now)
        except HalError as exc:
            return self._fault(exc)
        n = self.n
        # ---- estimate
        modulus, half = self._modulus, self._half_modulus
        wheel_k, pivot_k = self._wheel_rad_per_count, self._pivot_rad_per_count
        prev = self._pivot_prev_rad
        now_piv = self._pivot_now_rad
        for i in range(n):
            k = (enc.pivot_counts[i] - self._pivot_zero[i]) % modulus
            if k >= half:
                k -= modulus
            now_piv[i] = wrap_angle(k * pivot_k)
        if not self._started:
            for i in range(n):
                self._last_wheel_counts[i] = enc.wheel_counts[i]
                prev[i] = now_piv[i]
                self._pivot_unwrapped[i] = now_piv[i]
            self._last_time = enc.timestamp_s
            self._started = True
            self._push_window(enc.timestamp_s)
            rep.mode = MODE_RUNNING
        dt = enc.timestamp_s - self._last_time
        self._last_time = enc.timestamp_s
        inc = self._increments
        # plausibility: no wheel turns faster than max_wheel_rate_rad_s (with one count of
        # quantisation slack); more is a glitch or a lost frame, not motion
        limit = self._max_wheel_rate * (dt if dt > 0.0 else 0.0) / wheel_k + 2.0
        for i in range(n):
            d = (enc.wheel_counts[i] - self._last_wheel_counts[i]) % modulus
            if d >= half:
                d -= modulus
            if d > limit or -d > limit:
                return self._fault(CorruptData(
                    "encoders", f"wheel {i} jumped {d} counts in {dt * 1e3:.2f} ms "
                                f"(limit {limit:.0f})"))
            self._last_wheel_counts[i] = enc.wheel_counts[i]
            inc[i] = d * wheel_k
            self._wheel_total_rad[i] += inc[i]
            self._pivot_unwrapped[i] += wrap_angle(now_piv[i] - prev[i])
        if dt > 0.0:
            pose = self.odometry.update(inc, prev, now_piv, dt)
            self._push_window(enc.timestamp_s)
        else:
            pose = (self.odometry.x_m, self.odometry.y_m, self.odometry.heading_rad)
        for i in range(n):
            prev[i] = now_piv[i]
        rates = rep.wheel_rate_rad_s
        self._window_rates(rates, self._pivot_rate)
        vx, vy, wz = twist_from_caster_rates(self.params, now_piv, rates, self._pivot_rate)
        x, y, alpha = pose
        rep.dt_s = dt
        rep.pose[0], rep.pose[1], rep.pose[2] = x, y, alpha
        rep.twist[0], rep.twist[1], rep.twist[2] = vx, vy, wz
        for i in range(n):
            rep.pivot_angle_rad[i] = now_piv[i]
        # person's wrench about the rigid wheel, from the sensor frame
        fs0 = ft.force_n[0] - self._ft_bias[0]
        fs1 = ft.force_n[1] - self._ft_bias[1]
        mz = ft.torque_nm[2] - self._ft_bias[5]
        fx = self._ft_cos * fs0 - self._ft_sin * fs1
        fy = self._ft_sin * fs0 + self._ft_cos * fs1
        rep.human_force_n = fx
        rep.human_moment_nm = (self._handle_x - self._wx) * fy - (self._handle_y - self._wy) * fx + mz
        # ---- control
        c, s = math.cos(alpha), math.sin(alpha)
        px = x + c * self._px - s * self._py
        py = y + s * self._px + c * self._py
        rep.point_p[0], rep.point_p[1] = px, py
        # velocity of P in the world: body velocity of P rotated
        bvx = vx - wz * self._py
        bvy = vy + wz * self._px
        pvx = c * bvx - s * bvy
        pvy = s * bvx + c * bvy
        f_world_x = f_world_y = 0.0
        law = self._law
        if law == "path":
            cfg = self._path
            y_des, y_rate_des = path_reference(px, pvx, cfg.period_m, cfg.amplitude_m)
            rep.lateral_error_m = py - y_des
            f_world_x, f_world_y = path_force(py, pvy, y_des, y_rate_des, cfg.kp_n_per_m,
                                              cfg.kd_n_s_per_m)
        elif law == "avoid":
            cfg = self._avoid
            f_world_x, f_world_y = potential_force((px, py), self._obstacles, cfg.influence_m,
                                                   cfg.gain, cfg.inflation_m)
        fd, md = virtual_force_to_wrench((f_world_x, f_world_y), alpha, self._R)
        rep.desired_force_n = fd
        rep.desired_moment_nm = md
        if self._obstacles:
            clearance = footprint_clearance(pose, self._footprint, self._obstacles)
            rep.clearance_m = clearance
            # closing speed: how fast the clearance shrinks, over the rate window
            k = self._clear_head
            older = self._clear_ring[k]
            self._clear_ring[k] = clearance
            self._clear_time[k], older_t = now, self._clear_time[k]
            self._clear_head = (k + 1) % len(self._clear_ring)
            closing = (older - clearance) / (now - older_t) if now > older_t else 0.0
            if not closing > 0.0:
                closing = 0.0
            if self._avoid.stop_rule and clearance < self._avoid.stop_clearance_m + \
                    stopping_distance(closing, fx, self._max_brake_force_n,
                                      self.params.mass_kg, self._brake_lag_s):
                self._stop_latched = True
        # "hands off": the person let go (|F_h| below the threshold for the configured time)
        hands_off = False
        if self._hands_off_force > 0.0:
            if math.hypot(fx, fy) >= self._hands_off_force:
                self._hands_last_on = now
            elif now - self._hands_last_on >= self._hands_off_time:
                hands_off = True
        # ---- allocate
        signs = self.classifier.update(rates)
        for i in range(n):
            rep.motion_signs[i] = signs[i]
        torque = rep.brake_torque_nm
        currents = self._currents
        if self._stop_latched or hands_off:
            # stop rule or hands off: every brake at τ_max, opposing its wheel (holding at
            # rest); hands-off releases as soon as the person holds the handle again
            rep.mode = MODE_STOPPING if self._stop_latched else MODE_HANDS_OFF
            fa = ma = 0.0
            for i in range(n):
                torque[i] = -signs[i] * self._tau_max
                currents[i] = (self.curves[i].current_from_torque(self._tau_max)
                               if self._brakes_enabled else 0.0)
            rep.flags = CLIPPED
        else:
            rep.mode = MODE_RUNNING
            res = self.allocator.allocate(now_piv, signs, fd, md)
            fa, ma = res.force_n, res.moment_nm
            rep.flags = res.flags
            for i in range(n):
                torque[i] = res.brake_torque_nm[i]
                currents[i] = (self.curves[i].current_from_torque(res.command_torque_nm[i])
                               if self._brakes_enabled else 0.0)
        rep.achieved_force_n = fa
        rep.achieved_moment_nm = ma
        check = x + y + alpha + vx + vy + wz + fd + md
        if check - check != 0.0:
            return self._fault(CorruptData("controller", "non-finite estimate"))
        # ---- write
        try:
            io.brakes.write(currents)
        except HalError as exc:
            return self._fault(exc)
        for i in range(n):
            rep.current_a[i] = currents[i]
        return rep

    # -------------------------------------------------------------------- helpers
    def _push_window(self, t: float) -> None:
        h = self._ring_head
        self._ring_time[h] = t
        wheel = self._ring_wheel[h]
        pivot = self._ring_pivot[h]
        for i in range(self.n):
            wheel[i] = self._wheel_total_rad[i]
            pivot[i] = self._pivot_unwrapped[i]
        self._ring_head = (h + 1) % self._window
        if self._ring_count < self._window:
            self._ring_count += 1

    def _window_rates(self, wheel_out, pivot_out) -> None:
        """Mean rates over the window: (newest − oldest) / time between them."""
        count = self._ring_count
        newest = (self._ring_head - 1) % self._window
        oldest = (self._ring_head - count) % self._window
        span = self._ring_time[newest] - self._ring_time[oldest]
        if count < 2 or not span > 0.0:
            for i in range(self.n):
                wheel_out[i] = 0.0
                pivot_out[i] = 0.0
            return
        a, b = self._ring_wheel[newest], self._ring_wheel[oldest]
        pa, pb = self._ring_pivot[newest], self._ring_pivot[oldest]
        inv = 1.0 / span
        for i in range(self.n):
            wheel_out[i] = (a[i] - b[i]) * inv
            pivot_out[i] = (pa[i] - pb[i]) * inv

    def _hold(self) -> None:
        try:
            self.io.brakes.hold()
        except HalError:
            pass

    def _fault(self, exc: HalError) -> ControllerReport:
        """Latch the fault. With ``hold_on_fault`` (standalone use) every brake holds the
        safe current at once; the firmware clears it and ramps to the hold itself."""
        rep = self.report
        rep.mode = MODE_FAULT
        rep.fault = exc
        if self.hold_on_fault:
            for i in range(self.n):
                rep.current_a[i] = self.io.brakes.limits.safe_current_a
            self._hold()
        return rep
