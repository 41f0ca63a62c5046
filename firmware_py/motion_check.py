"""The motion cross-checks (issue #23): encoders, IMU and F/T sensor, each against the others.

A sensor that keeps sending fresh, well-formed, in-range data that is wrong passes every
check of its own. What catches it is diversity: three sensors that measure the same motion
by different physics. Per new IMU sample:

* **gyro ↔ encoders** (yaw rate): ``r_ω = LP(ω_gyro − b̂_g − ω_enc)``, low-passed over
  ``RATE_TAU_S``. The gyro's bias ``b̂_g`` starts at zero and follows the residual slowly
  (``BIAS_TAU_S``) while it is small, clamped to what a trimmed MEMS part can have.
* **accelerometer ↔ encoders** (velocity): a complementary observer of the IMU point's
  world velocity, ``v̇_o = R(ψ)(f − b̂_a) + ĝ − (v_o − v_enc)/OBSERVER_TAU_S``; its residual
  ``r_v = v_o − v_enc`` is the leaky integral of the two accelerations' difference, so a
  frozen count shows as the whole speed and a scaled one as its part of every change of
  speed. An accelerometer measures specific force (acceleration minus gravity): ``ĝ``, the
  floor's gravity in the world frame (a plane's is constant there), starts from the first
  sample (the robot starts at rest, held) and follows slowly, like the accelerometer's
  body-fixed bias ``b̂_a`` (the robot's turning tells the two apart).
* **accelerometer ↔ F/T** (force along the body x axis, nearly straight motion): the brakes
  only take energy out and drag opposes, so with the robot's true mass ``m`` in
  ``[m_robot, m_robot + max_load]``: ``F_h − F_cap − D·|u| ≤ m·f_x ≤ F_h`` along the
  motion, ``F_cap`` what the brakes' recent currents can give. Gravity does not enter: the
  accelerometer does not see it either.

A residual beyond ``band + motion_band_ratio × (the motion's size)`` for ``motion_hold_s``
raises :class:`~hal.errors.Inconsistent` naming the sensor the other two outvote:

* gyro or velocity out, F/T ↔ IMU in: **encoders** (the IMU agrees with the push);
* gyro or velocity out, F/T ↔ IMU out too (within ``VOTE_MEMORY_S``): **imu**;
* F/T ↔ IMU out alone: **ft_sensor** (encoders and IMU agree on the motion).

The F/T check is one-sided and holds only while the robot moves nearly straight; an IMU
fault it cannot see is named "encoders" (docs/threat-model.md says which cases are told
apart). Whatever the name, it is a FAULT: the brakes go to the hold.

No arrays are allocated per cycle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from control import BrakeCurve, RobotParameters
from control.estimation import GRAVITY_M_S2
from hal.errors import Inconsistent
from hal.interfaces import ImuSample

from .config import BRAKE_GAIN_TOLERANCE, ControllerConfig

#: the floor's gravity is the mean of the first this many samples while the encoders say
#: the robot is at rest (slower than ANCHOR_SPEED_M_S): 50 ms at 1 kHz, 0.2 s at 250 Hz
ANCHOR_SAMPLES = 50
ANCHOR_SPEED_M_S = 0.01
#: the yaw-rate residual's low-pass (s): the gyro's white noise (5 mrad/s a sample) falls
#: to ~0.5 mrad/s, a turn's start still shows within a few tens of ms
RATE_TAU_S = 0.05
#: the velocity observer's leak towards the encoders (s): a constant accelerometer error
#: e gives a residual e·τ (0.05 m/s² → 0.025 m/s), a frozen count the whole speed
OBSERVER_TAU_S = 0.5
#: how slowly the biases and the floor's gravity follow (s): far slower than any fault the
#: checks must catch (they catch it in ≲ 1 s), fast enough for a floor whose slope changes
#: over metres. They follow only while the residual is within half its band
BIAS_TAU_S = 5.0
#: what a trimmed MEMS part's biases can be: the estimates stay within (rad/s, m/s²)
MAX_GYRO_BIAS_RAD_S = 0.03
MAX_ACCEL_BIAS_M_S2 = 0.5
#: the floor's gravity estimate stays within g·sin(15°) (the steepest floor we model)
MAX_FLOOR_GRAVITY_M_S2 = GRAVITY_M_S2 * math.sin(math.radians(15.0))
#: the F/T check's low-pass of both sides (s): the push and the acceleration compared over
#: the same time (a hand's force reaches the body through the arms' and tyres' give)
FORCE_TAU_S = 0.05
#: the F/T check holds only along nearly straight motion faster than this (m/s) …
FORCE_MIN_SPEED_M_S = 0.1
#: … turning slower than this (rad/s): the casters trail, so each brake's force opposes the
#: motion along x, and the IMU's lever-arm accelerations stay small
FORCE_MAX_TURN_RAD_S = 0.3
#: the brakes' torque decays after a current falls over the powder's lag; the capacity the
#: check allows decays no faster than the slowest lag a powder brake of this size has (s),
#: and is the calibration's torque times the most a brake may be off it (the calibration's
#: own tolerance: a sweep's brakes are up to 12 % off, their lag up to 0.23 s)
BRAKE_DECAY_S = 0.3
BRAKE_MARGIN = 1.0 + BRAKE_GAIN_TOLERANCE
#: the brakes' share of their top torque, as commanded, beyond which the velocity and scale
#: checks rest
BRAKING_GATE = 0.5
#: the rolling drag the check allows: this many times the robot file's D
DRAG_MARGIN = 3.0
#: the scale check: every SCALE_BLOCK_S the encoders' change of velocity and the IMU's
#: (its acceleration integrated) over the block; their regression, forgetting over
#: SCALE_MEMORY_S, is the encoders' scale against the IMU's. It is judged once the IMU's
#: changes add up to SCALE_EXCITATION_M_S (root of the summed squares): a push from rest
#: to walking speed is several times that
SCALE_BLOCK_S = 0.2
#: the IMU integral's memory (samples): 32 ms at 1 kHz, 128 ms at the CAN's 250 Hz, beyond
#: the encoders' rate window's half (5 ms shipped)
RING = 32
#: the scale regression's intercept (the accelerometer's error left, m/s²): at most
#: 2·MAX_LUMPED_BIAS·sin(Δψ/2) once the robot has turned by Δψ from the heading the floor's
#: gravity was taken at, plus a floor; a block's own noise (lag, quantisation), m/s
MAX_LUMPED_BIAS_M_S2 = 0.1
INTERCEPT_FLOOR_M_S2 = 0.005
SCALE_BLOCK_NOISE_M_S = 0.005
SCALE_MEMORY_S = 3.0
SCALE_EXCITATION_M_S = 0.15
#: an F/T check beyond its band this recently (however briefly) votes against the IMU when
#: an encoder check trips (s)
VOTE_MEMORY_S = 0.5


class _Beyond:
    """How long a residual has stayed beyond its band (``inf`` start: within)."""

    __slots__ = ("since", "value", "band")

    def __init__(self) -> None:
        self.since = math.inf
        self.value = 0.0
        self.band = 0.0

    def reset(self) -> None:
        self.since = math.inf
        self.value = 0.0

    def update(self, value: float, band: float, t: float) -> float:
        """How long ``value`` has been beyond ``band`` (0 if within; a NaN is beyond)."""
        self.value = value
        self.band = band
        if value <= band:
            self.since = math.inf
            return 0.0
        if self.since == math.inf:
            self.since = t
        return t - self.since


class MotionCrossCheck:
    """The three pairwise checks and their vote (module docstring)."""

    __slots__ = ("enabled", "rate_band", "velocity_band", "ratio", "force_band", "hold_s",
                 "m_min", "m_max", "drag", "r", "imu_x", "imu_y", "curves",
                 "gyro_bias", "accel_bias", "gravity", "velocity", "rate_residual",
                 "velocity_residual", "force_residual_n", "_push", "_accel", "_cap_nm",
                 "_last_t", "_started", "_rate", "_vel", "_force", "_force_out_at",
                 "scale_band", "scale", "_block_t", "_block_enc", "_block_from", "_sxy",
                 "_sxx", "_scale", "_ring_t", "_ring_u", "_head", "_cum", "braking_gate_nm", "_sxz",
                 "_szz", "_szy", "_anchor_heading", "_anchored")

    def __init__(self, params: RobotParameters, config: ControllerConfig,
                 curves: Sequence[BrakeCurve]) -> None:
        self.enabled = config.motion_check and params.imu
        self.rate_band = config.motion_rate_band_rad_s
        self.velocity_band = config.motion_velocity_band_m_s
        self.ratio = config.motion_band_ratio
        self.force_band = config.motion_force_band_n
        self.hold_s = config.motion_hold_s
        self.m_min = params.mass_kg
        self.m_max = params.mass_kg + config.max_load_kg
        self.drag = DRAG_MARGIN * params.damping_n_s_per_m
        self.r = params.wheel_radius_m
        self.imu_x, self.imu_y = params.imu_position_m
        self.curves = list(curves)
        # braking beyond a quarter of the brakes' top torque, the encoders' speed is not
        # judged (a tyre's creep under a brake's force, or its skid)
        self.braking_gate_nm = BRAKING_GATE * sum(c.max_torque_nm for c in self.curves)
        self.gyro_bias = 0.0
        self.accel_bias = [0.0, 0.0]           # body frame
        self.gravity = [0.0, 0.0]              # world frame, as the accelerometer sees it
        self.velocity = [0.0, 0.0]             # the observer's, world frame
        self.rate_residual = 0.0
        self.velocity_residual = 0.0
        self.force_residual_n = 0.0
        self._push = 0.0
        self._accel = 0.0
        self._cap_nm = [0.0] * len(self.curves)
        self._last_t = -math.inf
        self._started = False
        self._rate = _Beyond()
        self._vel = _Beyond()
        self._force = _Beyond()
        self._force_out_at = -math.inf
        self.scale_band = config.motion_scale_band
        self.scale = 1.0                       # the encoders' scale against the IMU's
        self._block_t = 0.0
        self._block_enc = 0.0                  # the encoders' speed as the block began …
        self._block_from = 0.0                 # … and the IMU's integral at the same time
        # the IMU's acceleration along body x integrated (m/s) at its last RING samples:
        # the encoders' twist is a window's mean, as old as the window's middle, and their
        # change is compared with the IMU's over the same times
        self._ring_t = [-math.inf] * RING
        self._ring_u = [0.0] * RING
        self._head = 0
        self._cum = 0.0
        self._sxy = self._sxx = self._sxz = self._szz = self._szy = 0.0
        self._anchor_heading = 0.0
        self._anchored = 0
        self._scale = _Beyond()

    def reset(self) -> None:
        """Forget the motion (at activation, after a reset); the biases found are kept (the
        part's, not the run's), the floor's gravity is found anew at the next sample."""
        self._started = False
        self._last_t = -math.inf
        self.rate_residual = self.velocity_residual = self.force_residual_n = 0.0
        self._rate.reset()
        self._vel.reset()
        self._force.reset()
        self._force_out_at = -math.inf
        self.scale = 1.0
        self._sxy = self._sxx = self._sxz = self._szz = self._szy = 0.0
        self._scale.reset()

    def update(self, imu: ImuSample | None, pose: Sequence[float], twist: Sequence[float],
               twist_time_s: float, push_n: float, currents_a: Sequence[float],
               t: float) -> None:
        """One cycle: the checks advance on a new IMU sample (``twist_time_s``: the instant
        the encoders' twist is the velocity of); raises ``Inconsistent``."""
        if not self.enabled or imu is None or not imu.new:
            return
        dt = imu.timestamp_s - self._last_t
        self._last_t = imu.timestamp_s
        heading = pose[2]
        ca, sa = math.cos(heading), math.sin(heading)
        vx_b, vy_b, wz = twist[0], twist[1], twist[2]
        # the encoders' velocity of the IMU's point: body, then world
        px, py = vx_b - wz * self.imu_y, vy_b + wz * self.imu_x
        ex, ey = ca * px - sa * py, sa * px + ca * py
        gyro = imu.gyro_z_rad_s
        fx_b = imu.accel_m_s2[0] - self.accel_bias[0]
        fy_b = imu.accel_m_s2[1] - self.accel_bias[1]
        v = self.velocity
        g = self.gravity
        if not self._started:
            # the robot starts at rest (held through the self-test): what the accelerometer
            # reads now is the floor's gravity (and the part's bias, told apart later)
            self._started = True
            g[0] = -(ca * fx_b - sa * fy_b)
            g[1] = -(sa * fx_b + ca * fy_b)
            self._anchor_heading = heading
            self._anchored = 1
            v[0], v[1] = ex, ey
            for k in range(RING):
                self._ring_t[k] = -math.inf
            self._cum = 0.0
            self._push_ring(imu.timestamp_s)
            self._start_block(twist_time_s, px)
            self.rate_residual = 0.0
            self._push = push_n
            self._accel = 0.0
            return
        if not 0.0 < dt < 0.1:
            return                        # (a stale sample raised in the HAL already)
        if self._anchored < ANCHOR_SAMPLES and ex * ex + ey * ey < ANCHOR_SPEED_M_S ** 2:
            # still at rest: the floor's gravity is the mean of the readings so far (one
            # sample's noise, 0.03 m/s², would be a tenth of a gentle push's acceleration)
            n = self._anchored + 1
            self._anchored = n
            g[0] += (-(ca * fx_b - sa * fy_b) - g[0]) / n
            g[1] += (-(sa * fx_b + ca * fy_b) - g[1]) / n
        else:
            self._anchored = ANCHOR_SAMPLES
        # the brakes' torque the recent currents can give (the powder's lag after them)
        decay = math.exp(-dt / BRAKE_DECAY_S) if dt < BRAKE_DECAY_S * 20.0 else 0.0
        cap_nm = 0.0
        commanded_nm = 0.0
        caps = self._cap_nm
        curves = self.curves
        for i in range(len(caps)):
            torque = curves[i].torque_from_current(currents_a[i])
            commanded_nm += torque
            # a powder brake's torque follows its current through a lag of at most
            # BRAKE_DECAY_S: it is at most the command's torque, or that lag's response to
            # it, whichever is higher (a falling current leaves the torque above it)
            now = BRAKE_MARGIN * torque
            held = now + (caps[i] - now) * decay
            caps[i] = now if now > held else held
            cap_nm += caps[i]
        # braking hard, a tyre creeps or slides and the wheel's count is not the floor's
        # (physics, not a fault): the encoders' speed is not judged then, and the observer
        # starts again from them once the braking is over
        braking = commanded_nm > self.braking_gate_nm
        # ---- gyro ↔ encoders
        a = dt / RATE_TAU_S
        a = 1.0 if a > 1.0 else a
        rr = self.rate_residual + a * (gyro - self.gyro_bias - wz - self.rate_residual)
        self.rate_residual = rr
        rate_band = self.rate_band + self.ratio * abs(wz)
        rate_out = self._rate.update(abs(rr), rate_band, t)
        follow = dt / BIAS_TAU_S
        if abs(rr) < 0.5 * rate_band:
            b = self.gyro_bias + follow * rr
            self.gyro_bias = max(-MAX_GYRO_BIAS_RAD_S, min(MAX_GYRO_BIAS_RAD_S, b))
        # ---- accelerometer ↔ encoders: the observer of the IMU point's world velocity
        ax = ca * fx_b - sa * fy_b + g[0]
        ay = sa * fx_b + ca * fy_b + g[1]
        leak = dt / OBSERVER_TAU_S
        if braking:
            v[0], v[1] = ex, ey
        else:
            v[0] += ax * dt - leak * (v[0] - ex)
            v[1] += ay * dt - leak * (v[1] - ey)
        rx, ry = v[0] - ex, v[1] - ey
        rv = math.sqrt(rx * rx + ry * ry)
        self.velocity_residual = rv
        speed = math.sqrt(ex * ex + ey * ey)
        vel_band = self.velocity_band + self.ratio * speed
        vel_out = self._vel.update(rv, vel_band, t)
        if rv < vel_band and not braking:
            # r = ∫(a_imu − a_enc): ĝ too large makes r grow along it, and so does a bias
            # estimate too small (a = R(f − b̂) + ĝ)
            k = follow / OBSERVER_TAU_S
            gx = g[0] - k * rx
            gy = g[1] - k * ry
            norm = math.sqrt(gx * gx + gy * gy)
            if norm > MAX_FLOOR_GRAVITY_M_S2:
                gx *= MAX_FLOOR_GRAVITY_M_S2 / norm
                gy *= MAX_FLOOR_GRAVITY_M_S2 / norm
            g[0], g[1] = gx, gy
            bias = self.accel_bias
            bx = bias[0] + k * (ca * rx + sa * ry)
            by = bias[1] + k * (-sa * rx + ca * ry)
            bias[0] = max(-MAX_ACCEL_BIAS_M_S2, min(MAX_ACCEL_BIAS_M_S2, bx))
            bias[1] = max(-MAX_ACCEL_BIAS_M_S2, min(MAX_ACCEL_BIAS_M_S2, by))
        # ---- the encoders' scale: their changes of speed along body x against the IMU's.
        # Along the body axis the IMU's acceleration is v̇_x = a_x + ω·v_y (a body frame
        # turns under the velocity): a steady turn changes neither, so only pushes and
        # braking, where a scale shows, add to the regression
        vy_o = -sa * v[0] + ca * v[1]
        self._cum += (ca * ax + sa * ay + gyro * vy_o) * dt
        self._push_ring(imu.timestamp_s)
        u_enc = px
        scale_out = 0.0
        if braking:
            self._start_block(twist_time_s, u_enc)     # (a braking block is no evidence)
        elif twist_time_s - self._block_t >= SCALE_BLOCK_S:
            # du_enc = k·du_imu + c·T: k the scale, c what is left of the accelerometer's
            # error (its bias, seen more as the robot turns from where the floor's gravity
            # was taken), least squares over the blocks, forgetting over SCALE_MEMORY_S
            span = twist_time_s - self._block_t
            y = u_enc - self._block_enc
            x = self._integral_at(twist_time_s) - self._block_from
            keep = math.exp(-span / SCALE_MEMORY_S)
            self._sxx = keep * self._sxx + x * x
            self._sxz = keep * self._sxz + x * span
            self._szz = keep * self._szz + span * span
            self._sxy = keep * self._sxy + x * y
            self._szy = keep * self._szy + span * y
            self._start_block(twist_time_s, u_enc)
        # the changes of speed the intercept leaves to tell the scale (the push's, not the
        # steady error's)
        # The intercept is held to what the accelerometer's error can be: its bias was
        # taken with the floor's gravity at the anchor's heading, so it shows only as the
        # robot turns from there, by up to 2·|b|·sin(Δψ/2) (a ridge on c: straight ahead
        # the plain regression, all of a push's changes telling the scale)
        turned = heading - self._anchor_heading
        drift = 2.0 * MAX_LUMPED_BIAS_M_S2 * abs(math.sin(0.5 * turned)) + INTERCEPT_FLOOR_M_S2
        szz = self._szz + (SCALE_BLOCK_NOISE_M_S / drift) ** 2
        info = self._sxx - self._sxz * self._sxz / szz
        if info >= SCALE_EXCITATION_M_S * SCALE_EXCITATION_M_S:
            det = self._sxx * szz - self._sxz * self._sxz
            self.scale = (self._sxy * szz - self._sxz * self._szy) / det
            scale_out = self._scale.update(abs(self.scale - 1.0), self.scale_band, t)
        else:
            self._scale.update(0.0, self.scale_band, t)
        vel_out = vel_out if vel_out > scale_out else scale_out
        # ---- accelerometer ↔ F/T, along body x
        a = dt / FORCE_TAU_S
        a = 1.0 if a > 1.0 else a
        self._push += a * (push_n - self._push)
        self._accel += a * (fx_b - self._accel)
        force_out = 0.0
        u = ca * v[0] + sa * v[1]                     # the IMU's own speed along body x
        if (u > FORCE_MIN_SPEED_M_S or u < -FORCE_MIN_SPEED_M_S) \
                and -FORCE_MAX_TURN_RAD_S < wz < FORCE_MAX_TURN_RAD_S:
            sgn = 1.0 if u > 0.0 else -1.0
            push = self._push * sgn
            accel = self._accel * sgn
            # above: m·f ≤ F_h for some m in the mass range (the lightest if f > 0)
            over = (self.m_min if accel > 0.0 else self.m_max) * accel - push
            # below: m·f ≥ F_h − F_cap − D·|u| for some m (the heaviest if f > 0)
            under = push - self.brake_force_cap(cap_nm) - self.drag * abs(u) \
                - (self.m_max if accel > 0.0 else self.m_min) * accel
            excess = over if over > under else under
            self.force_residual_n = excess
            force_out = self._force.update(excess, self.force_band
                                           + self.ratio * abs(self._push), t)
        else:
            self.force_residual_n = 0.0
            self._force.update(0.0, self.force_band, t)
        if force_out > 0.0:
            self._force_out_at = t            # (the vote takes the F/T's side at once)
        self._vote(rate_out, vel_out, force_out, t)

    def _push_ring(self, t: float) -> None:
        h = self._head
        self._ring_t[h] = t
        self._ring_u[h] = self._cum
        self._head = h + 1 if h + 1 < RING else 0

    def _integral_at(self, t: float) -> float:
        """The IMU's integral at ``t``, interpolated in the ring (its ends beyond it)."""
        rt, ru = self._ring_t, self._ring_u
        newer = self._head - 1 if self._head else RING - 1
        value = ru[newer]
        for _ in range(RING - 1):
            older = newer - 1 if newer else RING - 1
            t_new, t_old = rt[newer], rt[older]
            if t_old == -math.inf or t >= t_new:
                break
            if t >= t_old:
                return ru[older] + (t - t_old) / (t_new - t_old) * (ru[newer] - ru[older])
            value = ru[older]
            newer = older
        return value

    def _start_block(self, t: float, u_enc: float) -> None:
        self._block_t = t
        self._block_enc = u_enc
        self._block_from = self._integral_at(t)

    def brake_force_cap(self, cap_nm: float) -> float:
        """The most force along x the brakes' torques can give (N)."""
        return cap_nm / self.r

    def _vote(self, rate_out: float, vel_out: float, force_out: float, t: float) -> None:
        """A check out for ``hold_s`` raises, naming the sensor the others outvote: the
        other checks are read as they are now (beyond their band however briefly, or the
        F/T check within ``VOTE_MEMORY_S``), so the one that trips first does not decide."""
        hold = self.hold_s
        if not (rate_out > hold or vel_out > hold or force_out > hold):
            return
        encoders_imu = self._rate.since <= t or self._vel.since <= t or self._scale.since <= t
        ft_imu = t - self._force_out_at <= VOTE_MEMORY_S
        if rate_out > hold:
            what = f"yaw rate off by {self._rate.value:.3f} rad/s (band {self._rate.band:.3f})"
        elif self._scale.since <= t - hold:
            what = (f"their changes of speed {self.scale:.2f} times the IMU's (band "
                    f"±{self.scale_band:.2f})")
        else:
            what = f"velocity off by {self._vel.value:.3f} m/s (band {self._vel.band:.3f})"
        force = (f"{self._force.value:.0f} N beyond the band {self._force.band:.0f} N")
        if encoders_imu and ft_imu:
            raise Inconsistent("imu", f"the IMU disagrees with the encoders ({what}) and with "
                                      f"the F/T push ({force}), which agree: a faulty IMU")
        if encoders_imu and rate_out > hold and not (vel_out > 0.0):
            raise Inconsistent("imu", f"the gyro disagrees with the encoders ({what}) while "
                                      "the accelerometer agrees with their speed: a faulty "
                                      "gyro (or a pivot reading off that the kinematic "
                                      "check has not seen)")
        if encoders_imu:
            raise Inconsistent("encoders", f"the encoders disagree with the IMU ({what}), "
                                           "which agrees with the F/T push: counts frozen or "
                                           "scaled (a wrong radius or counts per revolution), "
                                           "a wheel sliding, or a faulty IMU the F/T check "
                                           "cannot see")
        raise Inconsistent("ft_sensor", f"the F/T push cannot explain the acceleration the "
                                        f"IMU and the encoders agree on: {force} for "
                                        f"{force_out * 1e3:.0f} ms (a stuck, scaled or "
                                        "drifting F/T sensor)")
