"""The motion cross-checks (issue #23): encoders, IMU and F/T sensor against each other.

Each wrong-but-fresh sensor is turned on through its simulator knob in the dead-ahead scene
(the person walks the robot at an obstacle the potential cannot steer round; the stop rule
must stop it): the run ends in a typed FAULT naming the sensor, the robot moved at most
0.3 m on the wrong data, nothing collided, and the robot is at rest at the end. The unit
tests below drive :class:`MotionCrossCheck` with made-up motion, where the truth is known
exactly."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from control import BrakeCurve, paper_robot
from firmware_py.config import ControllerConfig, load_scenario
from firmware_py.firmware import State
from firmware_py.motion_check import MotionCrossCheck
from firmware_py.simulation import run_scenario
from hal.errors import DeviceFault, Inconsistent, StaleSample
from hal.interfaces import ImuSample

# the wrong data begins at 3 s, the robot at walking speed (the honest run: stopped 0.069 m
# from the obstacle at about 8.7 s); from 0 s: a calibration wrong from the start
ATTACKS = {
    "all counts frozen": ({"encoder_frozen": [[3.0, 60.0, 0, "both"], [3.0, 60.0, 1, "both"]]},
                          Inconsistent, "encoders", 3.0),
    "wheel counts frozen": ({"encoder_frozen": [[3.0, 60.0, 0, "wheel"],
                                                [3.0, 60.0, 1, "wheel"]]},
                            Inconsistent, "encoders", 3.0),
    "wheel counts x0.7 from 3 s": ({"encoder_scale": [[3.0, 60.0, 0, 0.7],
                                                      [3.0, 60.0, 1, 0.7]]},
                                   Inconsistent, "encoders", 3.0),
    "wheel counts x0.5 from the start": ({"encoder_scale": [[0.0, 60.0, 0, 0.5],
                                                            [0.0, 60.0, 1, 0.5]]},
                                         Inconsistent, "encoders", 0.0),
    "wheel counts x0.7 from the start": ({"encoder_scale": [[0.0, 60.0, 0, 0.7],
                                                            [0.0, 60.0, 1, 0.7]]},
                                         Inconsistent, "encoders", 0.0),
    "wheel counts x0.9 from the start": ({"encoder_scale": [[0.0, 60.0, 0, 0.9],
                                                            [0.0, 60.0, 1, 0.9]]},
                                         Inconsistent, "encoders", 0.0),
    # one wheel 20 % off: the twist fits no rigid motion (the encoders' kinematic check),
    # and its speed is a tenth short (the scale check), whichever trips first.
    # One wheel 10 % off (5 % on the twist) is within every band and collides: what is
    # left (docs/threat-model.md)
    "one wheel x0.8 from the start": ({"encoder_scale": [[0.0, 60.0, 1, 0.8]]},
                                      None, "encoders", 0.0),
    # the F/T reading half the push from the start: the acceleration the encoders and the
    # IMU agree on needs more push than the lightest robot would (a gain 3× too high is
    # not caught: within the mass range and the brakes' force, docs/threat-model.md)
    "F/T gain x0.5 from the start": ({"ft_scale": [[0.0, 60.0, 0.5]]},
                                     Inconsistent, "ft_sensor", 0.0),
    "IMU frozen": ({"imu_frozen": [[3.0, 60.0]]}, DeviceFault, "imu", 3.0),
    "IMU silent": ({"imu_dropout": [[3.0, 60.0]]}, StaleSample, "imu", 3.0),
    "gyro offset 0.2 rad/s": ({"imu_gyro_offset": [[3.0, 60.0, 0.2]]},
                              Inconsistent, "imu", 3.0),
    "accelerometer offset 1 m/s²": ({"imu_accel_offset": [[3.0, 60.0, 0, 1.0]]},
                                    Inconsistent, "imu", 3.0),
}


def _dead_ahead(faults):
    import dataclasses
    sc = load_scenario("avoid_dead_ahead")
    options = dict(sc.backend_options)
    options["faults"] = {**options.get("faults", {}), **faults}
    return dataclasses.replace(sc, backend_options=options)


def _run(faults):
    result = run_scenario(_dead_ahead(faults))
    col = {n: k for k, n in enumerate(result.columns)}
    return result, result.telemetry, col


@pytest.fixture(scope="module")
def honest():
    return _run({})


def test_the_honest_dead_ahead_run_trips_no_cross_check(honest):
    result, d, col = honest
    m = result.metrics
    assert m["fault_reason"] is None
    assert not m["collided"] and m["min_clearance_m"] > 0.05
    worst = m["motion_residual_max"]
    # far inside the bands (0.05 rad/s, 0.06 m/s, 0.07, the force band)
    assert worst["rate_rad_s"] < 0.02 and worst["velocity_m_s"] < 0.03
    assert worst["scale"] < 0.03


@pytest.mark.parametrize("case", sorted(ATTACKS))
def test_each_wrong_sensor_ends_in_fault_before_the_robot_moves_0_3_m(case, honest):
    faults, error, role, start_s = ATTACKS[case]
    result, d, col = _run(faults)
    m = result.metrics
    t = d[:, col["t_s"]]
    distance = d[:, col["true_distance_m"]]
    assert not m["collided"], case
    assert m["fault_reason"] and m["fault_reason"].startswith(role + ":"), m["fault_reason"]
    if error is None:
        # a single wheel scaled makes the twist fit no rigid motion (the encoders' own
        # kinematic check) and the speed change a tenth short (the scale): either first
        assert "rigid-body" in m["fault_reason"] or "changes of speed" in m["fault_reason"]
    elif error is Inconsistent:
        # the vote's own error (its device named in the reason's prefix, checked above)
        assert "disagree" in m["fault_reason"] or "cannot explain" in m["fault_reason"]
    fault_t = m["fault_time_s"]
    assert fault_t >= start_s, (case, fault_t)          # after the wrong data began
    k0 = int((t >= start_s).argmax())
    kf = int((t >= fault_t).argmax())
    on_wrong_data = float(distance[kf] - distance[k0])
    assert on_wrong_data <= 0.3, (case, on_wrong_data, fault_t)
    # the brakes went to the hold and the robot stopped
    assert abs(float(d[-1, col["true_speed_m_s"]])) < 0.01
    assert (d[kf:, col["state"]] == State.FAULT).any()


def test_the_vote_names_the_outvoted_sensor():
    """The error's type and device: what the tests above read from the reason's prefix."""
    err = Inconsistent("encoders", "x")
    assert err.device == "encoders" and str(err).startswith("encoders:")


# ------------------------------------------------------------------------ unit level


def _check(**config):
    params = paper_robot()
    curve = BrakeCurve.linear(params.brake_residual_torque_nm, params.brake_max_torque_nm,
                              params.brake_rated_current_a)
    return MotionCrossCheck(params, ControllerConfig(**config), [curve, curve]), params


def _drive(check, params, speed, accel_of_t, *, imu_scale=1.0, encoder_scale=1.0,
           gyro_offset=0.0, accel_bias=(0.0, 0.0), floor_g=(0.0, 0.0), turn_rad_s=0.0,
           push=None, duration_s=3.0, dt=0.001, turn_from_s=0.0, offset_from_s=0.0):
    """Straight-line or steady-turn motion of the body origin, exact: the check sees the
    encoders' twist (scaled) and the IMU (its true specific force, biased)."""
    imu = ImuSample()
    pose = [0.0, 0.0, 0.0]
    twist = [0.0, 0.0, 0.0]
    v = speed
    cur = [0.0, 0.0]
    px, py = params.imu_position_m
    t = 0.0
    for k in range(int(duration_s / dt)):
        t = k * dt
        a = accel_of_t(t)
        # the turn rate ramps to turn_rad_s over TURN_RAMP_S from turn_from_s
        ramp = min(1.0, max(0.0, (t - turn_from_s) / TURN_RAMP_S))
        w = turn_rad_s * ramp
        w_dot = turn_rad_s / TURN_RAMP_S if 0.0 < ramp < 1.0 else 0.0
        # the IMU point's acceleration in the body: the origin's v̇ along x and ω·v along y,
        # the lever arm's ω̇ × p and −ω²·p
        ax = a - w_dot * py - w * w * px
        ay = w * v + w_dot * px - w * w * py
        c, s = math.cos(pose[2]), math.sin(pose[2])
        gx = c * floor_g[0] + s * floor_g[1]
        gy = -s * floor_g[0] + c * floor_g[1]
        imu.gyro_z_rad_s = w + (gyro_offset if t >= offset_from_s else 0.0)
        imu.accel_m_s2[0] = imu_scale * ax - gx + accel_bias[0]
        imu.accel_m_s2[1] = imu_scale * ay - gy + accel_bias[1]
        imu.timestamp_s = t
        imu.sequence = k
        imu.new = True
        twist[0], twist[1], twist[2] = encoder_scale * v, 0.0, encoder_scale * w
        # the push the motion needs (no brake, no drag): the contact forces are what the
        # accelerometer measures, m·(a − g)
        f = params.mass_kg * (a - gx) if push is None else push(t)
        check.update(imu, pose, twist, t, f, cur, t)
        v += a * dt
        pose[0] += c * v * dt
        pose[1] += s * v * dt
        pose[2] += w * dt
    return t


TURN_RAMP_S = 0.5


def _ramp(a, t0=0.5, t1=1.5):
    return lambda t: a if t0 <= t < t1 else 0.0


@settings(max_examples=25, deadline=None)
@given(a=st.floats(0.3, 2.0), bias=st.tuples(st.floats(-0.1, 0.1), st.floats(-0.1, 0.1)),
       slope=st.floats(0.0, 0.12), direction=st.floats(-math.pi, math.pi))
def test_honest_sensors_never_trip_on_a_sloping_floor_with_a_biased_accelerometer(
        a, bias, slope, direction):
    """Property: honest encoders and IMU (any push, a bias up to 0.1 m/s², a floor up to
    7° falling any way) trip nothing; the floor's gravity is taken at the start, at rest."""
    check, params = _check()
    g = (9.81 * slope * math.cos(direction), 9.81 * slope * math.sin(direction))
    _drive(check, params, 0.0, _ramp(a, 0.5, 0.5 + 0.8 / a), accel_bias=bias, floor_g=g)


@pytest.mark.parametrize("scale", [0.9, 0.7, 0.5, 1.15])
def test_scaled_counts_are_caught_during_a_push_from_rest(scale):
    check, params = _check()
    with pytest.raises(Inconsistent) as info:
        _drive(check, params, 0.0, _ramp(0.6), encoder_scale=scale)
    assert info.value.device == "encoders"


def test_frozen_counts_are_caught_within_a_few_centimetres():
    check, params = _check()
    with pytest.raises(Inconsistent) as info:
        _drive(check, params, 0.0, _ramp(0.5), encoder_scale=0.0)
    assert info.value.device == "encoders"
    # by 0.5 s + detection: v ≤ 0.06 + 0.5·0.1 m/s after 0.2 s: far under 0.3 m
    assert "velocity" in str(info.value)


def test_a_gyro_offset_is_the_imu():
    check, params = _check()
    with pytest.raises(Inconsistent) as info:
        _drive(check, params, 0.0, _ramp(0.5, 0.2, 1.0), gyro_offset=0.2, offset_from_s=1.5)
    assert info.value.device == "imu"


def test_a_steady_turn_is_no_scale_evidence():
    """Turning at constant speed changes the world velocity's direction, not the speed
    along the body: the scale check needs a change of speed (an earlier version compared
    world-frame changes and tripped on the turn's bias)."""
    check, params = _check()
    _drive(check, params, 0.0, _ramp(0.6, 0.5, 1.5), turn_rad_s=0.5, turn_from_s=2.0,
           accel_bias=(0.05, -0.04), duration_s=8.0)
    # (the push's blocks are forgotten over SCALE_MEMORY_S; the turn adds next to nothing)
    assert check._sxx < 0.02
    assert abs(check.scale - 1.0) < 0.03


def test_a_push_the_acceleration_cannot_come_from_is_the_ft_sensor():
    """The encoders and the IMU agree on a push of 1 m/s² on the 30 kg robot (30 N at
    least), while the F/T reads nothing: the F/T sensor is outvoted."""
    check, params = _check()
    with pytest.raises(Inconsistent) as info:
        _drive(check, params, 0.3, _ramp(1.0, 0.2, 2.0), push=lambda t: 0.0)
    assert info.value.device == "ft_sensor"


def test_disabled_or_without_an_imu_it_checks_nothing():
    check, params = _check(motion_check=False)
    _drive(check, params, 0.0, _ramp(0.6), encoder_scale=0.5)
    import dataclasses
    params = dataclasses.replace(paper_robot(), imu=False)
    curve = BrakeCurve.linear(0.04, 2.0, 0.5)
    check = MotionCrossCheck(params, ControllerConfig(), [curve, curve])
    _drive(check, params, 0.0, _ramp(0.6), encoder_scale=0.5)


def test_on_can_sim_the_imu_comes_over_the_wire_and_frozen_counts_are_caught():
    """The same attack on the wire backend: IMU_MOTION at 250 Hz (its own tick and E2E CRC)
    through the CAN client and CanImu; frozen counts are outvoted as on ``sim``."""
    import dataclasses
    sc = dataclasses.replace(_dead_ahead({"encoder_frozen": [[3.0, 60.0, 0, "both"],
                                                             [3.0, 60.0, 1, "both"]]}),
                             backend="can-sim", duration_s=6.0)
    result = run_scenario(sc)
    m = result.metrics
    assert m["fault_reason"] and m["fault_reason"].startswith("encoders:"), m["fault_reason"]
    col = {n: k for k, n in enumerate(result.columns)}
    d = result.telemetry
    t, distance = d[:, col["t_s"]], d[:, col["true_distance_m"]]
    moved = distance[int((t >= m["fault_time_s"]).argmax())] - distance[int((t >= 3.0).argmax())]
    assert moved <= 0.3 and not m["collided"]


def test_an_imu_frame_replayed_is_refused():
    """An IMU_MOTION whose tick goes back (a replay, a second sender) is refused by the
    client like any node frame; its low-byte tick is unwrapped against the full ticks."""
    import can

    from drivers import io_node_protocol as p
    from drivers.io_node_can import IMU, IoNodeClient
    bus_a = can.Bus(interface="virtual", channel="imu-replay", receive_own_messages=False)
    bus_b = can.Bus(interface="virtual", channel="imu-replay", preserve_timestamps=True)

    def send(frame_id, data, tick):
        bus_b.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
                               timestamp=tick * p.TICK_S))
    try:
        client = IoNodeClient(bus_a)
        for tick in (0x1FC, 0x200, 0x204):           # the low byte wraps at 0x200
            data = bytearray(8)
            p.pack_encoder(data, p.ENCODER_WHEELS_ID, 0, 0, tick, 0)
            send(p.ENCODER_WHEELS_ID, data, tick)
            imu = bytearray(8)
            p.pack_imu(imu, 0.001 * (tick & 0xFF), 0.0, 0.0, tick)
            send(p.IMU_MOTION_ID, imu, tick)
        client.poll(0x205 * p.TICK_S)
        assert client.ticks[IMU] == 0x204 and client.rejected == 0
        assert client.imu[0] == pytest.approx(0.004)
        old = bytearray(8)
        p.pack_imu(old, 0.5, 0.0, 0.0, 0x200)         # replayed: its tick goes back
        send(p.IMU_MOTION_ID, old, 0x206)
        client.poll(0x207 * p.TICK_S)
        assert client.ticks[IMU] == 0x204 and client.imu[0] == pytest.approx(0.004)
        assert client.counters["out_of_order"] == 1 and "0x123" in client.rejection
    finally:
        bus_a.shutdown()
        bus_b.shutdown()


def test_an_imu_frame_before_any_full_tick_is_dropped():
    """IMU_MOTION carries only the tick's low byte: with no full tick to unwrap it against
    (no other node frame yet) it is dropped, not taken as the clock's seed."""
    import can

    from drivers import io_node_protocol as p
    from drivers.io_node_can import IMU, IoNodeClient
    bus_a = can.Bus(interface="virtual", channel="imu-first", receive_own_messages=False)
    bus_b = can.Bus(interface="virtual", channel="imu-first", preserve_timestamps=True)
    try:
        client = IoNodeClient(bus_a)
        imu = bytearray(8)
        p.pack_imu(imu, 0.1, 0.0, 0.0, 0x1234)
        bus_b.send(can.Message(arbitration_id=p.IMU_MOTION_ID, data=imu, is_extended_id=False,
                               timestamp=0x1234 * p.TICK_S))
        client.poll(0x1235 * p.TICK_S)
        assert client.ticks[IMU] == -1 and client.newest_tick == -1 and client.rejected == 0
    finally:
        bus_a.shutdown()
        bus_b.shutdown()


def test_the_can_imu_refuses_the_fields_full_scale():
    """The wire saturates at its field's full scale (a part at its limit, or a NaN packed
    there): beyond the CAN IMU's range, a CorruptData."""
    import types

    from drivers.io_node_can import IMU
    from hal.can_devices import CanImu
    from hal.errors import CorruptData
    client = types.SimpleNamespace(ticks=[0] * 5, imu=[32.767, 0.0, 0.0],
                                   host_time=lambda tick: 0.0)
    client.ticks[IMU] = 5
    imu = CanImu(client, 0.02)            # type: ignore[arg-type]
    imu.configure()
    imu.activate()
    with pytest.raises(CorruptData, match="rated range"):
        imu.read(0.0)


def test_a_robot_with_an_imu_on_a_backend_without_one_does_not_run():
    """The robot file says `imu = true`: a backend that gives no IMU fails the self-test
    (the cross-checks are not quietly off)."""
    import dataclasses

    from firmware_py.config import parse_firmware
    from firmware_py.firmware import Firmware
    from hal.registry import create_io
    config = parse_firmware({"firmware": {"scenario": "path"}, "sim": {"realtime": False},
                             "telemetry": {"enabled": False}}, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    io = dataclasses.replace(io, imu=None)
    fw = Firmware(config, io)
    try:
        assert fw.run(duration_s=0.2) is State.STOPPED
    finally:
        io.shutdown()
    assert fw.fault_reason and "imu" in fw.fault_reason and "gives none" in fw.fault_reason


def test_a_person_already_pushing_as_running_starts_is_no_fault():
    """The floor's gravity comes from the held robot's samples (the self-test), so a push
    from the first cycle of RUNNING is not taken for gravity (review: on can-sim a person
    leaning on the handle after a reset made a false FAULT)."""
    check, params = _check()
    imu = ImuSample()
    for k in range(12):                   # a CAN self-test's samples (250 Hz, 50 ms)
        imu.accel_m_s2[0], imu.accel_m_s2[1] = 0.05 + 0.01 * (k % 3), -0.04
        imu.gyro_z_rad_s = 0.003
        imu.new = True
        check.held(imu, 0.0)
    _drive(check, params, 0.0, _ramp(0.8, 0.0, 1.0), accel_bias=(0.05, -0.04),
           duration_s=2.0, dt=0.004)


@pytest.mark.parametrize("bias", [(0.05, -0.04), (0.15, 0.0), (0.2, 0.2)])
@pytest.mark.parametrize("rate", [0.5, 1.0, 2.0])
def test_a_spin_on_the_spot_with_a_biased_accelerometer_is_no_fault(bias, rate):
    """Honest sensors, the robot turned half round on the spot: the accelerometer's bias
    (taken with the floor's gravity at the anchor's heading) shows as the robot turns, and
    is learnt through the heading turned (review: a spin had made false FAULTs). Up to
    0.2 m/s² a component (20 mg, a trimmed part's worst) rides through."""
    check, params = _check()
    _drive(check, params, 0.0, lambda t: 0.0, turn_rad_s=rate, turn_from_s=0.5,
           accel_bias=bias, duration_s=0.5 + math.pi / rate + 1.0)
    assert abs(check.accel_bias[0] - bias[0]) < 0.1 and abs(check.accel_bias[1] - bias[1]) < 0.1


@settings(max_examples=30, deadline=None)
@given(a=st.floats(0.2, 1.5), rate=st.floats(-1.5, 1.5),
       bias=st.tuples(st.floats(-0.07, 0.07), st.floats(-0.07, 0.07)),
       slope=st.floats(0.0, 0.1), direction=st.floats(-math.pi, math.pi),
       push_first=st.booleans())
def test_honest_sensors_never_trip_pushing_and_turning(a, rate, bias, slope, direction,
                                                       push_first):
    """Property: honest encoders and IMU, a push from rest then a turn (or a turn on the
    spot then a push), an accelerometer biased up to the 0.1 m/s² the checks allow for
    (MAX_LUMPED_BIAS_M_S2), a sloping plane: no FAULT."""
    check, params = _check()
    g = (9.81 * slope * math.cos(direction), 9.81 * slope * math.sin(direction))
    if push_first:
        _drive(check, params, 0.0, _ramp(a, 0.5, 0.5 + 0.6 / a), turn_rad_s=rate,
               turn_from_s=1.2 + 0.6 / a, accel_bias=bias, floor_g=g, duration_s=4.0)
    else:
        _drive(check, params, 0.0, _ramp(a, 2.0, 2.0 + 0.6 / a), turn_rad_s=rate,
               turn_from_s=0.5, accel_bias=bias, floor_g=g, duration_s=4.0)


def test_a_failed_self_tests_held_samples_are_forgotten():
    """The held samples are the last self-test's: one that failed (never reaching RUNNING)
    leaves none for the next (review: a failed self-test on a tilted floor mixed into the
    next one's gravity made a false FAULT with the robot at rest)."""
    check, params = _check()
    imu = ImuSample()
    imu.new = True
    imu.accel_m_s2[0] = -0.5                     # a 3° tilt, read in a self-test that failed
    for _ in range(50):
        check.held(imu, 0.0)
    check.forget_held()                          # the next self-test begins
    imu.accel_m_s2[0] = 0.0
    for _ in range(50):
        check.held(imu, 0.0)
    assert check.held_mean() == (0.0, 0.0)
    _drive(check, params, 0.0, lambda t: 0.0, duration_s=2.0)     # at rest: no FAULT
