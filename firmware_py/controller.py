"""The brake controller: a pure ``update(state, t) -> command`` in four stages.

The firmware reads every device once per cycle into a :class:`~hal.interfaces.RobotState`
(SI values, calibration applied by the HAL), calls :meth:`Controller.update`, and writes
the returned coil currents. The controller touches no device, reads no clock and keeps no
fault latch: a bad estimate raises, and the firmware's one fault path takes it from there.

Stages, each a small object built once at construction (chosen then, never by string
compares in the cycle), with preallocated buffers:

1. :class:`Estimator` — odometry of the world pose (one forward-kinematics solve per cycle,
   eq. 1–6, derivations.md), wheel rates and the body twist over a short window (a 1 ms
   count difference is far too coarse at 10 000 counts/rev), the representative point P
   and its velocity, and the person's wrench F_h about the rigid wheel;
2. a control law (:class:`PathLaw`, :class:`AvoidLaw`, :class:`NoLaw`): the virtual force
   at P (eq. 19–26), mapped to the desired wrench F_d (eq. 27–30 corrected);
3. safety rules: :class:`StopRule` (brake to a stop when the footprint gets too close to an
   obstacle for the stopping distance) and :class:`HandsOff` (the person let go);
4. :class:`CommandStage`: motion classification, feasible allocation (eq. 7, 15–18) and the
   brake curve (torque → coil current).

``update`` allocates no arrays (a tracemalloc test checks 100 000 cycles).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

from control import BrakeAllocator, BrakeCurve, MotionClassifier, Odometry, RobotParameters
from control.allocation import CLIPPED
from control.calibration import moment_about
from control.estimation import LoadEstimator
from control.laws import (
    barrier_deceleration_m_s2,
    barrier_distance_m,
    braking_capacity_n,
    braking_distance,
    cosine_path_shape,
    footprint_clearance,
    path_error_state,
    path_force,
    path_reference,
    path_yaw_acceleration,
    potential_force,
    representative_point,
    representative_point_velocity,
    virtual_force_to_wrench,
)
from hal.errors import CorruptData
from hal.interfaces import GripSample, RobotState

from .config import ControllerConfig
from .motion_check import MotionCrossCheck


class Mode(enum.IntEnum):
    """What the controller did this cycle (telemetry code = the value)."""

    STARTING = 0
    RUNNING = 1
    STOP_RULE = 2
    FAULT = 3           # the firmware holds the brakes (Firmware.mode; never the controller)
    HANDS_OFF = 4


class Status(enum.IntEnum):
    """What a controller's ``update`` tells the firmware besides its currents."""

    OK = 0
    FINISHED = 1        # a procedure (calibration, verify) is done: the firmware stops


class Command:
    """The currents a controller wants written this cycle, and its status (one instance,
    rewritten every cycle)."""

    __slots__ = ("current_a", "status")

    def __init__(self, n: int) -> None:
        self.current_a = [0.0] * n
        self.status = Status.OK


class ControllerReport:
    """Everything one update computed; one instance, rewritten every cycle (telemetry)."""

    __slots__ = ("time_s", "dt_s", "pose", "twist", "point_p", "pivot_angle_rad",
                 "wheel_rate_rad_s", "human_force_n", "human_moment_nm", "desired_force_n",
                 "desired_moment_nm", "achieved_force_n", "achieved_moment_nm", "brake_torque_nm",
                 "current_a", "motion_signs", "flags", "mode", "clearance_m",
                 "lateral_error_m", "kinematic_residual_m_s", "motion_rate_residual_rad_s",
                 "motion_velocity_residual_m_s", "motion_force_residual_n", "motion_scale",
                 "mass_kg",
                 "disturbance_n", "steps")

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
        self.mode = Mode.STARTING
        self.clearance_m = math.inf
        self.lateral_error_m = 0.0
        self.kinematic_residual_m_s = 0.0
        # the motion cross-checks' residuals (firmware_py/motion_check.py)
        self.motion_rate_residual_rad_s = 0.0
        self.motion_velocity_residual_m_s = 0.0
        self.motion_force_residual_n = 0.0
        self.motion_scale = 1.0
        self.mass_kg = 0.0                  # the load estimate's robot + load
        self.disturbance_n = 0.0            # … and its force along x (gravity, drag)
        self.steps = 0


# ----------------------------------------------------------------------------- estimator


class KinematicCheck:
    """Wheel and pivot rates must agree with one rigid-body twist.

    Each odometry step leaves the residual of its least-squares fit
    (:func:`control.kinematics.kinematic_residual`: two rows per caster, m/s; with the rigid
    wheel's constraint two of the four rows' freedoms are left over). Each row is low-passed
    over ``tau_s`` (a 1 ms count difference is quantised far above any real residual; the
    filtered quantisation error is one count over ``tau_s``). The filtered residual's norm
    beyond ``band_m_s + band_ratio × rim speed`` (the wheels' mean ``|r·ω_w|``, as slip and
    tyre compliance grow with speed) for longer than ``hold_s`` raises ``CorruptData``: a
    pivot angle that is off (a slipping coupling, a wrong zero, a frame that lies within the
    rate limits), or a wheel that slides. Shipped band: 1 cm/s + 5 % of the rim speed; the
    simulator's rolling is exact, so its residual is the quantisation's (docs/firmware.md).
    """

    __slots__ = ("enabled", "band_m_s", "band_ratio", "tau_s", "hold_s", "filtered",
                 "value_m_s", "band_now_m_s", "beyond_s", "_since", "_r")

    def __init__(self, params: RobotParameters, config: ControllerConfig) -> None:
        self.enabled = config.kinematic_check
        self.band_m_s = config.kinematic_band_m_s
        self.band_ratio = config.kinematic_band_ratio
        self.tau_s = config.kinematic_tau_s
        self.hold_s = config.kinematic_hold_s
        self.filtered = [0.0] * (2 * params.caster_count)
        self.value_m_s = 0.0
        self.band_now_m_s = self.band_m_s
        self.beyond_s = 0.0                 # how long the residual has been beyond the band
        self._since = math.inf
        self._r = params.wheel_radius_m

    def reset(self) -> None:
        f = self.filtered
        for k in range(len(f)):
            f[k] = 0.0
        self.value_m_s = 0.0
        self.beyond_s = 0.0
        self._since = math.inf

    def update(self, residual: Sequence[float], dt_s: float, wheel_rates: Sequence[float],
               t_s: float) -> None:
        if not dt_s > 0.0:
            return
        a = dt_s / self.tau_s
        if a > 1.0:
            a = 1.0
        f = self.filtered
        total = 0.0
        for k in range(len(f)):
            v = f[k] + a * (residual[k] - f[k])
            f[k] = v
            total += v * v
        value = math.sqrt(total)
        rim = 0.0
        for w in wheel_rates:
            rim += w if w > 0.0 else -w
        band = self.band_m_s + self.band_ratio * self._r * rim / len(wheel_rates)
        self.value_m_s = value
        self.band_now_m_s = band
        if not value <= band and self.enabled:          # (a NaN residual is beyond too)
            if self._since == math.inf:
                self._since = t_s
            self.beyond_s = t_s - self._since
        else:
            self._since = math.inf
            self.beyond_s = 0.0

    def check(self) -> None:
        """Raise ``CorruptData`` if the residual has been beyond the band too long (the
        controller's update asks; observing in FAULT does not)."""
        if self.beyond_s > self.hold_s:
            raise CorruptData("encoders", f"wheel and pivot rates fit no rigid-body motion: "
                                          f"residual {self.value_m_s:.3f} m/s over the band "
                                          f"{self.band_now_m_s:.3f} m/s for "
                                          f"{self.beyond_s * 1e3:.0f} ms (a pivot angle off, "
                                          "a wheel sliding, or a frame lying)")


class Estimator:
    """Pose, twist, rates, P and the person's wrench from one cycle's :class:`RobotState`.

    The pose is dead reckoning from the wheel increments and pivot angles (the odometry's
    twist over the step is the cycle's one forward-kinematics solve). The control twist is
    that step twist averaged over the last ``rate_window`` samples (the body displacement
    over the window divided by its span), and the wheel rates likewise.
    """

    __slots__ = ("params", "n", "odometry", "pose", "twist", "wheel_rate_rad_s",
                 "wheel_rate_sure_rad_s", "_ring_rate", "_ring_mid", "pivot_angle_rad",
                 "point_p", "point_p_velocity", "human_force_n", "human_lateral_force_n",
                 "human_moment_nm", "dt_s", "_prev_pivot", "_started",
                 "_window", "_ring_time", "_ring_wheel", "_ring_disp", "_head", "_count",
                 "_disp", "_handle", "_wheel", "_R", "check", "twist_time_s")

    def __init__(self, params: RobotParameters, config: ControllerConfig) -> None:
        n = params.caster_count
        self.params = params
        self.n = n
        self.odometry = Odometry(params, config.start_pose)
        self.pose = [0.0, 0.0, 0.0]
        self.twist = [0.0, 0.0, 0.0]
        # the instant the twist is the mean velocity of: the rate window's middle
        self.twist_time_s = -math.inf
        self.wheel_rate_rad_s = [0.0] * n
        # the rate the brakes are classified by: of the window's mean rate, that rate
        # carried forward to the next command (by its change over the last window) and the
        # mean over the window's newer half, the one nearest zero, 0 if their signs differ.
        # The window's rate is the mean over its span, half a window old: a wheel braked to
        # a stop at 40 rad/s² reads 0.2 rad/s when it has already stopped, and its brake
        # would be asked for a torque it can no longer give (eq. 7) for the last few cycles.
        self.wheel_rate_sure_rad_s = [0.0] * n
        self.pivot_angle_rad = [0.0] * n
        self.point_p = [0.0, 0.0]
        self.point_p_velocity = [0.0, 0.0]       # world frame
        self.human_force_n = 0.0                 # F_h along body x
        self.human_lateral_force_n = 0.0
        self.human_moment_nm = 0.0               # about the rigid wheel
        self.dt_s = 0.0
        self._prev_pivot = [0.0] * n
        self._started = False
        k = config.rate_window + 1
        self._window = k
        self._ring_time = [0.0] * k
        self._ring_wheel = [[0.0] * n for _ in range(k)]
        self._ring_disp = [[0.0, 0.0, 0.0] for _ in range(k)]
        self._ring_rate = [[0.0] * n for _ in range(k)]     # each slot's window rate …
        self._ring_mid = [math.nan] * k                      # … and its span's mid-time
        self._head = 0
        self._count = 0
        self._disp = [0.0, 0.0, 0.0]             # body displacement summed since reset
        self._handle = config.handle_m
        self._wheel = params.rigid_wheel_m
        self._R = params.representative_distance_m
        self.check = KinematicCheck(params, config)
        self.reset(config.start_pose)

    def reset(self, pose: Sequence[float]) -> None:
        """Forget all history; the next update is the new reference (nothing jumps)."""
        self.odometry.reset(pose)
        self.pose[0], self.pose[1], self.pose[2] = pose[0], pose[1], pose[2]
        self._started = False
        self._count = 0
        self._disp[0] = self._disp[1] = self._disp[2] = 0.0
        self.check.reset()

    def update(self, state: RobotState) -> None:
        j = state.joints
        n = self.n
        piv = j.pivot_angle_rad
        prev = self._prev_pivot
        new = j.new
        if not self._started:
            for i in range(n):
                prev[i] = piv[i]
            self._started = True
            new = True                 # the reference sample opens the window
        dt = j.dt_s
        self.dt_s = dt
        odo = self.odometry
        disp = self._disp
        if new:
            if dt > 0.0:
                odo.update(j.wheel_increment_rad, prev, piv, dt)
                vx, vy, wz = odo.twist
                disp[0] += vx * dt
                disp[1] += vy * dt
                disp[2] += wz * dt
            # push the sample into the rate window (a ring of times, wheel angles and the
            # summed body displacement)
            h = self._head
            window = self._window
            self._ring_time[h] = j.timestamp_s
            ring = self._ring_wheel[h]
            wheel = j.wheel_angle_rad
            for i in range(n):
                ring[i] = wheel[i]
            rd = self._ring_disp[h]
            rd[0] = disp[0]
            rd[1] = disp[1]
            rd[2] = disp[2]
            h += 1
            self._head = h = 0 if h == window else h
            count = self._count
            if count < window:
                self._count = count = count + 1
            # mean rates over the window: (newest − oldest) / the time between them
            newest = h - 1 if h else window - 1
            oldest = h - count
            if oldest < 0:
                oldest += window
            span = self._ring_time[newest] - self._ring_time[oldest]
            rates, tw = self.wheel_rate_rad_s, self.twist
            # a part-filled window's short span turns one count of jitter into a large
            # rate (one count over 1 ms is 0.6 rad/s): rates start once it is full
            sure = self.wheel_rate_sure_rad_s
            if count < window or not span > 0.0:
                for i in range(n):
                    rates[i] = sure[i] = 0.0
                self._ring_mid[newest] = math.nan
                tw[0] = tw[1] = tw[2] = 0.0
                self.twist_time_s = j.timestamp_s
            else:
                inv = 1.0 / span
                ra, rb = self._ring_wheel[newest], self._ring_wheel[oldest]
                t_new = self._ring_time[newest]
                mid = t_new - 0.5 * span
                self.twist_time_s = mid
                old_mid = self._ring_mid[oldest]        # the rate a window ago (NaN: none)
                lever = 0.0
                if mid > old_mid:
                    # extrapolate from the span's middle to the next command, a cycle on
                    lever = (t_new - mid + dt) / (mid - old_mid)
                old_rates = self._ring_rate[oldest]
                kept = self._ring_rate[newest]
                self._ring_mid[newest] = mid
                # the window's newer half: half as old, twice as coarse (a deceleration
                # that began inside the window shows in it before the extrapolation sees it)
                half = newest - (window - 1) // 2
                if half < 0:
                    half += window
                rh = self._ring_wheel[half]
                half_span = t_new - self._ring_time[half]
                inv_half = 1.0 / half_span if half_span > 0.0 else 0.0
                for i in range(n):
                    w = (ra[i] - rb[i]) * inv
                    rates[i] = w
                    kept[i] = w
                    ahead = w + (w - old_rates[i]) * lever
                    recent = (ra[i] - rh[i]) * inv_half if inv_half else w
                    if w * ahead <= 0.0 or w * recent <= 0.0:
                        sure[i] = 0.0
                    else:
                        v = w if abs(w) <= abs(ahead) else ahead
                        sure[i] = v if abs(v) <= abs(recent) else recent
                da, db = self._ring_disp[newest], self._ring_disp[oldest]
                tw[0] = (da[0] - db[0]) * inv
                tw[1] = (da[1] - db[1]) * inv
                tw[2] = (da[2] - db[2]) * inv
            if dt > 0.0:
                self.check.update(odo.residual_m_s, dt, rates, j.timestamp_s)
        mine = self.pivot_angle_rad
        for i in range(n):
            prev[i] = mine[i] = piv[i]
        pose = self.pose
        alpha = odo.heading_rad
        pose[0] = odo.x_m
        pose[1] = odo.y_m
        pose[2] = alpha
        # P and its world velocity (the body velocity of P, rotated)
        px, py = representative_point(pose, self._wheel, self._R)
        pp = self.point_p
        pp[0] = px
        pp[1] = py
        pv = self.point_p_velocity
        pv[0], pv[1] = representative_point_velocity(self.twist, alpha, self._wheel, self._R)
        # the HAL gave the wrench in the body frame; its moment about the rigid wheel
        force, torque = state.wrench.force_n, state.wrench.torque_nm
        fx = self.human_force_n = force[0]
        fy = self.human_lateral_force_n = force[1]
        self.human_moment_nm = moment_about(fx, fy, torque[2], self._handle, self._wheel)


# ---------------------------------------------------------------------------- the laws


class NoLaw:
    """No steering: F_d = 0 (the brakes only keep their residual)."""

    __slots__ = ()
    #: the allocation weight this law wants (None: the configured W, default M⁻¹)
    allocation_weight = None

    def wrench(self, est: Estimator, load: LoadEstimator, report: ControllerReport
               ) -> tuple[float, float]:
        return (0.0, 0.0)


class PathLaw:
    """Eq. (19)–(21): follow ``y = b·cos(2πx/a)`` with a PD force on P's lateral error,
    mapped to the wrench about the rigid wheel (eq. 27–30 corrected)."""

    __slots__ = ("period_m", "amplitude_m", "kp", "kd", "_R")
    allocation_weight = None

    def __init__(self, params: RobotParameters, config: ControllerConfig) -> None:
        p = config.path
        self.period_m, self.amplitude_m = p.period_m, p.amplitude_m
        self.kp, self.kd = p.kp_n_per_m, p.kd_n_s_per_m
        self._R = params.representative_distance_m

    def wrench(self, est: Estimator, load: LoadEstimator, report: ControllerReport
               ) -> tuple[float, float]:
        px, py = est.point_p
        pvx, pvy = est.point_p_velocity
        y_des, y_rate_des = path_reference(px, pvx, self.period_m, self.amplitude_m)
        report.lateral_error_m = py - y_des
        force = path_force(py, pvy, y_des, y_rate_des, self.kp, self.kd)
        return virtual_force_to_wrench(force, est.pose[2], self._R)


#: the moment-first law's allocation weight W = diag(w_f, w_n): a squared newton of force
#: error weighs as 1e-6 of a squared newton-metre of moment error, so the moment is met
#: first and, among the torques that meet it, the force nearest the one asked (no braking
#: along the travel)
MOMENT_FIRST_WEIGHT = (1e-6, 1.0)


class MomentFirstPathLaw:
    """The path law at the brakes' limit (docs/control.md#the-moment-first-path-law).

    The moment about the rigid wheel turns P onto the path: the yaw acceleration that gives
    P's normal error ``ë = −ω²e − 2ζωė`` (:func:`control.laws.path_yaw_acceleration`), the
    path's curvature taken ``preview_s`` ahead (the brakes' lag), times the yaw inertia
    estimate, plus the yaw drag, less the person's moment the handle measures. The force
    along the travel asked is zero: the allocation (:data:`MOMENT_FIRST_WEIGHT`) meets the
    moment with the least braking, so the brakes never both clamp to chase an error."""

    __slots__ = ("period_m", "amplitude_m", "kp", "kd", "preview_s", "inertia_kgm2",
                 "robot_mass_kg", "radius2", "yaw_damping", "approach_slope", "_R", "_wheel")
    allocation_weight = MOMENT_FIRST_WEIGHT

    def __init__(self, params: RobotParameters, config: ControllerConfig) -> None:
        p = config.path
        self.period_m, self.amplitude_m = p.period_m, p.amplitude_m
        w, z = p.bandwidth_rad_s, p.damping_ratio
        self.kp, self.kd = w * w, 2.0 * z * w
        self.preview_s = p.preview_s
        self.inertia_kgm2 = params.inertia_kgm2
        self.robot_mass_kg = params.mass_kg
        self.radius2 = p.load_radius_m * p.load_radius_m
        self.yaw_damping = params.damping_n_m_s_per_rad
        self._R = params.representative_distance_m
        self._wheel = params.rigid_wheel_m
        self.approach_slope = math.tan(math.radians(p.approach_deg))

    def wrench(self, est: Estimator, load: LoadEstimator, report: ControllerReport
               ) -> tuple[float, float]:
        px, py = est.point_p
        pvx, pvy = est.point_p_velocity
        alpha = est.pose[2]
        tw = est.twist
        yaw_rate = tw[2]
        u = tw[0] - yaw_rate * self._wheel[1]
        error, rate, theta, v_t = path_error_state(px, py, pvx, pvy, self.period_m,
                                                   self.amplitude_m)
        report.lateral_error_m = error
        # the curvature where P will be when the brakes have answered
        _, kappa, _ = cosine_path_shape(px + pvx * self.preview_s, self.period_m,
                                        self.amplitude_m)
        accel = path_yaw_acceleration(error, rate, alpha - theta, u, yaw_rate, v_t, kappa,
                                      self._R, self.kp, self.kd,
                                      0.02 + abs(v_t) * self.approach_slope)
        extra = load.mass_kg - self.robot_mass_kg
        inertia = self.inertia_kgm2 + (extra if extra > 0.0 else 0.0) * self.radius2
        moment = inertia * accel + self.yaw_damping * yaw_rate - est.human_moment_nm
        return (0.0, moment)


class AvoidLaw:
    """Eq. (24)–(26): the repulsive potential of the known obstacles, acting at P."""

    __slots__ = ("obstacles", "influence_m", "gain", "inflation_m", "_R")
    allocation_weight = None

    def __init__(self, params: RobotParameters, config: ControllerConfig) -> None:
        a = config.avoid
        self.obstacles = config.obstacles
        self.influence_m, self.gain, self.inflation_m = a.influence_m, a.gain, a.inflation_m
        self._R = params.representative_distance_m

    def wrench(self, est: Estimator, load: LoadEstimator, report: ControllerReport
               ) -> tuple[float, float]:
        force = potential_force(est.point_p, self.obstacles, self.influence_m, self.gain,
                                self.inflation_m)
        return virtual_force_to_wrench(force, est.pose[2], self._R)


def make_law(params: RobotParameters, config: ControllerConfig
             ) -> NoLaw | PathLaw | MomentFirstPathLaw | AvoidLaw:
    """The configured law, chosen once at construction."""
    if config.law == "path":
        if config.path.form == "moment_first":
            return MomentFirstPathLaw(params, config)
        return PathLaw(params, config)
    if config.law == "avoid":
        return AvoidLaw(params, config)
    return NoLaw()


# ------------------------------------------------------------------------ safety rules


class StopRule:
    """Brake to a stop (latched until reset) when the footprint's clearance to an obstacle
    falls below ``stop_clearance_m`` plus the stopping distance at the closing speed (how
    fast the clearance shrinks, over the rate window), with the braking capacity of the
    casters' true angles and the turn (:func:`control.laws.braking_capacity_n`), of which
    it counts on ``capacity_factor``, against the heaviest mass the load estimate allows,
    the person's push and the slope along the travel (docs/control.md#the-stop-rule).
    Independent of the potential, whose force vanishes at contact (derivations.md,
    "Weakness")."""

    __slots__ = ("enabled", "obstacles", "footprint", "clearance_m", "capacity_n",
                 "capacity_factor", "deceleration_m_s2", "params", "brake_lag_s", "latched",
                 "closing_m_s", "push_accel_m_s2", "clearance_now_m", "_ring", "_times",
                 "_head")

    def __init__(self, params: RobotParameters, config: ControllerConfig) -> None:
        self.enabled = config.avoid.stop_rule and bool(config.obstacles)
        self.obstacles = config.obstacles
        self.footprint = config.footprint_m
        self.clearance_m = config.avoid.stop_clearance_m
        # all brakes at τ_max with the casters aligned with the motion: the most there is;
        # each cycle uses the capacity of the casters' true angles (braking_capacity_n)
        self.params = params
        self.capacity_n = (params.caster_count * params.brake_max_torque_nm
                           / params.wheel_radius_m)
        self.brake_lag_s = config.avoid.brake_lag_s
        self.capacity_factor = config.avoid.capacity_factor
        self.deceleration_m_s2 = 0.0
        # this cycle's closing speed, clearance and the acceleration the push and the slope
        # give (what the stop barrier plans with)
        self.closing_m_s = 0.0
        self.clearance_now_m = math.inf
        self.push_accel_m_s2 = 0.0
        k = config.rate_window + 1
        self._ring = [math.inf] * k
        self._times = [-math.inf] * k
        self._head = 0
        self.latched = False

    def reset(self) -> None:
        self.latched = False
        for k in range(len(self._ring)):
            self._ring[k] = math.inf
            self._times[k] = -math.inf

    def update(self, est: Estimator, load: LoadEstimator, now: float,
               report: ControllerReport) -> bool:
        if not self.obstacles:
            return False
        clearance = footprint_clearance(est.pose, self.footprint, self.obstacles)
        report.clearance_m = clearance
        k = self._head
        older, older_t = self._ring[k], self._times[k]
        self._ring[k] = clearance
        self._times[k] = now
        self._head = (k + 1) % len(self._ring)
        closing = (older - clearance) / (now - older_t) if now > older_t else 0.0
        if not closing > 0.0:
            closing = 0.0
        # what the brakes can do against the travel with the casters where they are (at 30°
        # the paper robot's 80 N are 69 N), not the aligned maximum
        capacity = braking_capacity_n(self.params, est.pivot_angle_rad, est.twist)
        self.capacity_n = capacity
        # the deceleration the brakes give (control.estimation): their force over the
        # heaviest mass the load estimate allows, less the acceleration the person's push
        # gives (either sign: pulling back is no promise) and the slope's along the travel
        # if it pushes (downhill). The push's acceleration takes the point estimate of the
        # mass: push and slope are told apart only by a change of push, but their sum's
        # acceleration is known as soon as the robot has rolled free (and an estimate that
        # took too little mass took a slope too small to make up for it, which counts only
        # when it pushes). Before anything is learnt: the rated load on a level floor,
        # (0.8·F_brakes − F_push)/m_max.
        accel = abs(est.human_force_n) * load.inverse_mass
        along = load.accel_bias_m_s2 if est.twist[0] >= 0.0 else -load.accel_bias_m_s2
        if along > 0.0:
            accel += along
        decel = capacity * self.capacity_factor * load.inverse_mass_low - accel
        self.deceleration_m_s2 = decel
        self.closing_m_s = closing
        self.clearance_now_m = clearance
        self.push_accel_m_s2 = accel
        if self.enabled and clearance < self.clearance_m + braking_distance(
                closing, decel, self.brake_lag_s):
            self.latched = True
        return self.latched


class StopBarrier:
    """The stop rule's barrier as a control barrier function (docs/control.md#the-stop-
    barrier): before the stop rule must brake everything, the least braking force along
    the travel that keeps ``h`` = clearance − ``stop_clearance_m`` − stopping distance from
    falling faster than ``−γ·h`` (:func:`control.laws.barrier_deceleration_m_s2`), counted
    with the stop rule's own deceleration, push and heaviest mass. The law's moment stays:
    the robot slows and still steers. When that force is more than the brakes have, ``h``
    goes negative and the stop rule latches, as before."""

    __slots__ = ("rate_per_s", "brake_lag_s", "force_n", "braking", "peak_push_n",
                 "_memory_s")

    def __init__(self, config: ControllerConfig) -> None:
        self.rate_per_s = config.avoid.barrier_rate_per_s
        self.brake_lag_s = config.avoid.brake_lag_s
        self.force_n = 0.0
        self.braking = False
        self.peak_push_n = 0.0
        self._memory_s = config.avoid.barrier_push_memory_s

    def reset(self) -> None:
        self.force_n = 0.0
        self.braking = False
        self.peak_push_n = 0.0

    def force_along_x(self, rule: StopRule, load: LoadEstimator, speed_m_s: float,
                      push_n: float, dt_s: float, law_force_n: float) -> float:
        """The law's force along x, or the barrier's braking if it asks more (then
        :attr:`braking`: the allocation drops the law's weight, so the braking is not
        traded for the law's moment)."""
        self.force_n = 0.0
        self.braking = False
        # the strongest push of the last barrier_push_memory_s (decaying): a person braked
        # pushes harder (their speed integral winds up), so the stopping distance the
        # barrier keeps is the one against the push this person has shown, not the push of
        # the moment (avoid seed 41: 18 N as the barrier began, 42 N half a second later,
        # and the stop rule latched too late at 0.69 m/s)
        push = push_n if push_n > 0.0 else -push_n
        peak = self.peak_push_n
        if not self._memory_s > 0.0:
            peak = 0.0                       # no memory: the push of the moment alone
        elif dt_s > 0.0:
            keep = dt_s / self._memory_s
            peak *= 1.0 - (keep if keep < 1.0 else 1.0)
        self.peak_push_n = peak = push if push > peak else peak
        if not (rule.enabled and self.rate_per_s > 0.0) or rule.clearance_now_m == math.inf:
            return law_force_n
        # the closing speed the barrier counts is at least the robot's own speed: rolling
        # past an obstacle the clearance hardly shrinks, but a turn can point the robot at
        # it faster than the stop rule, which watches the clearance shrink, then stops it
        # (avoid seed 35: 0.9 m/s at 0.18 m). So near an obstacle the robot goes no faster
        # than it could stop from within the clearance left.
        speed = speed_m_s if speed_m_s > 0.0 else -speed_m_s
        closing = rule.closing_m_s if rule.closing_m_s > speed else speed
        planned = rule.deceleration_m_s2 - (peak - push) * load.inverse_mass
        # … and over the brakes' lag the robot may gain speed from the push this person has
        # shown and is not pushing now, before the brakes bite: a robot slowed to a crawl
        # near an obstacle is not safe from a person who pauses and pulls again (seed 41:
        # 0.13 → 0.31 m/s at 0.25 m after a pause). (The push of the moment is the stop
        # rule's, in its deceleration and its v·τ; counting it again here kept the
        # dead-ahead scene 0.3 m short, standing, with the person pulling.)
        lag_accel = (peak - push) * load.inverse_mass
        barrier = rule.clearance_now_m - rule.clearance_m - barrier_distance_m(
            closing, planned, self.brake_lag_s, lag_accel)
        decel = barrier_deceleration_m_s2(barrier, closing, planned, self.brake_lag_s,
                                          self.rate_per_s, lag_accel)
        if not decel > 0.0:
            return law_force_n
        # the brakes' force that gives it: the wanted deceleration plus what the push and
        # the slope accelerate, at the heaviest mass (1/inverse_mass_low)
        force = (decel + rule.push_accel_m_s2) / load.inverse_mass_low
        self.force_n = force
        if speed_m_s > 0.01 and law_force_n > -force:
            self.braking = True
            return -force
        if speed_m_s < -0.01 and law_force_n < force:
            self.braking = True
            return force
        return law_force_n


class HandsOff:
    """The person let go: the handle's horizontal force below ``hands_off_force_n`` for
    ``hands_off_time_s``. Not the vertical axis: a bag hung on the handle weighs on it as
    resting hands do, and would keep the rule from ever braking (so a person walking
    downhill who pushes with almost nothing is braked, the safe side). Releases as soon as
    the person holds the handle again. (A force of 0 turns it off for unit tests that build
    the config directly; a parsed config refuses anything under 1 N.)"""

    __slots__ = ("force_n", "time_s", "_last_on")

    def __init__(self, config: ControllerConfig) -> None:
        self.force_n = config.hands_off_force_n
        self.time_s = config.hands_off_time_s
        self._last_on = -math.inf

    def reset(self) -> None:
        self._last_on = -math.inf

    def update(self, est: Estimator, grip: GripSample | None, now: float) -> bool:
        if grip is not None and not grip.closed:
            # the grip switch open: hands off, whatever the F/T sensor says
            self._last_on = -math.inf
            return True
        if not self.force_n > 0.0:
            return False
        # the horizontal force only: a bag hung on the handle weighs on it too, and must not
        # count as a hand holding the robot
        fx, fy = est.human_force_n, est.human_lateral_force_n
        if fx * fx + fy * fy >= self.force_n * self.force_n:
            self._last_on = now
            return False
        return now - self._last_on >= self.time_s


class GripForceCheck:
    """With the grip switch open no hand is on the handle, so the F/T sensor's horizontal
    force must be near its zero: its magnitude, low-passed over ``GRIP_FORCE_TAU_S`` from
    0 N at the grip's opening (a single noisy sample neither trips nor resets it), beyond
    ``grip_open_force_n`` for ``grip_open_hold_s`` is a drifting or stuck sensor (or a bias
    the calibration got wrong, or a hand on the handle that does not grip), a ``CorruptData``
    of the F/T sensor. The two hands-on signals are diverse: a wrong-but-fresh force
    disagrees with the switch. While the grip is open the brakes hold anyway, so the hold
    can be long enough to ride out the handle's and a hanging bag's swing as the robot
    stops."""

    __slots__ = ("force_n", "hold_s", "_since", "value_n")

    def __init__(self, config: ControllerConfig) -> None:
        self.force_n = config.grip_open_force_n
        self.hold_s = config.grip_open_hold_s
        self._since = math.inf
        self.value_n = 0.0

    def reset(self) -> None:
        self._since = math.inf
        self.value_n = 0.0

    def check(self, est: Estimator, grip: GripSample | None, now: float) -> None:
        if grip is None or grip.closed:
            self._since = math.inf
            self.value_n = 0.0
            return
        fx, fy = est.human_force_n, est.human_lateral_force_n
        a = est.dt_s / GRIP_FORCE_TAU_S
        if not a < 1.0:
            a = 1.0
        elif a < 0.0:
            a = 0.0
        value = self.value_n + a * (math.sqrt(fx * fx + fy * fy) - self.value_n)
        self.value_n = value
        if value <= self.force_n:                 # (a NaN is beyond: it raises below)
            self._since = math.inf
            return
        if self._since == math.inf:
            self._since = now
        if now - self._since > self.hold_s:
            raise CorruptData("ft_sensor", f"reads {value:.1f} N across the handle with the "
                                           f"grip switch open for "
                                           f"{(now - self._since) * 1e3:.0f} ms (at most "
                                           f"{self.force_n:g} N with no hand gripping): a "
                                           "hand on the handle without the grip, a drifting "
                                           "or stuck F/T sensor, a wrong bias, or a grip "
                                           "switch stuck open")


#: the grip-open force check's low-pass (s): a sample's noise averages out over ~200
#: samples (the magnitude's mean stays ~1.25 σ: 0.1 N for the sensor's, far under 5 N)
GRIP_FORCE_TAU_S = 0.1


# ----------------------------------------------------------------------- command stage


class CommandStage:
    """Motion classification, the feasible allocation and the brake curves."""

    __slots__ = ("n", "allocator", "plain", "classifier", "curves", "enabled", "tau_max",
                 "_stop_current")

    def __init__(self, params: RobotParameters, config: ControllerConfig,
                 curves: Sequence[BrakeCurve],
                 law_weight: tuple[float, float] | None = None) -> None:
        self.n = params.caster_count
        weight = (config.allocation_weight if config.allocation_weight is not None
                  else law_weight)
        self.allocator = BrakeAllocator(params, weight=weight,
                                        regularisation=config.regularisation)
        # while the controller brakes on top of the law (overspeed, brake assist, the stop
        # barrier): the allocation without the law's weight, so a moment-first law's moment
        # does not take the braking away (at φ = 0, −200 N and 10 N·m asked give −41 N
        # moment-first, −80 N without)
        self.plain = (BrakeAllocator(params, weight=config.allocation_weight,
                                     regularisation=config.regularisation)
                      if law_weight is not None and config.allocation_weight is None
                      else self.allocator)
        self.classifier = MotionClassifier(self.n, config.start_threshold_rad_s,
                                           config.stop_threshold_rad_s)
        self.curves = list(curves)
        self.enabled = config.brakes_enabled
        self.tau_max = params.brake_max_torque_nm
        self._stop_current = [c.current_from_torque(self.tau_max) for c in self.curves]

    def reset(self) -> None:
        self.classifier.reset()

    def allocate(self, est: Estimator, fd: float, md: float, stop: bool,
                 report: ControllerReport, out_current_a: list[float],
                 safety_braking: bool = False) -> None:
        n = self.n
        signs = self.classifier.update(est.wheel_rate_sure_rad_s)
        torque = report.brake_torque_nm
        enabled = self.enabled
        for i in range(n):
            report.motion_signs[i] = signs[i]
        if stop:
            # every brake at τ_max, opposing its wheel (holding at rest)
            for i in range(n):
                torque[i] = -signs[i] * self.tau_max
                out_current_a[i] = self._stop_current[i] if enabled else 0.0
            report.flags = CLIPPED
            report.achieved_force_n = report.achieved_moment_nm = 0.0
            return
        allocator = self.plain if safety_braking else self.allocator
        res = allocator.allocate(est.pivot_angle_rad, signs, fd, md)
        report.flags = res.flags
        report.achieved_force_n = res.force_n
        report.achieved_moment_nm = res.moment_nm
        curves = self.curves
        for i in range(n):
            if signs[i] == 0:
                # a wheel at rest can only give the wrench it was allocated by holding, and a
                # held wheel keeps the robot from moving at all (the person pushes, the
                # brakes hold, nothing changes: a deadlock), so it gets no current; steering
                # starts once it rolls. Holding is the stop rule's and hands-off's job.
                torque[i] = 0.0
                out_current_a[i] = 0.0
                continue
            torque[i] = res.brake_torque_nm[i]
            out_current_a[i] = (curves[i].current_from_torque(res.command_torque_nm[i])
                                if enabled else 0.0)


# -------------------------------------------------------------------------- controller


class Controller:
    """The robot's brake controller: ``update(state, t) -> Command``, pure and in stages."""

    def __init__(self, params: RobotParameters, config: ControllerConfig,
                 brake_curve: BrakeCurve | Sequence[BrakeCurve] | None = None) -> None:
        n = params.caster_count
        self.params = params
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
        self.estimator = Estimator(params, config)
        self.law = make_law(params, config)
        self.stop_rule = StopRule(params, config)
        self.barrier = StopBarrier(config)
        # the carried mass and the slope, which no sensor sees (control.estimation); free
        # rolling counts once the brakes' torque has decayed (0.9 s: three of the slowest
        # lag a powder brake of this size has, whatever the stop rule plans with)
        self.load = LoadEstimator(params.mass_kg, config.max_load_kg)
        self._rigid_wheel_y = params.rigid_wheel_m[1]
        self._assist = config.brake_assist
        self._max_speed = config.max_speed_m_s
        self._overspeed_gain = config.overspeed_gain_n_s_per_m
        self.hands_off = HandsOff(config)
        self.grip_force = GripForceCheck(config)
        # encoders, IMU and F/T against each other (issue #23)
        self.motion = MotionCrossCheck(params, config, curves)
        self.command_stage = CommandStage(params, config, curves, self.law.allocation_weight)
        self.report = ControllerReport(n)
        self.command = Command(n)
        # the report shows the stages' own buffers (no copies per cycle)
        est, rep = self.estimator, self.report
        rep.pose, rep.twist, rep.point_p = est.pose, est.twist, est.point_p
        rep.pivot_angle_rad, rep.wheel_rate_rad_s = est.pivot_angle_rad, est.wheel_rate_rad_s
        rep.current_a = self.command.current_a

    @property
    def curve(self) -> BrakeCurve:
        return self.curves[0]

    def reset(self, pose: Sequence[float] | None = None) -> None:
        """Forget all history (at activation, after a reset): the next update is the new
        reference, so nothing jumps. ``pose`` resets the odometry (default: the start pose)."""
        self.estimator.reset(pose if pose is not None else self.config.start_pose)
        self.stop_rule.reset()
        self.barrier.reset()
        self.load.reset()
        self.hands_off.reset()
        self.grip_force.reset()
        self.motion.reset()
        self.command_stage.reset()
        self.report.mode = Mode.STARTING

    def forget_held(self) -> None:
        """A self-test begins (boot, reset): the held samples start again."""
        self.motion.forget_held()

    def held(self, state: RobotState) -> None:
        """A state read while the firmware holds the robot still (the self-test): the motion
        cross-checks take the floor's gravity and the gyro's bias from it."""
        self.motion.held(state.imu, self.estimator.pose[2])

    def observe(self, state: RobotState, t: float) -> None:
        """Only the estimator, on a state read while the firmware holds the brakes (FAULT,
        the stop ramp): the pose keeps following the robot, nothing is commanded."""
        est = self.estimator
        est.update(state)
        self.load.update(t, 0.0, 0.0, est.pose[2], True)   # held: nothing to learn
        rep = self.report
        rep.time_s = t
        rep.dt_s = est.dt_s
        rep.human_force_n = est.human_force_n
        rep.human_moment_nm = est.human_moment_nm

    def update(self, state: RobotState, t: float) -> Command:
        """One control cycle on the state the firmware read at ``t``. Raises
        ``CorruptData`` for a non-finite estimate (the firmware faults)."""
        rep = self.report
        est = self.estimator
        rep.time_s = t
        rep.steps += 1
        est.update(state)
        est.check.check()
        rep.kinematic_residual_m_s = est.check.value_m_s
        # (the currents are last cycle's: what the brakes were told before this sample)
        motion = self.motion
        motion.update(state.imu, est.pose, est.twist, est.twist_time_s, est.human_force_n,
                      self.command.current_a, t)
        rep.motion_rate_residual_rad_s = motion.rate_residual
        rep.motion_velocity_residual_m_s = motion.velocity_residual
        rep.motion_force_residual_n = motion.force_residual_n
        rep.motion_scale = motion.scale
        # ---- control law → F_d (eq. 27–30, corrected)
        fd, md = self.law.wrench(est, self.load, rep)
        pose = est.pose
        tw = est.twist
        # ---- brake assist and overspeed (ours): the person holding the robot back is
        # helped (on a slope a person may not hold a loaded robot alone), and a robot
        # rolling faster than anyone walks is braked whatever the law asks
        u = tw[0] - tw[2] * self._rigid_wheel_y
        push = est.human_force_n
        safety_braking = False
        if push * u < 0.0 and (u > 0.05 or u < -0.05) and self._assist > 0.0:
            fd += self._assist * push
            safety_braking = True
        if u > self._max_speed:
            fd -= self._overspeed_gain * (u - self._max_speed)
            safety_braking = True
        elif u < -self._max_speed:
            fd -= self._overspeed_gain * (u + self._max_speed)
            safety_braking = True
        # ---- the load: free rolling if no brake was asked for current last cycle
        command = self.command
        braking = False
        for current in command.current_a:
            if current > 0.0:
                braking = True
        load = self.load
        load.update(t, u, push, pose[2], braking)
        rep.mass_kg = load.mass_kg
        rep.disturbance_n = load.disturbance_n
        # ---- safety rules
        stop = self.stop_rule.update(est, load, t, rep)
        if not stop:
            fd = self.barrier.force_along_x(self.stop_rule, load, u, push, est.dt_s, fd)
        grip = state.grip
        self.grip_force.check(est, grip, t)
        hands_off = self.hands_off.update(est, grip, t)
        # ---- command
        # (stopping, the allocation is not used: the flag needs no reset then)
        self.command_stage.allocate(est, fd, md, stop or hands_off, rep, command.current_a,
                                    safety_braking or (not stop and self.barrier.braking))
        rep.mode = (Mode.STOP_RULE if stop else Mode.HANDS_OFF) if (stop or hands_off) \
            else Mode.RUNNING
        check = (pose[0] + pose[1] + pose[2] + tw[0] + tw[1] + tw[2] + fd + md
                 + est.human_force_n + est.human_moment_nm)
        for i in range(self.n):
            check += est.pivot_angle_rad[i]
        if check - check != 0.0:
            raise CorruptData("controller", "non-finite estimate")
        # ---- report (pose, twist, P, pivots, rates and currents are the stages' own lists)
        rep.dt_s = est.dt_s
        rep.human_force_n = est.human_force_n
        rep.human_moment_nm = est.human_moment_nm
        rep.desired_force_n = fd
        rep.desired_moment_nm = md
        command.status = Status.OK
        return command

