"""The ``sim`` backend: a simulated robot, its sensors, brake amplifiers, a person and the
world, behind the same device roles as the hardware.

The simulator drives the clock (as in ArduPilot's SITL): :meth:`SimClock.sleep_until`
advances the physics to the deadline instead of sleeping, so scenarios run faster than real
time and tests never sleep. Sensors are sampled from the true state the way the devices do
it — quantised, wrapped encoder counts; an F/T sensor with its own rate, mounting rotation,
bias and noise — and every fault knob is deterministic for a given seed.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import random
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from control import RobotParameters
from control.config import ConfigError, Table

from ..errors import DeviceTimeout
from ..interfaces import (
    AmplifierLimits,
    AmplifierStatus,
    BrakeAmplifiers,
    Clock,
    EncoderBank,
    EncoderSample,
    ForceTorqueSensor,
    GripSample,
    GripSwitch,
    Imu,
    ImuSample,
    ResetButton,
    ResetSample,
    RobotIO,
    SimTruth,
    WrenchSample,
)
from .io_node import PIVOT_OFFSET_RAMP_S, pivot_offset_deg
from .noise import NormalStream
from .person import PersonModel
from .physics import GRAVITY_M_S2, BrakeTruth, Floor, RobotPhysics, nearest_clearance

TWO_PI = 2.0 * math.pi


#: the simulated IMU's full scale (rad/s, m/s²): ±2000 °/s and ±16 g, the HAL's defaults
IMU_RANGE = (34.9, 156.9)

#: the brake coils' current lag behind the amplifier's setpoint when [sim.brakes] does not
#: say (s): a forcing current amplifier's
DEFAULT_COIL_LAG_S = 0.005


@dataclass(frozen=True)
class SimFaults:
    """Fault knobs, each a list of ``[start_s, end_s]`` windows unless said otherwise."""

    ft_dropout: tuple[tuple[float, float], ...] = ()      # no new F/T samples
    ft_frozen: tuple[tuple[float, float], ...] = ()       # samples repeat their values
    ft_noise_burst: tuple[tuple[float, float], ...] = ()  # noise × ft_noise_burst_factor
    ft_noise_burst_factor: float = 30.0
    ft_nan: tuple[tuple[float, float], ...] = ()          # samples contain NaN
    encoder_glitches: tuple[tuple[float, int, int], ...] = ()   # (t_s, caster, wheel counts)
    encoder_dropout: tuple[tuple[float, float], ...] = ()  # encoder node silent
    amplifier_fault: tuple[tuple[float, float], ...] = ()  # fault bit set, output off
    amplifier_ignores: tuple[tuple[float, float], ...] = ()  # applies 0 A, reports that
    latency_s: float = 0.0                                  # sensors report this late
    stall: tuple[tuple[float, float], ...] = ()   # (t_s, duration_s): the loop wakes that late
    # (t_s, duration_s): the host frozen after its wake-up, before it reads (a VM steal)
    freeze: tuple[tuple[float, float], ...] = ()
    pivot_glitches: tuple[tuple[float, int, float], ...] = ()  # (t_s, caster, degrees)
    # (start_s, end_s, caster, degrees): the pivot reads off by an offset that ramps in
    pivot_offset: tuple[tuple[float, float, int, float], ...] = ()
    # the handle's grip switch (issue #23): reads gripped whatever the hand does, released
    # whatever it does, or both channels closed (the normally closed contact welded)
    # a wrong-but-fresh F/T sensor (issue #23): the bias drifting in a window
    # ([start_s, end_s, axis, rate]), or the values stuck where they were as a window
    # begins, the sensor's noise still on them (fresh, never bit-identical)
    ft_drift: tuple[tuple[float, float, int, float], ...] = ()
    ft_stuck: tuple[tuple[float, float], ...] = ()
    grip_stuck_closed: tuple[tuple[float, float], ...] = ()
    grip_stuck_open: tuple[tuple[float, float], ...] = ()
    grip_channels_disagree: tuple[tuple[float, float], ...] = ()
    # the F/T sensor's gain wrong by a factor in a window ([start_s, end_s, factor])
    ft_scale: tuple[tuple[float, float, float], ...] = ()
    # wrong-but-fresh encoder counts (issue #23): held where they were as the window began
    # while the node's ticks go on ([start_s, end_s, caster, "wheel"|"pivot"|"both"]), or
    # the wheel's counts scaled by a factor (a wrong radius or counts per revolution:
    # [start_s, end_s, caster, factor])
    encoder_frozen: tuple[tuple[float, float, int, str], ...] = ()
    encoder_scale: tuple[tuple[float, float, int, float], ...] = ()
    # the IMU: no new samples; samples repeating their values (fresh sequence); an offset on
    # the yaw rate ([start_s, end_s, rad_s]) or on one specific-force axis ([start_s, end_s,
    # axis 0 x | 1 y, m_s2])
    imu_dropout: tuple[tuple[float, float], ...] = ()
    imu_frozen: tuple[tuple[float, float], ...] = ()
    imu_gyro_offset: tuple[tuple[float, float, float], ...] = ()
    imu_accel_offset: tuple[tuple[float, float, int, float], ...] = ()


@dataclass(frozen=True)
class SimOptions:
    seed: int = 0
    realtime: bool = False
    # in real time, whose clock: the host's CLOCK_MONOTONIC, or a virtual wall clock that moves
    # only when slept on or frozen (the real-time path in tests, whatever the machine's load)
    wall_clock: str = "monotonic"
    physics_step_s: float = 0.0005
    start_pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_pivot_deg: tuple[float, ...] = ()
    brakes: tuple[BrakeTruth, ...] = ()      # one per caster
    wheel_counts_per_rev: int = 10000
    pivot_counts_per_rev: int = 10000
    counter_bits: int = 32
    pivot_zero_counts: tuple[int, ...] = ()
    wheel_direction: tuple[int, ...] = ()     # −1: an encoder wired backwards (A/B swapped)
    pivot_direction: tuple[int, ...] = ()
    encoder_max_age_s: float = 0.003
    ft_rate_hz: float = 1000.0
    ft_noise_force_n: float = 0.1
    ft_noise_torque_nm: float = 0.005
    ft_bias: tuple[float, ...] = (0.0,) * 6
    ft_mount_yaw_rad: float = 0.0
    ft_max_age_s: float = 0.005
    max_current_a: float = 0.5
    safe_current_a: float = 0.5
    handle_m: tuple[float, float] = (-0.3, 0.0)
    footprint_m: tuple[float, float, float, float] = (-0.35, 0.65, -0.3, 0.3)
    obstacles: tuple[tuple[float, float, float], ...] = ()
    person: PersonModel = field(default_factory=PersonModel)
    faults: SimFaults = field(default_factory=SimFaults)
    # the robot as it really is today (a carried load; the floor's drag) and the floor
    load_mass_kg: float = 0.0
    load_inertia_kgm2: float = 0.0
    damping_n_s_per_m: float | None = None        # None: the robot file's
    damping_n_m_s_per_rad: float | None = None
    floor: Floor = field(default_factory=Floor)
    encoder_noise_counts: float = 0.0            # σ of the edge jitter, before quantising
    ft_bias_drift_per_s: tuple[float, ...] = (0.0,) * 6
    # the I/O node's IMU ([sim.imu]): white noise per sample and a constant bias, a MEMS
    # part's after its factory trim (a BMI088-class gyro: 0.014 °/s/√Hz, ±1 °/s offset)
    imu_gyro_noise_rad_s: float = 0.005
    imu_accel_noise_m_s2: float = 0.03
    imu_gyro_bias_rad_s: float = 0.003
    imu_accel_bias_m_s2: tuple[float, float] = (0.05, -0.04)
    imu_max_age_s: float = 0.01

    def true_parameters(self, params: RobotParameters) -> RobotParameters:
        """The robot the physics moves: the robot file's, with the load and the floor's
        drag (the controller keeps believing the file)."""
        return dataclasses.replace(
            params, mass_kg=params.mass_kg + self.load_mass_kg,
            inertia_kgm2=params.inertia_kgm2 + self.load_inertia_kgm2,
            damping_n_s_per_m=(params.damping_n_s_per_m if self.damping_n_s_per_m is None
                               else self.damping_n_s_per_m),
            damping_n_m_s_per_rad=(params.damping_n_m_s_per_rad
                                   if self.damping_n_m_s_per_rad is None
                                   else self.damping_n_m_s_per_rad))


# ``[sim] wall_clock``: the real-time clock's source (:class:`SimClock`)
WALL_CLOCKS = ("monotonic", "virtual")


def _late_list(fl: Table, key: str) -> tuple[tuple[float, float], ...]:
    """``[sim.faults] stall`` / ``freeze``: a list of ``[t_s, duration_s]``, in time order."""
    raw = fl.value(key, [])
    if not isinstance(raw, list):
        raise fl.error(key, raw, "must be a list of [t_s, duration_s]")
    out = []
    for k, g in enumerate(raw):
        if (not isinstance(g, list) or len(g) != 2
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in g)
                or not all(math.isfinite(v) for v in g) or not 0.0 < g[1] <= 10.0):
            raise fl.error(f"{key}[{k}]", g, "must be [t_s, duration_s] with 0 < duration ≤ 10 s")
        out.append((float(g[0]), float(g[1])))
    return tuple(sorted(out))


def parse_options(params: RobotParameters, options: Mapping[str, Any]) -> SimOptions:
    """The ``sim`` backend's options (its validator in :mod:`hal.registry`), checked
    completely; errors are :class:`ConfigError` naming ``sim.<key>``.

    The world (``obstacles``, ``footprint_m``), the start pose, the handle, the F/T mounting
    and the pivot zeros are the simulator's truth; a scenario fills in what it does not set
    from what the controller believes (``firmware_py/config.py``)."""
    t = Table(options, "sim", source="sim")
    n = params.caster_count
    d = SimOptions()
    # the brakes' true properties: a number for both, or a list with one per brake
    b = t.table("brakes", {})
    tau_res = b.per_item("residual_torque_nm", n, params.brake_residual_torque_nm, low=0.0)
    tau_max = b.per_item("max_torque_nm", n, params.brake_max_torque_nm, positive=True)
    scale = b.per_item("gain_scale", n, 1.0, low=0.0)
    hysteresis = b.per_item("hysteresis_nm", n, 0.0, low=0.0)
    nominal_gain = (params.brake_max_torque_nm - params.brake_residual_torque_nm) / \
        params.brake_rated_current_a
    current_lag = b.number("current_lag_s", DEFAULT_COIL_LAG_S, low=0.0)
    torque_lag = b.per_item("torque_lag_s", n, 0.03, low=0.0)
    rest_band = b.number("rest_band_rad_s", 0.005, positive=True)
    brakes = tuple(BrakeTruth(
        residual_torque_nm=tau_res[i],
        gain_nm_per_a=nominal_gain * scale[i],      # gain_scale 0: a brake that does not respond
        max_torque_nm=tau_max[i],
        current_lag_s=current_lag,
        torque_lag_s=torque_lag[i],
        hysteresis_nm=hysteresis[i],
        rest_band_rad_s=rest_band,
    ) for i in range(n))
    b.done()
    e = t.table("encoders", {})
    wheel_cpr = e.integer("wheel_counts_per_rev", d.wheel_counts_per_rev, low=4)
    pivot_cpr = e.integer("pivot_counts_per_rev", d.pivot_counts_per_rev, low=4)
    bits = e.integer("counter_bits", d.counter_bits, low=8, high=64)
    zero = e.int_list("pivot_zero_counts", n, (0,) * n)
    # −1: an encoder wired backwards (A/B swapped)
    wheel_direction = e.int_list("wheel_direction", n, (1,) * n, choices=(1, -1))
    pivot_direction = e.int_list("pivot_direction", n, (1,) * n, choices=(1, -1))
    enc_age = e.number("max_age_s", d.encoder_max_age_s, positive=True, high=0.1)
    # σ of the encoders' edge jitter (counts), added to the angle before it is quantised
    enc_noise = e.number("noise_counts", 0.0, low=0.0, high=100.0)
    e.done()
    f = t.table("ft", {})
    # (a real F/T sensor streams at most a few kHz: Bota's sinc 32 is 1.6 kHz)
    ft_rate = f.number("rate_hz", d.ft_rate_hz, positive=True, high=5000.0)
    noise_f = f.number("noise_force_n", d.ft_noise_force_n, low=0.0)
    noise_t = f.number("noise_torque_nm", d.ft_noise_torque_nm, low=0.0)
    bias = f.vector("bias", 6, d.ft_bias)
    yaw = math.radians(f.number("mount_yaw_deg", 0.0, low=-360.0, high=360.0))
    ft_age = f.number("max_age_s", d.ft_max_age_s, positive=True, high=0.1)
    # the bias wanders (thermal drift): this much per second on each of the six axes
    drift = f.vector("bias_drift_per_s", 6, (0.0,) * 6)
    if not all(abs(v) <= 10.0 for v in drift):
        raise f.error("bias_drift_per_s", list(drift), "each axis within ±10 per second")
    f.done()
    im = t.table("imu", {})
    imu_gyro_noise = im.number("gyro_noise_rad_s", d.imu_gyro_noise_rad_s, low=0.0, high=1.0)
    imu_accel_noise = im.number("accel_noise_m_s2", d.imu_accel_noise_m_s2, low=0.0, high=10.0)
    imu_gyro_bias = im.number("gyro_bias_rad_s", d.imu_gyro_bias_rad_s, low=-1.0, high=1.0)
    imu_accel_bias = im.vector("accel_bias_m_s2", 2, d.imu_accel_bias_m_s2)
    if not all(abs(v) <= 5.0 for v in imu_accel_bias):
        raise im.error("accel_bias_m_s2", list(imu_accel_bias), "each axis within ±5 m/s²")
    imu_age = im.number("max_age_s", d.imu_max_age_s, positive=True, high=0.1)
    im.done()
    lt = t.table("load", {})
    load_mass = lt.number("mass_kg", 0.0, low=0.0, high=500.0)
    load_inertia = lt.number("inertia_kgm2", 0.0, low=0.0, high=100.0)
    lt.done()
    fl_ = t.table("floor", {})
    slope = fl_.number("slope_deg", 0.0, low=0.0, high=15.0)
    downhill = fl_.number("downhill_deg", 0.0, low=-360.0, high=360.0)
    # absent: tyres that never slip
    friction = (fl_.number("friction", positive=True, high=5.0) if fl_.has("friction")
                else math.inf)
    slip = fl_.number("slip_at_limit", 0.0, low=0.0, high=0.5)
    damping = fl_.number("damping_n_s_per_m", None, low=0.0, high=1000.0) if fl_.has(
        "damping_n_s_per_m") else None
    damping_rot = fl_.number("damping_n_m_s_per_rad", None, low=0.0, high=100.0) if fl_.has(
        "damping_n_m_s_per_rad") else None
    fl_.done()
    floor = Floor(slope_rad=math.radians(slope), downhill_rad=math.radians(downhill),
                  friction=friction, slip_at_limit=slip)
    a = t.table("amplifiers", {})
    max_current = a.number("max_current_a", params.brake_rated_current_a, positive=True)
    # the hold must hold the robot: at least half the amplifiers' top current
    safe_current = a.number("safe_current_a", max_current, low=0.5 * max_current,
                            high=max_current)
    a.done()
    fl = t.table("faults", {})
    glitches_raw = fl.value("encoder_glitches", [])
    glitches = []
    if not isinstance(glitches_raw, list):
        raise fl.error("encoder_glitches", glitches_raw, "must be a list of [t_s, caster, counts]")
    for k, g in enumerate(glitches_raw):
        if (not isinstance(g, list) or len(g) != 3 or not isinstance(g[0], (int, float))
                or isinstance(g[1], bool) or not isinstance(g[1], int) or not 0 <= g[1] < n
                or isinstance(g[2], bool) or not isinstance(g[2], int)):
            raise fl.error(f"encoder_glitches[{k}]", g,
                           f"must be [t_s, caster index 0…{n - 1}, integer counts]")
        glitches.append((float(g[0]), g[1], g[2]))
    stalls = _late_list(fl, "stall")
    freezes = _late_list(fl, "freeze")
    pivot_glitches = pivot_glitch_list(fl, n)
    pivot_offsets = pivot_offset_list(fl, n)
    faults = SimFaults(
        ft_dropout=fl.windows("ft_dropout"),
        ft_frozen=fl.windows("ft_frozen"),
        ft_noise_burst=fl.windows("ft_noise_burst"),
        ft_noise_burst_factor=fl.number("ft_noise_burst_factor", 30.0, low=1.0),
        ft_nan=fl.windows("ft_nan"),
        encoder_glitches=tuple(sorted(glitches)),
        encoder_dropout=fl.windows("encoder_dropout"),
        amplifier_fault=fl.windows("amplifier_fault"),
        amplifier_ignores=fl.windows("amplifier_ignores"),
        ft_drift=ft_drift_list(fl),
        ft_stuck=fl.windows("ft_stuck"),
        grip_stuck_closed=fl.windows("grip_stuck_closed"),
        grip_stuck_open=fl.windows("grip_stuck_open"),
        grip_channels_disagree=fl.windows("grip_channels_disagree"),
        ft_scale=tuple((a, b, v) for a, b, _, v in _knob_list(fl, "ft_scale", n, None,
                                                               (0.0, 10.0))),
        encoder_frozen=tuple((a, b, i, str(v)) for a, b, i, v in _knob_list(
            fl, "encoder_frozen", n, "caster", ("wheel", "pivot", "both"))),
        encoder_scale=_knob_list(fl, "encoder_scale", n, "caster", (0.0, 10.0)),
        imu_dropout=fl.windows("imu_dropout"),
        imu_frozen=fl.windows("imu_frozen"),
        imu_gyro_offset=tuple((a, b, v) for a, b, _, v in _knob_list(
            fl, "imu_gyro_offset", n, None, (-30.0, 30.0))),
        imu_accel_offset=_knob_list(fl, "imu_accel_offset", 2, "axis", (-100.0, 100.0)),
        latency_s=fl.number("latency_s", 0.0, low=0.0, high=1.0),
        stall=stalls,
        freeze=freezes,
        pivot_glitches=pivot_glitches,
        pivot_offset=pivot_offsets,
    )
    fl.done()
    start_pivot = t.vector("start_pivot_deg", n, (0.0,) * n)
    opts = SimOptions(
        seed=t.integer("seed", 0),
        realtime=t.boolean("realtime", False),
        wall_clock=t.string("wall_clock", "monotonic", choices=WALL_CLOCKS),
        physics_step_s=t.number("physics_step_s", d.physics_step_s, low=1e-5, high=0.01),
        start_pose=_pose(t.vector("start_pose", 3, d.start_pose)),
        start_pivot_deg=start_pivot,
        brakes=brakes,
        wheel_counts_per_rev=wheel_cpr,
        pivot_counts_per_rev=pivot_cpr,
        counter_bits=bits,
        pivot_zero_counts=zero,
        wheel_direction=wheel_direction,
        pivot_direction=pivot_direction,
        encoder_max_age_s=enc_age,
        ft_rate_hz=ft_rate,
        ft_noise_force_n=noise_f,
        ft_noise_torque_nm=noise_t,
        ft_bias=bias,
        ft_mount_yaw_rad=yaw,
        ft_max_age_s=ft_age,
        max_current_a=max_current,
        safe_current_a=safe_current,
        handle_m=_pair(t.vector("handle_m", 2, d.handle_m)),
        footprint_m=t.rectangle("footprint_m", d.footprint_m),
        obstacles=t.obstacles("obstacles"),
        person=PersonModel.from_table(t.table("person", {})),
        faults=faults,
        load_mass_kg=load_mass,
        load_inertia_kgm2=load_inertia,
        damping_n_s_per_m=damping,
        damping_n_m_s_per_rad=damping_rot,
        floor=floor,
        encoder_noise_counts=enc_noise,
        ft_bias_drift_per_s=drift,
        imu_gyro_noise_rad_s=imu_gyro_noise,
        imu_accel_noise_m_s2=imu_accel_noise,
        imu_gyro_bias_rad_s=imu_gyro_bias,
        imu_accel_bias_m_s2=_pair(imu_accel_bias),
        imu_max_age_s=imu_age,
    )
    t.done()
    return opts


def _is_number(v: object) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


def pivot_glitch_list(t: Table, n: int) -> tuple[tuple[float, int, float], ...]:
    """``pivot_glitches``: a list of ``[t_s, caster, degrees]``, sorted by time."""
    raw = t.value("pivot_glitches", [])
    if not isinstance(raw, list):
        raise t.error("pivot_glitches", raw, "must be a list of [t_s, caster, degrees]")
    out = []
    for k, g in enumerate(raw):
        if (not isinstance(g, list) or len(g) != 3 or not all(_is_number(v) for v in g)
                or not isinstance(g[1], int) or not 0 <= g[1] < n):
            raise t.error(f"pivot_glitches[{k}]", g,
                          f"must be [t_s, caster index 0…{n - 1}, degrees]")
        out.append((float(g[0]), g[1], float(g[2])))
    return tuple(sorted(out))


def pivot_offset_list(t: Table, n: int) -> tuple[tuple[float, float, int, float], ...]:
    """``pivot_offset``: a list of ``[start_s, end_s, caster, degrees]``."""
    raw = t.value("pivot_offset", [])
    if not isinstance(raw, list):
        raise t.error("pivot_offset", raw, "must be a list of [start_s, end_s, caster, degrees]")
    out = []
    for k, g in enumerate(raw):
        if (not isinstance(g, list) or len(g) != 4 or not all(_is_number(v) for v in g)
                or not isinstance(g[2], int) or not 0 <= g[2] < n or not g[0] < g[1]
                or not abs(g[3]) <= 180.0):
            raise t.error(f"pivot_offset[{k}]", g, f"must be [start_s < end_s, caster index "
                                                  f"0…{n - 1}, degrees within ±180]")
        out.append((float(g[0]), float(g[1]), g[2], float(g[3])))
    return tuple(out)


def ft_drift_list(t: Table) -> tuple[tuple[float, float, int, float], ...]:
    """``ft_drift``: a list of ``[start_s, end_s, axis, rate]``: inside the window the F/T
    bias of that axis (0–2 Fx Fy Fz in N, 3–5 Tx Ty Tz in N·m) drifts at ``rate`` per
    second; after it the bias stays where the drift left it."""
    raw = t.value("ft_drift", [])
    if not isinstance(raw, list):
        raise t.error("ft_drift", raw, "must be a list of [start_s, end_s, axis, rate]")
    out = []
    for k, g in enumerate(raw):
        if (not isinstance(g, list) or len(g) != 4 or not all(_is_number(v) for v in g)
                or not isinstance(g[2], int) or not 0 <= g[2] < 6 or not g[0] < g[1]
                or not abs(g[3]) <= 100.0):
            raise t.error(f"ft_drift[{k}]", g, "must be [start_s < end_s, axis 0…5, rate "
                                               "within ±100 per s]")
        out.append((float(g[0]), float(g[1]), g[2], float(g[3])))
    return tuple(out)


def _knob_list(t: Table, key: str, count: int, index: str | None,
               values: tuple[float, float] | tuple[str, ...]) -> tuple[tuple[Any, ...], ...]:
    """A knob of windows with a value: ``[start_s, end_s, value]``, or with ``index`` (a
    caster, an axis) ``[start_s, end_s, index, value]``; ``values`` is the value's range
    ``(low, high)`` or its choices (strings). Returns ``(start, end, index | 0, value)``."""
    shape = ("[start_s, end_s, " + (f"{index} 0…{count - 1}, " if index else "")
             + ("value]" if isinstance(values[0], float)
                else " | ".join(f'"{v}"' for v in values) + "]"))
    raw = t.value(key, [])
    if not isinstance(raw, list):
        raise t.error(key, raw, f"must be a list of {shape}")
    out = []
    width = 4 if index else 3
    for k, g in enumerate(raw):
        ok = isinstance(g, list) and len(g) == width and _is_number(g[0]) and _is_number(g[1]) \
            and g[0] < g[1]
        i = 0
        if ok and index:
            i = g[2]
            ok = not isinstance(i, bool) and isinstance(i, int) and 0 <= i < count
        v: Any = g[-1] if ok else None
        low, high = values[0], values[-1]
        if ok and isinstance(low, float) and isinstance(high, float):
            ok = _is_number(v) and low <= v <= high
            v = float(v) if ok else v
        elif ok:
            ok = v in values
        if not ok:
            raise t.error(f"{key}[{k}]", g, f"must be {shape} with start_s < end_s"
                          + (f" and the value within {values[0]:g}…{values[1]:g}"
                             if isinstance(values[0], float) else ""))
        out.append((float(g[0]), float(g[1]), i, v))
    return tuple(out)


def _pose(v: tuple[float, ...]) -> tuple[float, float, float]:
    return (v[0], v[1], v[2])


def _pair(v: tuple[float, ...]) -> tuple[float, float]:
    return (v[0], v[1])


def _inside(windows: Sequence[tuple[float, float]], t: float) -> bool:
    for start, end in windows:
        if start <= t < end:
            return True
    return False


class SimWorld(SimTruth):
    """The simulated world: robot physics, person, obstacles, and the devices' raw state.
    It is also the run's ground truth (:class:`~hal.interfaces.SimTruth`)."""

    # SimTruth.time_s as a plain attribute: the physics loop and the clock read and write it
    # every step, where a property call would cost more than the arithmetic around it
    time_s: float = 0.0

    def __init__(self, params: RobotParameters, opts: SimOptions) -> None:
        self.params = params
        self.opts = opts
        self.rng = random.Random(opts.seed)
        # the F/T noise and the encoders' jitter each have their own stream: turning one on
        # changes nothing else
        self.ft_noise = NormalStream(f"ft-{opts.seed}")
        self.encoder_noise = NormalStream(f"encoders-{opts.seed}")
        self.encoder_jitter = [0.0] * (2 * params.caster_count)
        pivots = tuple(math.radians(p) for p in opts.start_pivot_deg) or None
        self.physics = RobotPhysics(opts.true_parameters(params), opts.brakes, opts.start_pose,
                                    pivots, opts.floor)
        n = params.caster_count
        self.n = n
        self.dt = opts.physics_step_s
        self.step_index = 0
        self.time_s = 0.0
        self.amp_setpoint_a = [opts.safe_current_a] * n
        # the robot was held before the run: coils and torques settled at the hold (a
        # powder brake without current does not hold, and a robot on a slope would roll)
        self.physics.settle(self.amp_setpoint_a)
        self.amp_fault = False
        self.amp_ignoring = False            # (the I/O node's amplifier_ignores knob)
        self._person_wrench = (0.0, 0.0, 0.0)
        self._person_down_n = 0.0            # the hands' weight on the handle
        self.person = opts.person.actor(opts.seed)
        # the physics as the person's hands left the handle (a copy, taken once): where the
        # physical-limit oracle (hal/sim/oracle.py) starts its brake sequences from
        self._let_go_s = opts.person.let_go_s
        self.let_go_physics: RobotPhysics | None = None
        self._at_goal = False
        self._goal_reached = False          # latched: the person reached the goal once
        self._collided = False
        self._min_clearance_m = math.inf     # over the whole run
        self.min_clearance_now_m = math.inf
        self._distance_m = 0.0
        self._glitch_next = 0
        self.wheel_glitch_counts = [0] * n
        self.pivot_glitch_counts = [0] * n
        self._pivot_glitch_next = 0
        # sensor snapshots for latency: (time, wheel angles, pivot angles)
        self._history: list[tuple[float, list[float], list[float]]] = []
        self.encoder_sequence = 0
        self.encoder_time_s = 0.0
        self.encoder_wheel_rad = list(self.physics.wheel_angle_rad)
        self.encoder_pivot_rad = list(self.physics.pivot_angle_rad)
        self.encoders_silent = False
        # F/T sensor state
        self.ft_period_s = 1.0 / opts.ft_rate_hz
        self.ft_next_s = 0.0
        self.ft_values = [0.0] * 6
        self._ft_noiseless = [0.0] * 6             # the newest sample before its noise
        self._ft_stuck_values: list[float] | None = None
        self.ft_time_s = -math.inf
        self.ft_sequence = -1
        self._wrench_history: list[tuple[float, float, float, float]] = []
        # the encoder knobs' state: the wheel angle the scaled counts add (per caster), the
        # true angle they were last scaled from, and the counts held while frozen
        self._wheel_adjust_rad = [0.0] * n
        self._wheel_scaled_from = list(self.physics.wheel_angle_rad)
        self._held_counts: list[tuple[int, int] | None] = [None] * n
        # the I/O node's IMU, at the robot file's point (its own noise stream)
        self.imu_noise = NormalStream(f"imu-{opts.seed}")
        self.imu_sequence = -1
        self.imu_time_s = -math.inf
        self.imu_gyro_z_rad_s = 0.0
        self.imu_accel_m_s2 = [0.0, 0.0]
        self.imu_silent = False
        self._imu_point = (params.imu_position_m[0] - params.rigid_wheel_m[0],
                           params.imu_position_m[1] - params.rigid_wheel_m[1])
        # the last sample's time and the IMU point's world velocity then
        self._imu_last_t = -math.inf
        self._imu_last_vx = self._imu_last_vy = 0.0
        # the floor's gravity along the plane, world frame (m/s², downhill)
        g_floor = GRAVITY_M_S2 * math.sin(opts.floor.slope_rad)
        self._gravity_w = (g_floor * math.cos(opts.floor.downhill_rad),
                           g_floor * math.sin(opts.floor.downhill_rad))
        # the simulated wire devices and their host drivers, on can-sim (for tests)
        self.can: tuple[Any, Any] | None = None
        self.serial: tuple[Any, Any] | None = None
        self._sample_ft()
        self._sample_encoders()
        self._sample_imu()

    # ---------------------------------------------------------------- time
    def advance_to(self, t_s: float) -> None:
        """Run the physics until ``t_s`` (in fixed steps), sampling the sensors on the way.
        A call that takes no step (``t_s`` not past the world's time, or within 1e-12 s of
        it) samples nothing: a second sample at the same instant would carry fresh edge
        jitter with no time between, which the encoder check rightly calls a jump (a sweep
        run once faulted so: 3 counts in 0 ms, the deadline 1e-13 s past the world)."""
        start = self.step_index
        if self._collided:
            self.step_index = max(self.step_index, int(math.ceil(t_s / self.dt - 1e-9)))
            self.time_s = self.step_index * self.dt
            if self.step_index != start:
                self._sample_encoders()
                self._sample_imu()
            return
        ph = self.physics
        o = self.opts
        hx, hy = o.handle_m
        amp_fault, amp_ignores = o.faults.amplifier_fault, o.faults.amplifier_ignores
        while self.step_index * self.dt < t_s - 1e-12:
            t = self.step_index * self.dt
            if self.let_go_physics is None and self._let_go_s is not None \
                    and t >= self._let_go_s:
                self.let_go_physics = copy.deepcopy(ph)
            self.amp_fault = bool(amp_fault) and _inside(amp_fault, t)
            wx, wy = ph.point_world(*self.params.rigid_wheel_m)
            fx, fy, mz, self._at_goal = self.person.wrench(
                t, ph.speed_m_s, ph.turn_rate_rad_s, (wx, wy), ph.heading_rad)
            self._person_wrench = (fx, fy, mz)
            self._person_down_n = self.person.vertical_force_n
            if self._at_goal:
                self._goal_reached = True
            ignored = self.amp_ignoring or (bool(amp_ignores) and _inside(amp_ignores, t))
            command = (0.0,) * self.n if self.amp_fault or ignored else self.amp_setpoint_a
            ph.step(self.dt, command, fx, fy, mz, hx, hy)
            self._distance_m += abs(ph.speed_m_s) * self.dt
            self.step_index += 1
            self.time_s = self.step_index * self.dt
            while self.ft_next_s <= self.time_s + 1e-12:
                self._sample_ft()
        if self.step_index == start:
            return
        self._check_collision()
        self._sample_encoders()
        self._sample_imu()

    def _check_collision(self) -> None:
        now = math.inf
        obstacles = self.opts.obstacles
        if not obstacles:
            self.min_clearance_now_m = now
            return
        now = nearest_clearance(self.physics, self.opts.footprint_m, obstacles)
        if now < self._min_clearance_m:
            self._min_clearance_m = now
        if now <= 0.0:
            self._collided = True
            self.physics.speed_m_s = 0.0
            self.physics.turn_rate_rad_s = 0.0
        self.min_clearance_now_m = now

    # ------------------------------------------------------------- sensors
    def _sample_encoders(self) -> None:
        ph = self.physics
        faults = self.opts.faults
        while (self._glitch_next < len(faults.encoder_glitches)
               and faults.encoder_glitches[self._glitch_next][0] <= self.time_s):
            _, caster, counts = faults.encoder_glitches[self._glitch_next]
            self.wheel_glitch_counts[caster] += counts
            self._glitch_next += 1
        while (self._pivot_glitch_next < len(faults.pivot_glitches)
               and faults.pivot_glitches[self._pivot_glitch_next][0] <= self.time_s):
            # one well-formed frame from then on carries the pivot that many degrees off
            _, caster, degrees = faults.pivot_glitches[self._pivot_glitch_next]
            self.pivot_glitch_counts[caster] += round(degrees / 360.0
                                                      * self.opts.pivot_counts_per_rev)
            self._pivot_glitch_next += 1
        self.encoders_silent = _inside(faults.encoder_dropout, self.time_s)
        if self.encoders_silent:
            return
        latency = faults.latency_s
        if latency > 0.0:
            self._history.append((self.time_s, list(ph.wheel_angle_rad), list(ph.pivot_angle_rad)))
            while len(self._history) > 1 and self._history[1][0] <= self.time_s - latency:
                self._history.pop(0)
            self.encoder_time_s, self.encoder_wheel_rad, self.encoder_pivot_rad = self._history[0]
        else:
            # latched now: the physics' own lists are read before they change again
            self.encoder_time_s = self.time_s
            self.encoder_wheel_rad = ph.wheel_angle_rad
            self.encoder_pivot_rad = ph.pivot_angle_rad
        scales = faults.encoder_scale
        if scales:
            # the scaled wheels' counts move by factor × the true increment
            latched, last = self.encoder_wheel_rad, self._wheel_scaled_from
            for start, end, i, factor in scales:
                if start <= self.encoder_time_s < end:
                    self._wheel_adjust_rad[i] += (factor - 1.0) * (latched[i] - last[i])
            for i in range(self.n):
                last[i] = latched[i]
        sigma = self.opts.encoder_noise_counts
        if sigma:
            # each latched sample's edge jitter, drawn once (a sample read twice is the same)
            jitter = self.encoder_jitter
            draw = self.encoder_noise.draw
            for k in range(len(jitter)):
                jitter[k] = sigma * draw()
        self.encoder_sequence += 1

    def _sample_imu(self) -> None:
        """The IMU's sample: the yaw rate, and the specific force of its point (the mean
        acceleration since the last sample, minus gravity along the floor) in the body
        frame, with bias and noise; its knobs."""
        ph = self.physics
        t = self.time_s
        faults = self.opts.faults
        o = self.opts
        alpha = ph.heading_rad
        ca, sa = math.cos(alpha), math.sin(alpha)
        rx, ry = self._imu_point
        wx_, wy_ = ca * rx - sa * ry, sa * rx + ca * ry        # rigid wheel → IMU, world
        u, wz = ph.speed_m_s, ph.turn_rate_rad_s
        vx, vy = u * ca - wz * wy_, u * sa + wz * wx_
        last_t, last_vx, last_vy = self._imu_last_t, self._imu_last_vx, self._imu_last_vy
        self._imu_last_t, self._imu_last_vx, self._imu_last_vy = t, vx, vy
        self.imu_silent = bool(faults.imu_dropout) and _inside(faults.imu_dropout, t)
        if self.imu_silent or (last_t > -math.inf and not t > last_t):
            return
        if faults.imu_frozen and _inside(faults.imu_frozen, t) and self.imu_sequence >= 0:
            self.imu_sequence += 1                # fresh, the values as they were
            self.imu_time_s = t
            return
        gx, gy = self._gravity_w
        if last_t == -math.inf:
            fx_w, fy_w = -gx, -gy                 # (the world starts at rest)
        else:
            span = t - last_t
            fx_w, fy_w = (vx - last_vx) / span - gx, (vy - last_vy) / span - gy
        draw = self.imu_noise.draw
        gyro = wz + o.imu_gyro_bias_rad_s + o.imu_gyro_noise_rad_s * draw()
        bx, by = o.imu_accel_bias_m_s2
        fx = ca * fx_w + sa * fy_w + bx + o.imu_accel_noise_m_s2 * draw()
        fy = -sa * fx_w + ca * fy_w + by + o.imu_accel_noise_m_s2 * draw()
        for start, end, rate in faults.imu_gyro_offset:
            if start <= t < end:
                gyro += rate
        for start, end, axis, value in faults.imu_accel_offset:
            if start <= t < end:
                if axis == 0:
                    fx += value
                else:
                    fy += value
        # the part saturates at its full scale (a collision's stop in one step would read
        # hundreds of g; a real crash's is a few tens, and the part clips it)
        top_rate, top_force = IMU_RANGE
        self.imu_gyro_z_rad_s = max(-top_rate, min(top_rate, gyro))
        self.imu_accel_m_s2[0] = max(-top_force, min(top_force, fx))
        self.imu_accel_m_s2[1] = max(-top_force, min(top_force, fy))
        self.imu_time_s = t
        self.imu_sequence += 1

    def _sample_ft(self) -> None:
        t = self.ft_next_s
        self.ft_next_s += self.ft_period_s
        o = self.opts
        faults = o.faults
        if _inside(faults.ft_dropout, t):
            return
        fx, fy, mz = self._person_wrench
        latency = faults.latency_s
        if latency > 0.0:
            self._wrench_history.append((t, fx, fy, mz))
            while len(self._wrench_history) > 1 and self._wrench_history[1][0] <= t - latency:
                self._wrench_history.pop(0)
            _, fx, fy, mz = self._wrench_history[0]
        self.ft_sequence += 1
        if latency > 0.0:
            self.ft_time_s = self._wrench_history[0][0]
        else:
            self.ft_time_s = t
        if _inside(faults.ft_frozen, t) and self.ft_sequence > 0:
            return               # values stay as they were; timestamp and sequence advance
        # the sensor measures the handle wrench in its own (yawed) frame; the hands' weight
        # presses down (−z)
        c, s = math.cos(o.ft_mount_yaw_rad), math.sin(o.ft_mount_yaw_rad)
        clean: tuple[float, ...] = (c * fx + s * fy, -s * fx + c * fy, -self._person_down_n,
                                    0.0, 0.0, mz)
        for start, end, factor in faults.ft_scale:
            if start <= t < end:
                clean = tuple(v * factor for v in clean)       # (a fault knob: not hot)
        scale = faults.ft_noise_burst_factor if _inside(faults.ft_noise_burst, t) else 1.0
        draw = self.ft_noise.draw
        drift = o.ft_bias_drift_per_s
        stuck = bool(faults.ft_stuck) and _inside(faults.ft_stuck, t)
        if stuck and self._ft_stuck_values is None:
            self._ft_stuck_values = list(self._ft_noiseless)      # as the window begins
        elif not stuck:
            self._ft_stuck_values = None
        held = self._ft_stuck_values
        noiseless = self._ft_noiseless
        for k in range(6):
            sigma = (o.ft_noise_force_n if k < 3 else o.ft_noise_torque_nm) * scale
            value = clean[k] + o.ft_bias[k] + drift[k] * t
            for start, end, axis, rate in faults.ft_drift:
                if axis == k and t > start:
                    value += rate * (min(t, end) - start)
            if held is not None:
                value = held[k]
            noiseless[k] = value
            self.ft_values[k] = value + (sigma * draw() if sigma else 0.0)
        if _inside(faults.ft_nan, t):
            self.ft_values[0] = math.nan

    def encoder_counts(self, i: int) -> tuple[int, int]:
        """Unwrapped (wheel, pivot) counts of caster i as its encoders latched them."""
        o = self.opts
        wheel_f = self.encoder_wheel_rad[i] / TWO_PI * o.wheel_counts_per_rev
        pivot_f = self.encoder_pivot_rad[i] / TWO_PI * o.pivot_counts_per_rev
        if o.encoder_noise_counts:
            wheel_f += self.encoder_jitter[2 * i]
            pivot_f += self.encoder_jitter[2 * i + 1]
        wheel = o.wheel_direction[i] * math.floor(wheel_f)
        pivot = o.pivot_direction[i] * math.floor(pivot_f)
        offsets = o.faults.pivot_offset
        if offsets:
            pivot += round(pivot_offset_deg(offsets, i, self.encoder_time_s,
                                            PIVOT_OFFSET_RAMP_S) / 360.0 * o.pivot_counts_per_rev)
        if self._wheel_adjust_rad[i]:
            wheel += o.wheel_direction[i] * round(self._wheel_adjust_rad[i] / TWO_PI
                                                  * o.wheel_counts_per_rev)
        counts = (wheel + self.wheel_glitch_counts[i],
                  pivot + o.pivot_zero_counts[i] + self.pivot_glitch_counts[i])
        frozen = o.faults.encoder_frozen
        if frozen:
            part = ""
            for start, end, caster, which in frozen:
                if caster == i and start <= self.encoder_time_s < end:
                    part = which
            if not part:
                self._held_counts[i] = None
            else:
                held = self._held_counts[i]
                if held is None:
                    self._held_counts[i] = held = counts       # as the window begins
                counts = (held[0] if part != "pivot" else counts[0],
                          held[1] if part != "wheel" else counts[1])
        return counts

    # ------------------------------------------------------------- truth
    def representative_point(self) -> tuple[float, float]:
        p = self.params
        return self.physics.point_world(p.rigid_wheel_m[0] + p.representative_distance_m,
                                        p.rigid_wheel_m[1])

    def grip_channels(self) -> tuple[bool, bool]:
        """The grip switch's two contacts now (A normally open, B normally closed): closed
        and open while the person holds the handle, as the ``grip_*`` knobs leave them."""
        t = self.time_s
        f = self.opts.faults
        held = self.person.holding
        if f.grip_stuck_closed and _inside(f.grip_stuck_closed, t):
            held = True
        if f.grip_stuck_open and _inside(f.grip_stuck_open, t):
            held = False
        if f.grip_channels_disagree and _inside(f.grip_channels_disagree, t):
            return (held, True)
        return (held, not held)

    def reset_pressed(self) -> bool:
        """The I/O node's reset button now: held down inside the person's
        ``reset_presses`` windows."""
        return _inside(self.opts.person.reset_presses, self.time_s)

    def true_pose(self) -> tuple[float, float, float]:
        ph = self.physics
        return (ph.x_m, ph.y_m, ph.heading_rad)

    def true_point_p(self) -> tuple[float, float]:
        return self.representative_point()

    @property
    def speed_m_s(self) -> float:
        return self.physics.speed_m_s

    @property
    def turn_rate_rad_s(self) -> float:
        return self.physics.turn_rate_rad_s

    @property
    def distance_m(self) -> float:
        return self._distance_m

    def true_pivot_rad(self, i: int) -> float:
        return self.physics.pivot_angle_rad[i]

    def true_wheel_rate_rad_s(self, i: int) -> float:
        return self.physics.wheel_rate_rad_s[i]

    def true_brake_torque_nm(self, i: int) -> float:
        return self.physics.brake_torque_nm[i]

    @property
    def brake_force_n(self) -> float:
        return self.physics.brake_force_n

    @property
    def brake_moment_nm(self) -> float:
        return self.physics.brake_moment_nm

    @property
    def gravity_force_n(self) -> float:
        return self.physics.gravity_force_n()

    @property
    def full_brake_force_n(self) -> float:
        return self.physics.full_brake_force_n()

    @property
    def person_wrench(self) -> tuple[float, float, float]:
        return self._person_wrench

    @property
    def collided(self) -> bool:
        return self._collided

    @property
    def at_goal(self) -> bool:
        return self._at_goal

    @property
    def goal_reached(self) -> bool:
        return self._goal_reached

    @property
    def min_clearance_m(self) -> float:
        return self._min_clearance_m

    @property
    def clearance_now_m(self) -> float:
        return self.min_clearance_now_m

    @property
    def rest_band_rad_s(self) -> float:
        return self.opts.brakes[0].rest_band_rad_s

    @property
    def brake_work_j(self) -> float:
        return self.physics.work_j

    def true_parameters(self) -> dict[str, Any]:
        o = self.opts
        return {"ft_bias": list(o.ft_bias), "pivot_zero_counts": list(o.pivot_zero_counts),
                "brakes": [{"gain_nm_per_a": b.gain_nm_per_a,
                            "residual_torque_nm": b.residual_torque_nm,
                            "hysteresis_nm": b.hysteresis_nm,
                            "torque_lag_s": b.torque_lag_s,
                            "current_lag_s": b.current_lag_s} for b in o.brakes]}


class VirtualWallClock(Clock):
    """A wall clock whose time moves only when it is slept on or the host is frozen
    (``[sim] wall_clock = "virtual"``). The real-time path of :class:`SimClock` — the world
    catching up with a late host, a wake-up that comes late, a freeze between the wake-up and
    the read — then runs exactly as on a wall clock, but its timing is the one injected
    (``[sim.faults] stall`` / ``freeze``), never the machine's load: a test of the real-time
    logic gives the same verdict on an idle machine and on a busy one."""

    def __init__(self, start_s: float = 1000.0) -> None:
        self.time_s = start_s            # far from 0: nothing may rely on the wall's origin

    def now(self) -> float:
        return self.time_s

    def sleep_until(self, deadline_s: float) -> None:
        if deadline_s > self.time_s:
            self.time_s = deadline_s

    def freeze(self, duration_s: float) -> None:
        """The host does not run for ``duration_s``: the wall goes on without it."""
        self.time_s += duration_s


class SimClock(Clock):
    """Simulated time: ``sleep_until`` advances the world to the deadline.

    ``devices`` are simulated wire devices (the CAN I/O node, the serial F/T sensor) with
    ``receive(t)`` / ``publish(t)``: before the physics advances they take what the host
    sent, after it they publish the new state. With ``realtime`` (``casterbrake run`` on a
    simulated backend) the clock is a wall clock (``wall``: the host's CLOCK_MONOTONIC
    unless a :class:`VirtualWallClock` is given): after advancing the world it sleeps to the
    deadline, and the world catches up with a late controller instead of waiting for it
    (also when the clock is read late: :attr:`CATCH_UP_S`).
    """

    def __init__(self, world: SimWorld, devices: Sequence[Any] = (), realtime: bool = False,
                 wall: Clock | None = None) -> None:
        self.world = world
        self._stepping = False
        # the thread that runs the loop: the one that made the clock, until another sleeps
        self._owner = threading.current_thread()
        self._stall_next = 0
        self._freeze_next = 0
        self.devices = tuple(devices)
        self.real: Clock | None = None
        if realtime:
            if wall is None:
                from ..clock import MonotonicClock
                wall = MonotonicClock()
            self.real = wall
            self.origin = wall.now() - world.time_s
        for d in self.devices:
            d.publish(world.time_s)

    # in real time, a clock read this far ahead of the world first lets the world (and its
    # devices) catch up: a real I/O node goes on sending while the host is frozen (a VM
    # steal, a page fault), so the frames waiting for a late host are fresh, not as old as
    # the freeze; a simulated node in the host's thread can only publish when asked
    CATCH_UP_S = 0.002

    def now(self) -> float:
        if self.real is None:
            return self.world.time_s
        now = self.real.now() - self.origin
        # only the loop's own thread moves the world: another thread reading the clock
        # (the live status, the log writer) stepping it would run the physics and publish
        # the node's frames concurrently with the loop (frames out of order, a world torn
        # mid-step: the real-time runs' spurious FAULTs)
        if (now > self.world.time_s + self.CATCH_UP_S and not self._stepping
                and threading.current_thread() is self._owner):
            self._step_to(now)
        return now

    def _step_to(self, t: float) -> None:
        world = self.world
        self._stepping = True
        try:
            for d in self.devices:
                d.receive(world.time_s)
            world.advance_to(t)
            for d in self.devices:
                d.publish(world.time_s)
        finally:
            self._stepping = False

    def sleep_until(self, deadline_s: float) -> None:
        self._owner = threading.current_thread()         # the loop's thread sleeps here
        stalls = self.world.opts.faults.stall
        if self._stall_next < len(stalls) and stalls[self._stall_next][0] <= deadline_s:
            # [sim.faults] stall: this wake-up comes that much late, as if the process had
            # been descheduled (the world goes on meanwhile)
            deadline_s += stalls[self._stall_next][1]
            self._stall_next += 1
        if deadline_s > self.world.time_s:
            self._step_to(deadline_s)
        if self.real is not None:
            self.real.sleep_until(self.origin + deadline_s)
            now = self.now()
            if now > self.world.time_s + self.world.dt:
                self._step_to(now)
        freezes = self.world.opts.faults.freeze
        if self._freeze_next < len(freezes) and freezes[self._freeze_next][0] <= deadline_s:
            self._freeze(freezes[self._freeze_next][1])
            self._freeze_next += 1

    def _freeze(self, duration_s: float) -> None:
        """[sim.faults] freeze: the host stops right after its wake-up, before it reads the
        devices. The world goes on: in simulated time it is advanced now (the reads see its
        devices' newest frames, stamped after the freeze), in real time the wall moves on and
        the first clock read lets the world catch up (:attr:`CATCH_UP_S`)."""
        if self.real is None:
            self._step_to(self.world.time_s + duration_s)
        elif isinstance(self.real, VirtualWallClock):
            self.real.freeze(duration_s)
        else:
            import time
            time.sleep(duration_s)       # the host really frozen: nothing of ours runs


class SimEncoderBank(EncoderBank):
    def __init__(self, world: SimWorld) -> None:
        o = world.opts
        super().__init__(world.n, o.wheel_counts_per_rev, o.pivot_counts_per_rev,
                         o.counter_bits, o.encoder_max_age_s)
        self.world = world

    def _read(self, sample: EncoderSample) -> None:
        w = self.world
        if w.encoders_silent and w.encoder_sequence == sample.sequence:
            raise DeviceTimeout(self.role, "no encoder frame")
        modulus = self.counter_modulus
        for i in range(w.n):
            wheel, pivot = w.encoder_counts(i)
            sample.wheel_counts[i] = wheel % modulus
            sample.pivot_counts[i] = pivot % modulus
        sample.timestamp_s = w.encoder_time_s
        sample.sequence = w.encoder_sequence


class SimForceTorqueSensor(ForceTorqueSensor):
    # what the simulated sensor says it is (the serial backend's comes from the device)
    IDENTITY = ("simulated F/T sensor", "0", "sim")

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world.opts.ft_max_age_s)
        self.world = world

    def _on_configure(self) -> None:
        self.identity = self.IDENTITY

    def _read(self, sample: WrenchSample) -> None:
        w = self.world
        v = w.ft_values
        f, t = sample.raw_force_n, sample.raw_torque_nm
        f[0], f[1], f[2] = v[0], v[1], v[2]
        t[0], t[1], t[2] = v[3], v[4], v[5]
        sample.timestamp_s = w.ft_time_s
        sample.sequence = w.ft_sequence
        sample.source_stamp = int(round(w.ft_time_s * 1e6)) if w.ft_sequence >= 0 else -1
        sample.status = 0


class SimImu(Imu):
    """The IMU as the simulated I/O node reads it (:meth:`SimWorld._sample_imu`)."""

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world.opts.imu_max_age_s)
        self.world = world

    def _read(self, sample: ImuSample) -> None:
        w = self.world
        sample.gyro_z_rad_s = w.imu_gyro_z_rad_s
        sample.accel_m_s2[0] = w.imu_accel_m_s2[0]
        sample.accel_m_s2[1] = w.imu_accel_m_s2[1]
        sample.timestamp_s = w.imu_time_s
        sample.sequence = w.imu_sequence


class SimGripSwitch(GripSwitch):
    """The grip switch as the simulated I/O node reads it: the person's hand on the handle
    (:meth:`SimWorld.grip_channels`), sampled with the encoders."""

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world.opts.encoder_max_age_s)
        self.world = world

    def _read(self, sample: GripSample) -> None:
        w = self.world
        sample.channel_a, sample.channel_b = w.grip_channels()
        sample.timestamp_s = w.encoder_time_s


class SimResetButton(ResetButton):
    """The reset button as the simulated I/O node reads it, sampled with the encoders."""

    def __init__(self, world: SimWorld) -> None:
        super().__init__(world.opts.encoder_max_age_s)
        self.world = world

    def _read(self, sample: ResetSample) -> None:
        w = self.world
        sample.pressed = w.reset_pressed()
        sample.timestamp_s = w.encoder_time_s


class SimBrakeAmplifiers(BrakeAmplifiers):
    def __init__(self, world: SimWorld) -> None:
        o = world.opts
        super().__init__(world.n, AmplifierLimits(o.max_current_a, o.safe_current_a))
        self.world = world

    def _write(self, currents_a: Sequence[float]) -> None:
        sp = self.world.amp_setpoint_a
        for i in range(self.brake_count):
            sp[i] = currents_a[i]

    def _read(self, status: AmplifierStatus) -> None:
        w = self.world
        for i in range(self.brake_count):
            status.current_a[i] = w.physics.coil_current_a[i]
            status.fault_bits[i] = 1 if w.amp_fault else 0
        status.timestamp_s = w.time_s


def _wall(opts: SimOptions) -> Clock | None:
    """The real-time clock ``[sim] wall_clock`` names (None: the host's monotonic clock)."""
    return VirtualWallClock() if opts.realtime and opts.wall_clock == "virtual" else None


def create(params: RobotParameters, options: Mapping[str, Any]) -> RobotIO:
    """The ``sim`` backend's factory (:data:`hal.registry.BACKENDS`)."""
    world = SimWorld(params, parse_options(params, options))
    clock = SimClock(world, realtime=world.opts.realtime, wall=_wall(world.opts))
    return RobotIO(backend="sim", clock=clock, encoders=SimEncoderBank(world),
                   ft_sensor=SimForceTorqueSensor(world), brakes=SimBrakeAmplifiers(world),
                   grip=SimGripSwitch(world) if params.grip_switch else None,
                   reset_button=SimResetButton(world) if params.reset_button else None,
                   imu=SimImu(world) if params.imu else None, truth=world)


# ------------------------------------------------------------------------- can-sim


@dataclass(frozen=True)
class CanSimOptions:
    """The ``can-sim`` backend's options: the sim's, and its simulated wire devices'."""

    sim: SimOptions
    watchdog_ms: int                                  # [sim.can] watchdog_ms
    can_faults: dict[str, Any]     # windows by knob; replay_delay_s, pivot_glitches, _offset
    serial_faults: dict[str, tuple[tuple[float, float], ...]]


# [sim.can.faults] and [sim.serial.faults] knobs (time windows each), documented in docs/hal.md
CAN_FAULTS = ("silent", "corrupt", "error_frames", "bus_off", "error_passive",
              "forged_setpoints", "forged_hidden", "amplifier_ignores", "node_fault",
              "counts_lost", "frozen", "replay", "replay_delay_s", "pivot_glitches",
              "pivot_offset")
_CAN_WINDOWS = CAN_FAULTS[:12]
SERIAL_FAULTS = ("garbage", "unplug", "mute", "frozen", "over_range", "raw", "too_long")


def parse_can_sim_options(params: RobotParameters, options: Mapping[str, Any]) -> CanSimOptions:
    """The ``can-sim`` backend's options (its validator in :mod:`hal.registry`): the ``sim``
    options plus ``[sim.can]`` and ``[sim.serial]``, checked without opening anything."""
    if params.caster_count != 2:
        raise ConfigError("robot.caster_pivots_m", params.caster_count,
                          "the I/O node protocol carries 2 casters", source="sim")
    options = dict(options)
    can_table = Table(options.pop("can", {}), "sim.can", source="sim")
    watchdog_ms = can_table.integer("watchdog_ms", 20, low=1, high=1000)
    ft = can_table.table("faults", {})
    faults: dict[str, Any] = {name: ft.windows(name) for name in _CAN_WINDOWS}
    faults["replay_delay_s"] = ft.number("replay_delay_s", 0.002, low=0.001, high=0.1)
    faults["pivot_glitches"] = pivot_glitch_list(ft, params.caster_count)
    faults["pivot_offset"] = pivot_offset_list(ft, params.caster_count)
    ft.done()
    can_table.done()
    serial_table = Table(options.pop("serial", {}), "sim.serial", source="sim")
    sf = serial_table.table("faults", {})
    serial_faults = {name: sf.windows(name) for name in SERIAL_FAULTS}
    sf.done()
    serial_table.done()
    return CanSimOptions(parse_options(params, options), watchdog_ms, faults, serial_faults)


def create_can_sim(params: RobotParameters, options: Mapping[str, Any]) -> RobotIO:
    """Backend ``can-sim``: the physics sim behind a simulated I/O node on python-can's
    ``virtual`` bus; the encoders and brakes go through the real CAN driver and protocol.
    ``[sim.can]``: ``watchdog_ms`` (node watchdog the host configures by NODE_CONFIG, 20;
    the node powers up with 100), ``faults`` (``silent``, ``corrupt``,
    ``error_frames``, ``bus_off``, ``error_passive`` time windows). The F/T sensor is a
    simulated Bota device on a pty pair, read through the real serial driver;
    ``[sim.serial.faults]``: ``garbage``, ``unplug``, ``mute``."""
    import uuid

    import can

    from drivers.io_node_can import IoNodeClient

    from ..can_devices import (
        CanBrakeAmplifiers,
        CanEncoderBank,
        CanGripSwitch,
        CanImu,
        CanResetButton,
        IoNodeTransport,
    )
    from ..hardware import IMU_MAX_AGE_S
    from .io_node import SimIoNode

    parsed = parse_can_sim_options(params, options)
    opts, watchdog_ms = parsed.sim, parsed.watchdog_ms
    faults, serial_faults = parsed.can_faults, parsed.serial_faults
    world = SimWorld(params, opts)
    channel = f"casterbrake-{uuid.uuid4().hex}"
    host_bus = can.Bus(interface="virtual", channel=channel)
    # the node stamps each frame with the simulated time it sent it (the kernel's receive
    # stamp on socketcan), which its bus must keep
    node_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    forger_bus = (can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
                  if faults["forged_setpoints"] else None)
    # the node powers up with its factory watchdog; the host configures the run's value
    node = SimIoNode(world, node_bus, watchdog_ms=SimIoNode.FACTORY_WATCHDOG_MS, faults=faults,
                     forger_bus=forger_bus)
    client = IoNodeClient(host_bus)
    # the F/T sensor on a pty pair: the simulated Bota device writes the master side, the
    # host opens the slave side with pyserial like a real /dev/ttyUSB0
    import os

    import serial

    from ..serial_devices import SerialForceTorqueSensor
    from .bota_device import SimBotaDevice
    master, slave = os.openpty()
    port = serial.Serial(os.ttyname(slave), baudrate=460800, timeout=0)
    os.close(slave)
    # in simulated time the device waits for the kernel's pty hand-off of each frame (the
    # world runs ahead of the kernel); in real time the clock itself gives the kernel its
    # time, and a wait there would stall the loop it shares a thread with (a virtual wall
    # clock gives the kernel no time: there the device waits as in simulated time)
    wall = _wall(opts)
    sensor = SimBotaDevice(world, master, serial_faults,
                           host_port=None if opts.realtime and wall is None else port)
    clock = SimClock(world, (node, sensor), realtime=opts.realtime, wall=wall)
    encoders = CanEncoderBank(client, clock, opts.wheel_counts_per_rev, opts.pivot_counts_per_rev,
                              opts.encoder_max_age_s)
    brakes = CanBrakeAmplifiers(client, AmplifierLimits(opts.max_current_a, opts.safe_current_a),
                                node_config=(watchdog_ms, clock),
                                status_max_age_s=opts.encoder_max_age_s)
    from drivers import bota_serial
    ft_sensor = SerialForceTorqueSensor(port, clock, opts.ft_max_age_s,
                                        bota_serial.config_commands(
                                            sinc=bota_serial.LOOP_SINC, baud=460800))
    world.can = (node, client)                           # for tests
    world.serial = (sensor, ft_sensor)

    def close_master() -> None:
        if not sensor.unplugged:
            sensor.unplugged = True
            os.close(master)
    closers: list[Callable[[], object]] = [host_bus.shutdown, node_bus.shutdown, close_master]
    if forger_bus is not None:
        closers.append(forger_bus.shutdown)
    grip = CanGripSwitch(client, opts.encoder_max_age_s) if params.grip_switch else None
    # (the wire's age limit, as on the robot: IMU_MOTION comes every 4 ms)
    imu = CanImu(client, IMU_MAX_AGE_S) if params.imu else None
    button = CanResetButton(client, opts.encoder_max_age_s) if params.reset_button else None
    return RobotIO(backend="can-sim", clock=clock, encoders=encoders, ft_sensor=ft_sensor,
                   brakes=brakes, grip=grip, reset_button=button, imu=imu, truth=world,
                   transports=[IoNodeTransport(client, clock)], closers=closers)
