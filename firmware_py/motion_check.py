"""The motion cross-checks (issue #23): encoders, IMU and F/T sensor, each against the others.

A sensor that keeps sending fresh, well-formed, in-range data that is wrong passes every
check of its own. What catches it is diversity: three sensors that measure the same motion
by different physics. The checks start from rest: the floor's gravity ``ĝ₀`` (a plane's is
constant in the world frame; the accelerometer's bias is in it, as it was at the anchor's
heading ``ψ₀``) and the gyro's bias are the means of the IMU's samples while the firmware
held the robot in the self-test (:meth:`MotionCrossCheck.held`). Per new IMU sample:

* **gyro ↔ encoders** (yaw rate): ``r_ω = LP(ω_gyro − b̂_g − ω_enc)``, low-passed over
  ``RATE_TAU_S``.
* **accelerometer ↔ encoders** (velocity): a complementary observer of the IMU point's
  world velocity, ``v̇_o = a − (v_o − v_enc)/OBSERVER_TAU_S`` with ``a = R(ψ)(f − b̂) + ĝ₀ +
  R(ψ₀)·b̂ = a_true + (R − R₀)(b − b̂)``; its residual ``r_v = v_o − v_enc`` is the leaky
  integral of the two accelerations' difference: frozen counts under a push of ``a`` show
  as ``a·τ`` (and as the speed lost when they freeze), a constant error ``e`` as ``e·τ``.
  The bias ``b̂`` is learnt only through ``(R − R₀)ᵀ·r_v``: at the anchor's heading nothing
  moves it (turned from it, it can soak up part of a push on frozen counts: what is left).
* **the encoders' scale**: their changes of speed along body x against the IMU's, a block
  regression with an intercept for the bias left, judged once the pushes add up.
* **accelerometer ↔ F/T** (force along the body x axis, nearly straight motion): the brakes
  only take energy out and drag opposes, so with the robot's true mass ``m`` in
  ``[m_robot, m_robot + max_load]``: ``F_h − F_cap − D·|u| ≤ m·f_x ≤ F_h`` along the
  motion, ``F_cap`` what the brakes' recent currents can give. Gravity does not enter: the
  accelerometer does not see it either.

A residual beyond its band for ``motion_hold_s`` raises :class:`~hal.errors.Inconsistent`
naming the sensor the other two outvote (docs/hal.md, "The IMU and the motion
cross-checks"): the encoders when the IMU agrees with the push, the IMU when it disagrees
with both, or only its gyro does, the F/T sensor when encoders and IMU agree. Whatever the
name, it is a FAULT: the brakes go to the hold. What the checks do not catch is in
docs/threat-model.md.

No arrays are allocated per cycle.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from control import BrakeCurve, RobotParameters
from hal.errors import Inconsistent
from hal.interfaces import ImuSample

from .config import BRAKE_GAIN_TOLERANCE, ControllerConfig

#: the floor's gravity (with the part's bias) and the gyro's bias are the means of the IMU's
#: samples while the firmware holds the robot (the self-test, boot or reset:
#: :meth:`MotionCrossCheck.held`); without them (a controller driven alone), the mean of the
#: first this many samples while the encoders say the robot is slower than ANCHOR_SPEED_M_S
ANCHOR_SAMPLES = 50
ANCHOR_SPEED_M_S = 0.01
#: the yaw-rate residual's low-pass (s): the gyro's white noise (5 mrad/s a sample) falls
#: to ~0.5 mrad/s, a turn's start still shows within a few tens of ms
RATE_TAU_S = 0.05
#: the velocity observer's leak towards the encoders (s): a constant accelerometer error
#: e gives a residual e·τ, frozen counts under a push of a give a·τ (and the speed lost as
#: they freeze). Gravity does not follow the residual (an estimate that does soaks up a
#: slow push on frozen counts, as review found: 0.08 m/s² for 2.25 m)
OBSERVER_TAU_S = 1.0
#: the accelerometer's bias is in the floor's gravity taken at the anchor's heading; as the
#: robot turns from there by Δψ it shows as up to 2·MAX_LUMPED_BIAS·|sin(Δψ/2)| (m/s²), which
#: the velocity band and the scale regression's intercept allow for (a trimmed MEMS part:
#: 5–10 mg; the simulated part's is 0.064 m/s²)
MAX_LUMPED_BIAS_M_S2 = 0.1
#: how fast the accelerometer's bias is learnt as the robot turns (s), and at most (m/s²)
BIAS_TAU_S = 2.0
MAX_ACCEL_BIAS_M_S2 = 0.5
#: the F/T check's low-pass of both sides (s): the push and the acceleration compared over
#: the same time (a hand's force reaches the body through the arms' and tyres' give)
FORCE_TAU_S = 0.05
#: the F/T check holds only along nearly straight motion faster than this (m/s) …
FORCE_MIN_SPEED_M_S = 0.1
#: … turning slower than this (rad/s): the casters trail, so each brake's force opposes the
#: motion along x, and the IMU's lever-arm accelerations stay small
FORCE_MAX_TURN_RAD_S = 0.3
#: the brakes' torque follows their current through the powder's lag: the capacity the check
#: allows is the lag's response at the slowest lag a powder brake of this size has (s), times
#: the most a brake may be off its calibration (the calibration's own tolerance; a sweep's
#: brakes are up to 12 % off, their lag up to 0.23 s)
BRAKE_DECAY_S = 0.3
BRAKE_MARGIN = 1.0 + BRAKE_GAIN_TOLERANCE
#: the brakes' share of their top torque, as commanded, beyond which the encoders' speed is
#: not judged (a tyre creeps under a brake's force, or slides); the observer goes on, and
#: is judged again once the braking is over
BRAKING_GATE = 0.5
#: the rolling drag the check allows: this many times the robot file's D
DRAG_MARGIN = 3.0
#: the scale check: every SCALE_BLOCK_S the encoders' change of speed along body x and the
#: IMU's (its acceleration integrated) over the block; their regression, forgetting over
#: SCALE_MEMORY_S, is the encoders' scale against the IMU's, judged once the IMU's changes
#: the intercept leaves add up to SCALE_EXCITATION_M_S (root of the summed squares)
SCALE_BLOCK_S = 0.2
SCALE_MEMORY_S = 3.0
SCALE_EXCITATION_M_S = 0.15
#: the IMU integral's memory (samples): 32 ms at 1 kHz, 128 ms at the CAN's 250 Hz, beyond
#: the encoders' rate window's half (5 ms shipped)
RING = 32
#: the scale regression's intercept floor (m/s²) and a block's own noise (lag,
#: quantisation, m/s): the intercept's ridge
INTERCEPT_FLOOR_M_S2 = 0.005
SCALE_BLOCK_NOISE_M_S = 0.005
#: an F/T check beyond its band this recently (however briefly) votes against the IMU when
#: an encoder check trips (s) …
VOTE_MEMORY_S = 0.5
#: … and the F/T check alone out, with the velocity residual past half its band, waits
#: this much more than the hold (s) before naming the F/T sensor: a faulty accelerometer
#: makes the F/T check trip first, the velocity check needs its residual to grow past its
#: band (0.2 s at 0.5 m/s² off)
FT_VERDICT_DELAY_S = 0.3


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
                 "m_min", "m_max", "drag", "r", "imu_x", "imu_y", "curves", "braking_gate_nm",
                 "gyro_bias", "gravity", "velocity", "rate_residual", "velocity_residual",
                 "force_residual_n", "scale_band", "scale", "_push", "_accel", "_cap_nm",
                 "_last_t", "_started", "_rate", "_vel", "_force", "_scale", "_force_out_at",
                 "_force_judged_at", "_block_t", "_block_enc", "_block_from", "_sxy", "_sxx",
                 "_sxz", "_szz", "_szy", "_ring_t", "_ring_u", "_head", "_cum",
                 "_anchor_heading", "_anchor_cos", "_anchor_sin", "_anchored", "_held_n",
                 "_held_g", "_held_gyro", "_held_heading", "accel_bias", "_lumped")

    def __init__(self, params: RobotParameters, config: ControllerConfig,
                 curves: Sequence[BrakeCurve]) -> None:
        self.enabled = config.motion_check and params.imu
        self.rate_band = config.motion_rate_band_rad_s
        self.velocity_band = config.motion_velocity_band_m_s
        self.ratio = config.motion_band_ratio
        self.force_band = config.motion_force_band_n
        self.scale_band = config.motion_scale_band
        self.hold_s = config.motion_hold_s
        self.m_min = params.mass_kg
        self.m_max = params.mass_kg + config.max_load_kg
        self.drag = DRAG_MARGIN * params.damping_n_s_per_m
        self.r = params.wheel_radius_m
        self.imu_x, self.imu_y = params.imu_position_m
        self.curves = list(curves)
        self.braking_gate_nm = BRAKING_GATE * sum(c.max_torque_nm for c in self.curves)
        self.gyro_bias = 0.0
        self.gravity = [0.0, 0.0]         # world frame, as the accelerometer sees it (+ bias)
        # the accelerometer's bias (body frame), found as the robot turns from the anchor,
        # and the anchor's lumped gravity (the floor's, less the bias at the anchor heading)
        self.accel_bias = [0.0, 0.0]
        self._lumped = [0.0, 0.0]
        self.velocity = [0.0, 0.0]        # the observer's, world frame
        self.rate_residual = 0.0
        self.velocity_residual = 0.0
        self.force_residual_n = 0.0
        self.scale = 1.0                  # the encoders' scale against the IMU's
        self._push = 0.0
        self._accel = 0.0
        self._cap_nm = [0.0] * len(self.curves)
        self._rate = _Beyond()
        self._vel = _Beyond()
        self._force = _Beyond()
        self._scale = _Beyond()
        # the IMU's acceleration along body x integrated (m/s) at its last RING samples:
        # the encoders' twist is a window's mean, as old as the window's middle, and their
        # change is compared with the IMU's over the same times
        self._ring_t = [-math.inf] * RING
        self._ring_u = [0.0] * RING
        # what the held robot's IMU read (the self-test): sums of the floor's gravity in the
        # world frame and of the yaw rate, and the heading
        self._held_n = 0
        self._held_g = [0.0, 0.0]
        self._held_gyro = 0.0
        self._held_heading = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the motion (at activation, after a reset): the next sample starts again
        from rest, from what the held robot's IMU read (:meth:`held`) if it was read."""
        self._started = False
        self._last_t = -math.inf
        self.rate_residual = self.velocity_residual = self.force_residual_n = 0.0
        self.scale = 1.0
        self._push = self._accel = 0.0
        for i in range(len(self._cap_nm)):
            self._cap_nm[i] = 0.0
        self._rate.reset()
        self._vel.reset()
        self._force.reset()
        self._scale.reset()
        self._force_out_at = self._force_judged_at = -math.inf
        self._block_t = 0.0
        self._block_enc = self._block_from = 0.0
        self._sxy = self._sxx = self._sxz = self._szz = self._szy = 0.0
        self._head = 0
        self._cum = 0.0
        self._set_anchor_heading(0.0)
        self._anchored = 0

    def forget_held(self) -> None:
        """A self-test begins: what an earlier one read (one that failed, never reaching
        RUNNING) is not this one's."""
        self._held_n = 0
        self._held_g[0] = self._held_g[1] = self._held_gyro = 0.0

    def held_mean(self) -> tuple[float, float] | None:
        """The held samples' mean yaw rate and specific force magnitude, or None."""
        n = self._held_n
        if not n:
            return None
        return self._held_gyro / n, math.hypot(self._held_g[0] / n, self._held_g[1] / n)

    def held(self, imu: ImuSample | None, heading: float) -> None:
        """A sample while the firmware holds the robot still (the self-test's cycles): the
        floor's gravity and the gyro's bias are taken from these, not from the first cycles
        of RUNNING, when a person may already lean on the handle."""
        if imu is None or not imu.new or not self.enabled:
            return
        ca, sa = math.cos(heading), math.sin(heading)
        fx, fy = imu.accel_m_s2[0], imu.accel_m_s2[1]
        g = self._held_g
        g[0] -= ca * fx - sa * fy
        g[1] -= sa * fx + ca * fy
        self._held_gyro += imu.gyro_z_rad_s
        self._held_heading = heading
        self._held_n += 1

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
        fx_b, fy_b = imu.accel_m_s2[0], imu.accel_m_s2[1]
        v = self.velocity
        g = self.gravity
        if not self._started:
            self._start(imu.timestamp_s, heading, ca, sa, fx_b, fy_b, gyro, ex, ey, px,
                        twist_time_s, push_n)
            return
        if not 0.0 < dt < 0.1:
            return                        # (a stale sample raised in the HAL already)
        if self._anchored < ANCHOR_SAMPLES and ex * ex + ey * ey < ANCHOR_SPEED_M_S ** 2:
            # (no held samples) still at rest: the floor's gravity is the mean so far
            n = self._anchored + 1
            self._anchored = n
            lump = self._lumped
            lump[0] += (-(ca * fx_b - sa * fy_b) - lump[0]) / n
            lump[1] += (-(sa * fx_b + ca * fy_b) - lump[1]) / n
            self.gyro_bias += (gyro - self.gyro_bias) / n
        else:
            self._anchored = ANCHOR_SAMPLES
        # the brakes' torque the recent currents can give (the powder's lag after them)
        decay = math.exp(-dt / BRAKE_DECAY_S)
        cap_nm = 0.0
        commanded_nm = 0.0
        caps = self._cap_nm
        curves = self.curves
        for i in range(len(caps)):
            torque = curves[i].torque_from_current(currents_a[i])
            commanded_nm += torque
            # at most the command's torque, or the lag's response to it, whichever is
            # higher (a falling current leaves the torque above it)
            now = BRAKE_MARGIN * torque
            held = now + (caps[i] - now) * decay
            caps[i] = now if now > held else held
            cap_nm += caps[i]
        braking = commanded_nm > self.braking_gate_nm
        # the accelerometer's error the anchor leaves, as the robot has turned from it
        lumped = 2.0 * MAX_LUMPED_BIAS_M_S2 * abs(math.sin(0.5 * (heading
                                                                  - self._anchor_heading)))
        # ---- gyro ↔ encoders (the band grows with the smaller of the two rates: a scaled
        # sensor does not widen its own band)
        a = dt / RATE_TAU_S
        a = 1.0 if a > 1.0 else a
        rr = self.rate_residual + a * (gyro - self.gyro_bias - wz - self.rate_residual)
        self.rate_residual = rr
        w_min = abs(wz) if abs(wz) < abs(gyro) else abs(gyro)
        rate_out = self._rate.update(abs(rr), self.rate_band + self.ratio * w_min, t)
        # ---- accelerometer ↔ encoders: the observer of the IMU point's world velocity.
        # The floor's gravity is the anchor's lumped reading plus the bias found since, as
        # it was at the anchor's heading: a = R(f − b̂) + ĝ₀ + R₀·b̂
        c0, s0 = self._anchor_cos, self._anchor_sin
        bias = self.accel_bias
        bx, by = bias[0], bias[1]
        g[0] = self._lumped[0] + c0 * bx - s0 * by
        g[1] = self._lumped[1] + s0 * bx + c0 * by
        fx_b -= bx
        fy_b -= by
        ax = ca * fx_b - sa * fy_b + g[0]
        ay = sa * fx_b + ca * fy_b + g[1]
        # (braking, the residual is not judged, but the observer goes on as ever: it is
        # never set from the encoders, whose count is what is in question)
        leak = dt / OBSERVER_TAU_S
        v[0] += ax * dt - leak * (v[0] - ex)
        v[1] += ay * dt - leak * (v[1] - ey)
        rx, ry = v[0] - ex, v[1] - ey
        rv = math.sqrt(rx * rx + ry * ry)
        self.velocity_residual = rv
        if not braking and self._anchored >= ANCHOR_SAMPLES:
            # the bias is seen only through (R − R₀)·(b − b̂): straight ahead nothing is
            # learnt, so a push on frozen counts is not soaked up; turned, the residual r ≈
            # τ·(R − R₀)(b − b̂) moves b̂ along (R − R₀)ᵀ·r, at most MAX_ACCEL_BIAS
            gain = dt / (BIAS_TAU_S * OBSERVER_TAU_S)
            dc, ds = ca - c0, sa - s0
            nbx = bx + gain * (dc * rx + ds * ry)
            nby = by + gain * (-ds * rx + dc * ry)
            bias[0] = -MAX_ACCEL_BIAS_M_S2 if nbx < -MAX_ACCEL_BIAS_M_S2 else (
                MAX_ACCEL_BIAS_M_S2 if nbx > MAX_ACCEL_BIAS_M_S2 else nbx)
            bias[1] = -MAX_ACCEL_BIAS_M_S2 if nby < -MAX_ACCEL_BIAS_M_S2 else (
                MAX_ACCEL_BIAS_M_S2 if nby > MAX_ACCEL_BIAS_M_S2 else nby)
        speed_enc = math.sqrt(ex * ex + ey * ey)
        speed_imu = math.sqrt(v[0] * v[0] + v[1] * v[1])
        speed = speed_enc if speed_enc < speed_imu else speed_imu
        vel_band = self.velocity_band + self.ratio * speed + lumped * OBSERVER_TAU_S
        vel_out = self._vel.update(0.0 if braking else rv, vel_band, t)
        # ---- the encoders' scale: their changes of speed along body x against the IMU's.
        # Along the body axis the IMU's acceleration is v̇_x = a_x + ω·v_y (a body frame
        # turns under the velocity): a steady turn changes neither, so only pushes and
        # stops, where a scale shows, add to the regression
        vy_o = -sa * v[0] + ca * v[1]
        self._cum += (ca * ax + sa * ay + gyro * vy_o) * dt
        self._push_ring(imu.timestamp_s)
        # (turning faster than the F/T check's limit, the bias left rotates under the body
        # within a block: such blocks are no evidence either)
        turning = not -FORCE_MAX_TURN_RAD_S < gyro < FORCE_MAX_TURN_RAD_S
        scale_out = self._scale_update(px, twist_time_s, braking or turning, lumped, t)
        vel_out = vel_out if vel_out > scale_out else scale_out
        # ---- accelerometer ↔ F/T, along body x
        a = dt / FORCE_TAU_S
        a = 1.0 if a > 1.0 else a
        self._push += a * (push_n - self._push)
        self._accel += a * (fx_b - self._accel)
        force_out = 0.0
        u = ca * v[0] + sa * v[1]                     # the IMU's own speed along body x
        if (u > FORCE_MIN_SPEED_M_S or u < -FORCE_MIN_SPEED_M_S) \
                and -FORCE_MAX_TURN_RAD_S < gyro < FORCE_MAX_TURN_RAD_S:
            self._force_judged_at = t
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

    def _start(self, t_s: float, heading: float, ca: float, sa: float, fx_b: float,
               fy_b: float, gyro: float, ex: float, ey: float, px: float,
               twist_time_s: float, push_n: float) -> None:
        """The first sample after a reset: the robot starts from rest. The floor's gravity
        and the gyro's bias are the held robot's means (then forgotten: the next reset's
        self-test reads them again), or this sample's, followed over the first cycles."""
        self._started = True
        g = self.gravity
        n = self._held_n
        if n:
            g[0], g[1] = self._held_g[0] / n, self._held_g[1] / n
            self.gyro_bias = self._held_gyro / n
            self._set_anchor_heading(self._held_heading)
            self._anchored = ANCHOR_SAMPLES
            self._held_n = 0
            self._held_g[0] = self._held_g[1] = self._held_gyro = 0.0
        else:
            g[0] = -(ca * fx_b - sa * fy_b)
            g[1] = -(sa * fx_b + ca * fy_b)
            self.gyro_bias = gyro
            self._set_anchor_heading(heading)
            self._anchored = 1
        self._lumped[0], self._lumped[1] = g[0], g[1]
        self.accel_bias[0] = self.accel_bias[1] = 0.0
        self.velocity[0], self.velocity[1] = ex, ey
        for k in range(RING):
            self._ring_t[k] = -math.inf
        self._cum = 0.0
        self._push_ring(t_s)
        self._start_block(twist_time_s, px)
        self._push = push_n
        self._accel = 0.0

    def _set_anchor_heading(self, heading: float) -> None:
        # (its rotation once here, not each sample)
        self._anchor_heading = heading
        self._anchor_cos, self._anchor_sin = math.cos(heading), math.sin(heading)

    def _scale_update(self, u_enc: float, twist_time_s: float, no_evidence: bool,
                      lumped: float, t: float) -> float:
        """The scale regression's block and verdict; how long it has been beyond its band.
        A block with a sample of ``no_evidence`` (braking hard, turning fast) is dropped."""
        if no_evidence:
            # (the memory still forgets as time goes)
            keep = math.exp(-(twist_time_s - self._block_t) / SCALE_MEMORY_S)
            self._sxx *= keep
            self._sxz *= keep
            self._szz *= keep
            self._sxy *= keep
            self._szy *= keep
            self._start_block(twist_time_s, u_enc)
        elif twist_time_s - self._block_t >= SCALE_BLOCK_S:
            # du_enc = k·du_imu + c·T: k the scale, c what is left of the accelerometer's
            # error, least squares over the blocks, forgetting over SCALE_MEMORY_S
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
        # the intercept is held to what the accelerometer's error can be (a ridge on c):
        # straight ahead the plain regression, all of a push's changes telling the scale
        szz = self._szz + (SCALE_BLOCK_NOISE_M_S / (lumped + INTERCEPT_FLOOR_M_S2)) ** 2
        info = self._sxx - self._sxz * self._sxz / szz
        if info < SCALE_EXCITATION_M_S * SCALE_EXCITATION_M_S:
            self._scale.update(0.0, self.scale_band, t)
            return 0.0
        det = self._sxx * szz - self._sxz * self._sxz
        self.scale = (self._sxy * szz - self._sxz * self._szy) / det
        return self._scale.update(abs(self.scale - 1.0), self.scale_band, t)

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
        F/T check within ``VOTE_MEMORY_S``), and the F/T check alone waits
        ``FT_VERDICT_DELAY_S`` more for the velocity check to answer, so the one that trips
        first does not decide."""
        hold = self.hold_s
        encoder_trip = rate_out > hold or vel_out > hold
        if not encoder_trip:
            if not force_out > hold:
                return
            # the F/T check alone: if the velocity residual is on its way out (beyond half
            # its band) the accelerometer may be the one wrong, and the velocity check gets
            # FT_VERDICT_DELAY_S more to say so
            if self._vel.value > 0.5 * self._vel.band and force_out <= hold + FT_VERDICT_DELAY_S:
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
        force = f"{self._force.value:.0f} N beyond the band {self._force.band:.0f} N"
        if encoders_imu and ft_imu:
            raise Inconsistent("imu", f"the IMU disagrees with the encoders ({what}) and with "
                                      f"the F/T push ({force}), which agree: a faulty IMU")
        if rate_out > hold and not (vel_out > 0.0):
            # (no third sensor measures the yaw rate: the accelerometer's agreement with the
            # encoders' speed is what there is)
            raise Inconsistent("imu", f"the gyro disagrees with the encoders ({what}) while "
                                      "the accelerometer agrees with their speed: a faulty "
                                      "gyro, or a pivot reading off that the kinematic "
                                      "check has not seen")
        if encoder_trip:
            judged = t - self._force_judged_at <= VOTE_MEMORY_S
            raise Inconsistent("encoders", f"the encoders disagree with the IMU ({what})"
                               + (", which agrees with the F/T push" if judged else
                                  " (the F/T check could not judge: turning or slow)")
                               + ": counts frozen or scaled (a wrong radius or counts per "
                                 "revolution), a wheel sliding, or a faulty IMU")
        raise Inconsistent("ft_sensor", f"the F/T push cannot explain the acceleration the "
                                        f"IMU and the encoders agree on: {force} for "
                                        f"{force_out * 1e3:.0f} ms (a stuck, scaled or "
                                        "drifting F/T sensor, or an obstacle pushing)")
