"""The controller's pure update(state, t) on states the sim backend's HAL read: estimation
from the encoders' joint state only, the wrench from the F/T sensor, allocation to currents;
the HAL's typed errors that the firmware's fault path turns into FAULT."""

from __future__ import annotations

import dataclasses
import math
import types

import pytest

from control import paper_robot
from control.config import ConfigError
from firmware_py.config import ControllerConfig, load_scenario, parse_scenario
from firmware_py.controller import Command, Controller, Mode, Status
from hal.errors import CorruptData, DeviceFault, DeviceTimeout, StaleSample
from hal.registry import create_io


def _setup(options=None, **config):
    """The sim backend with the HAL's calibration applied as the firmware applies it, and a
    controller that never sees the backend."""
    params = paper_robot()
    io = create_io("sim", params, options or {})
    cfg = dataclasses.replace(ControllerConfig(), start_pose=tuple(
        (options or {}).get("start_pose", (0.0, 0.0, 0.0))), **config)
    io.encoders.set_calibration(pivot_zero_counts=cfg.pivot_zero_counts or None)
    io.encoders.set_max_wheel_rate(cfg.max_wheel_rate_rad_s)
    io.ft_sensor.set_calibration(bias=cfg.ft_bias, mount_yaw_rad=cfg.ft_mount_yaw_rad)
    io.configure()
    io.activate()
    return io, Controller(params, cfg)


def _run(io, controller, seconds, period=0.001, each=None):
    """read → update → write, as the firmware's cycle does it (without its fault path)."""
    steps = int(round(seconds / period))
    start = round(io.clock.now() / period)
    rep = None
    for k in range(steps):
        now = io.clock.now()
        command = controller.update(io.read(now), now)
        io.write(command.current_a)
        rep = controller.report
        if each:
            each(rep)
        io.clock.sleep_until((start + k + 1) * period)
    return rep


def _state(n=2):
    from hal.interfaces import AmplifierStatus, CasterJointState, RobotState, WrenchSample
    joints = CasterJointState(n)
    return RobotState(joints, WrenchSample(), AmplifierStatus(n))


def _roll(state, k, increment_rad, period_s=0.001):
    """Cycle ``k``'s joint sample: every wheel turned ``increment_rad`` since the last."""
    joints = state.joints
    joints.timestamp_s = k * period_s
    joints.dt_s = period_s if k else 0.0
    joints.new = True
    joints.sequence = k
    for i in range(len(joints.wheel_increment_rad)):
        joints.wheel_increment_rad[i] = increment_rad if k else 0.0
        joints.wheel_angle_rad[i] += joints.wheel_increment_rad[i]


def test_update_is_pure_it_needs_no_devices():
    """The controller runs on a hand-made state: no HAL, no clock, the same answer twice."""
    params = paper_robot()

    def once():
        ctl = Controller(params, dataclasses.replace(ControllerConfig(), law="path"))
        state = _state()
        wrench = state.wrench
        out = []
        for k in range(200):
            _roll(state, k, 0.01)
            wrench.force_n[0] = 20.0
            command = ctl.update(state, k * 0.001)
            out.append(tuple(command.current_a))
        assert isinstance(command, Command) and command.status is Status.OK
        return out, tuple(ctl.report.pose)
    first, second = once(), once()
    assert first == second
    x = first[1][0]
    assert math.isclose(x, 199 * 0.01 * params.wheel_radius_m, rel_tol=0.02)


def test_non_finite_state_raises_for_the_firmware():
    ctl = Controller(paper_robot(), ControllerConfig())
    state = _state()
    state.joints.pivot_angle_rad[0] = math.nan
    with pytest.raises(CorruptData):
        ctl.update(state, 0.0)


def test_pose_comes_from_odometry_not_from_the_simulator():
    io, ctl = _setup({"person": {"behaviour": "goal", "goal_m": [3.0, 1.0]}})
    _run(io, ctl, 4.0)
    ph = io.truth.physics
    rep = ctl.report
    assert math.dist(rep.pose[:2], (ph.x_m, ph.y_m)) < 0.01       # odometry tracks truth
    # teleport the simulated robot: the counts do not change, so the estimate must not
    ph.x_m += 1.0
    ph.y_m -= 2.0
    before = list(rep.pose)
    _run(io, ctl, 0.002)
    assert math.dist(rep.pose[:2], before[:2]) < 0.01


def test_counter_wrap_does_not_disturb_odometry():
    io, ctl = _setup({"encoders": {"counter_bits": 12, "wheel_counts_per_rev": 4096,
                                   "pivot_counts_per_rev": 4096}})
    _run(io, ctl, 6.0)
    ph = io.truth.physics
    assert ph.x_m > 2.0                                   # ~3 m: many wraps of 4096
    assert math.dist(ctl.report.pose[:2], (ph.x_m, ph.y_m)) < 0.02


def test_pivot_zero_offset_is_applied():
    io, ctl = _setup({"encoders": {"pivot_zero_counts": [1234, -77]}},
                     pivot_zero_counts=(1234, -77))
    _run(io, ctl, 1.0)
    for est, true in zip(ctl.report.pivot_angle_rad, io.truth.physics.pivot_angle_rad, strict=True):
        assert est == pytest.approx(math.remainder(true, 2 * math.pi), abs=1e-3)


def test_human_wrench_from_a_yawed_biased_sensor():
    bias = (1.0, -2.0, 0.0, 0.0, 0.0, 0.3)
    io, ctl = _setup({"ft": {"mount_yaw_deg": 30.0, "bias": list(bias), "noise_force_n": 1e-6,
                             "noise_torque_nm": 1e-7}, "handle_m": [-0.3, 0.1]},
                     ft_mount_yaw_rad=math.radians(30.0), ft_bias=bias, handle_m=(-0.3, 0.1))
    _run(io, ctl, 1.5)
    fx, fy, mz = io.truth.person_wrench
    rep = ctl.report
    # the sample is up to one sensor period old while the person's force keeps changing
    assert rep.human_force_n == pytest.approx(fx, abs=0.05)
    wx, wy = paper_robot().rigid_wheel_m
    assert rep.human_moment_nm == pytest.approx((-0.3 - wx) * fy - (0.1 - wy) * fx + mz, abs=0.05)
    assert abs(fx) > 5.0                  # a real push, so a 30° mounting error would show


def test_currents_follow_the_allocation_and_brakes_disabled_means_zero():
    io, ctl = _setup(law="path")
    _run(io, ctl, 3.0)
    rep = ctl.report
    torques = ctl.command_stage.allocator.result.command_torque_nm
    for cmd, i in zip(torques, rep.current_a, strict=True):
        assert i == pytest.approx(ctl.curve.current_from_torque(cmd))
    assert io.truth.amp_setpoint_a == rep.current_a
    io2, ctl2 = _setup(law="path", brakes_enabled=False)
    _run(io2, ctl2, 3.0)
    assert io2.truth.amp_setpoint_a == [0.0, 0.0]


@pytest.mark.parametrize("faults, error", [
    ({"ft_dropout": [[1.0, 5.0]]}, StaleSample),
    ({"encoder_dropout": [[1.0, 5.0]]}, DeviceTimeout),
    ({"ft_nan": [[1.0, 5.0]]}, CorruptData),
    ({"amplifier_fault": [[1.0, 5.0]]}, DeviceFault),
    ({"encoder_glitches": [[1.0, 0, 3000]]}, CorruptData),
])
def test_the_hal_read_raises_each_fault_typed(faults, error):
    """Detected by the one shared read, within the sensor's age limit (+ a cycle)."""
    io, ctl = _setup({"faults": faults})
    with pytest.raises(error):
        _run(io, ctl, 1.5)
    assert io.clock.now() - 1.0 <= 0.0075


def test_reset_resumes_without_a_jump():
    io, ctl = _setup({"faults": {"ft_dropout": [[1.0, 1.2]]}})
    with pytest.raises(StaleSample):
        _run(io, ctl, 1.5)
    io.clock.sleep_until(1.3)
    pose = list(ctl.report.pose)
    io.encoders.deactivate()
    io.encoders.activate()              # the next sample is the encoders' new reference
    ctl.reset(tuple(pose))
    _run(io, ctl, 0.01)
    assert ctl.report.mode is Mode.RUNNING
    assert math.dist(ctl.report.pose[:2], pose[:2]) < 0.02


def test_stop_rule_latches_and_holds():
    sc = load_scenario("avoid_dead_ahead")
    io = create_io("sim", sc.params, sc.backend_options)
    io.configure()
    io.activate()
    ctl = Controller(sc.params, sc.controller)
    _run(io, ctl, 12.0)
    assert ctl.report.mode is Mode.STOP_RULE
    assert not io.truth.collided
    assert abs(io.truth.physics.speed_m_s) < 0.01
    top = ctl.curve.current_from_torque(sc.params.brake_max_torque_nm)
    assert io.truth.amp_setpoint_a == [top, top]


def test_scenario_validation_names_fields():
    base = {"scenario": {"name": "x", "duration_s": 1.0, "law": "path"}}
    parse_scenario(base)
    cases = [
        ({"scenario": {"name": "x", "duration_s": -1.0}}, "scenario.duration_s"),
        ({"scenario": {"name": "x", "duration_s": 1.0, "law": "fly"}}, "scenario.law"),
        ({**base, "controller": {"path": {"kp_n_per_m": "high"}}}, "controller.path.kp_n_per_m"),
        ({**base, "controller": {"rate_hz": 1.0}}, "controller.rate_hz"),
        ({**base, "world": {"obstacles": [[1, 2]]}}, "world.obstacles[0]"),
        ({**base, "robot": {"wheel_radius_m": 1}}, "robot.brake_max_torque_nm"),
        ({**base, "extra": {}}, "extra"),
        ({**base, "sim": {"person": {"max_force_n": -1}}}, "sim.person.max_force_n"),
    ]
    for document, field in cases:
        with pytest.raises(ConfigError) as info:
            parse_scenario(document)
        assert info.value.field == field, document


# ------------------------------------------------- the stop rule's true geometry (#12)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=300, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi), st.floats(0.1, 2.0),
       st.floats(-math.pi, math.pi), st.floats(-3.0, 3.0))
def test_braking_capacity_is_the_brakes_net_force_against_the_travel(phi0, phi1, speed,
                                                                       direction, wz):
    """Independently: each brake at τ_max pushes against its wheel's rolling (the wheel's
    rate from the exact inverse kinematics) along its heading; the net of those forces
    against the travel, never negative and never more than all brakes aligned."""
    from control import caster_rates_from_twist, paper_robot
    from control.laws import braking_capacity_n
    p = paper_robot()
    twist = (speed * math.cos(direction), speed * math.sin(direction), wz)
    wheel, pivot = [0.0, 0.0], [0.0, 0.0]
    caster_rates_from_twist(p, twist, [phi0, phi1], wheel, pivot)
    f = p.brake_max_torque_nm / p.wheel_radius_m
    fx = fy = 0.0
    for phi, w in zip((phi0, phi1), wheel, strict=True):
        sign = (w > 0) - (w < 0)
        fx -= sign * f * math.cos(phi)
        fy -= sign * f * math.sin(phi)
    against = -(fx * twist[0] + fy * twist[1]) / speed
    got = braking_capacity_n(p, [phi0, phi1], twist)
    assert 0.0 <= got <= 2 * f + 1e-9
    assert got == pytest.approx(min(max(against, 0.0), 2 * f), abs=1e-9)


def test_a_spin_adds_no_stopping_force():
    """Spinning on the spot while creeping forward (the review's case): the brakes' forces
    make a moment, not a force against the travel; the old power-over-speed form claimed
    266.7 N of the 80 N there are."""
    from control import paper_robot
    from control.laws import braking_capacity_n
    got = braking_capacity_n(paper_robot(), [0.0, 0.0], (0.06, 0.0, 1.0))
    assert got <= 80.0 + 1e-9


def test_braking_capacity_at_the_issue_angles():
    from control import paper_robot
    from control.laws import braking_capacity_n, stopping_distance
    p = paper_robot()
    aligned = 2 * p.brake_max_torque_nm / p.wheel_radius_m
    got = {deg: braking_capacity_n(p, [math.radians(deg)] * 2, (0.5, 0.0, 0.0))
           for deg in (0, 30, 60)}
    assert got[0] == pytest.approx(aligned) == pytest.approx(80.0)
    assert got[30] == pytest.approx(80.0 * math.cos(math.radians(30)))      # 69.3 N
    assert got[60] == pytest.approx(40.0)
    d = {deg: stopping_distance(0.5, 60.0, c, p.mass_kg, 0.15) for deg, c in got.items()}
    assert d[0] < d[30] < d[60]
    assert d[0] == pytest.approx(0.263, abs=1e-3) and d[30] == pytest.approx(0.479, abs=1e-3)


@pytest.mark.parametrize("deg", [0.0, 30.0, 60.0])
def test_the_stop_rule_brakes_earlier_with_the_casters_at_an_angle(deg):
    """Approaching at 0.5 m/s against a 60 N push: with the casters at 30° or 60° the
    brakes hold less against the travel, so the rule fires farther out."""
    from control import paper_robot
    from control.estimation import LoadEstimator
    from control.laws import braking_capacity_n, stopping_distance
    from firmware_py.config import AvoidLawConfig, ControllerConfig
    from firmware_py.controller import ControllerReport, StopRule
    p = paper_robot()
    cfg = ControllerConfig(obstacles=((3.0, 0.0, 0.3),), footprint_m=(-0.1, 0.6, -0.3, 0.3),
                           avoid=AvoidLawConfig(stop_rule=True, stop_clearance_m=0.05,
                                                capacity_factor=1.0))
    rule = StopRule(p, cfg)
    est = types.SimpleNamespace(pose=[0.0, 0.0, 0.0], pivot_angle_rad=[math.radians(deg)] * 2,
                                twist=[0.5, 0.0, 0.0], human_force_n=60.0)
    report = ControllerReport(2)
    # a robot known to carry nothing (no load allowed: the estimate is the robot's mass)
    load = LoadEstimator(p.mass_kg, 0.0)
    fired_at = None
    for k in range(4000):
        t = k * 0.001
        est.pose[0] = 0.5 * t
        if rule.update(est, load, t, report):
            fired_at = report.clearance_m
            break
    capacity = braking_capacity_n(p, est.pivot_angle_rad, est.twist)
    expected = 0.05 + stopping_distance(0.5, 60.0, capacity, p.mass_kg, cfg.avoid.brake_lag_s)
    assert fired_at == pytest.approx(expected, abs=0.002)


def _fire_distance(load, capacity_factor=0.8, push=40.0, speed=0.5):
    """Where the stop rule fires approaching an obstacle dead ahead at ``speed``."""
    from control import paper_robot
    from firmware_py.config import AvoidLawConfig, ControllerConfig
    from firmware_py.controller import ControllerReport, StopRule
    p = paper_robot()
    cfg = ControllerConfig(obstacles=((3.0, 0.0, 0.3),), footprint_m=(-0.1, 0.6, -0.3, 0.3),
                           avoid=AvoidLawConfig(stop_clearance_m=0.05,
                                                capacity_factor=capacity_factor))
    rule = StopRule(p, cfg)
    est = types.SimpleNamespace(pose=[0.0, 0.0, 0.0], pivot_angle_rad=[0.0, 0.0],
                                twist=[speed, 0.0, 0.0], human_force_n=push)
    report = ControllerReport(2)
    for k in range(6000):
        t = k * 0.001
        est.pose[0] = speed * t
        if rule.update(est, load, t, report):
            return report.clearance_m, rule, p, cfg
    raise AssertionError("the stop rule never fired")


def test_the_stop_rule_assumes_the_rated_load_until_the_estimate_has_seen_otherwise():
    """Prior: (F_brakes·0.8 − F_push)/m_max with m_max = robot + 40 kg; a robot known to be
    bare fires closer; a disturbance pushing along the travel (downhill) fires farther."""
    from control.estimation import LoadEstimator
    from control.laws import braking_capacity_n, braking_distance
    prior, rule, p, cfg = _fire_distance(LoadEstimator(30.0, 40.0))
    capacity = braking_capacity_n(p, [0.0, 0.0], [0.5, 0.0, 0.0])
    expected = 0.05 + braking_distance(0.5, (0.8 * capacity - 40.0) / 70.0,
                                       cfg.avoid.brake_lag_s)
    assert prior == pytest.approx(expected, abs=0.002)
    assert rule.deceleration_m_s2 == pytest.approx((0.8 * capacity - 40.0) / 70.0)
    bare, *_ = _fire_distance(LoadEstimator(30.0, 0.0))
    assert bare < prior - 0.05
    downhill = LoadEstimator(30.0, 0.0)
    downhill.theta[1] = 0.5                       # 15 N along +x on the bare robot
    downhill._publish()
    slope, *_ = _fire_distance(downhill)
    assert slope > bare + 0.05
    # a disturbance against the travel (uphill, drag) is not counted on
    uphill = LoadEstimator(30.0, 0.0)
    uphill.theta[1] = -0.5
    uphill._publish()
    assert _fire_distance(uphill)[0] == pytest.approx(bare, abs=0.002)


def test_the_stop_rule_counts_on_only_its_share_of_the_brakes():
    from control.estimation import LoadEstimator
    full, *_ = _fire_distance(LoadEstimator(30.0, 0.0), capacity_factor=1.0)
    share, *_ = _fire_distance(LoadEstimator(30.0, 0.0), capacity_factor=0.8)
    assert share > full + 0.02


def _moving_controller(speed_m_s, force_n, **config):
    """A controller with no law fed a robot rolling straight at ``speed_m_s`` (casters
    aligned) with the person's force ``force_n`` along x; returns its report."""
    params = paper_robot()
    # hands-off off: a person's force of 0 N would brake through it, not through the rule
    # under test
    config = {"hands_off_force_n": 0.0} | config
    ctl = Controller(params, dataclasses.replace(ControllerConfig(), law="none", **config))
    state = _state()
    step = speed_m_s * 0.001 / params.wheel_radius_m
    for k in range(100):
        _roll(state, k, step)
        state.wrench.force_n[0] = force_n
        ctl.update(state, k * 0.001)
    return ctl.report


def test_the_brakes_help_a_person_holding_the_robot_back():
    rep = _moving_controller(0.5, -30.0)
    assert rep.desired_force_n == pytest.approx(-30.0, rel=1e-6)
    assert rep.mode is Mode.RUNNING and rep.motion_signs == [1, 1]
    # 30 N across two aligned brakes: 15 N each, 0.75 N·m opposing the rolling
    assert rep.brake_torque_nm == pytest.approx([-0.75, -0.75], abs=0.05)
    assert all(c > 0.0 for c in rep.current_a)
    assert all(c == 0.0 for c in _moving_controller(0.5, 30.0).current_a)
    assert _moving_controller(0.5, -30.0, brake_assist=2.0).desired_force_n == \
        pytest.approx(-60.0, rel=1e-6)
    assert _moving_controller(0.5, -30.0, brake_assist=0.0).desired_force_n == 0.0
    # pushing along the travel asks for nothing, nor does a robot too slow to tell
    assert _moving_controller(0.5, 30.0).desired_force_n == 0.0
    assert _moving_controller(0.03, -30.0).desired_force_n == 0.0
    # rolling backwards, a push forwards is holding it back
    assert _moving_controller(-0.5, 30.0).desired_force_n == pytest.approx(30.0, rel=1e-6)


def test_a_runaway_is_braked_beyond_the_speed_limit():
    rep = _moving_controller(1.5, 0.0)
    assert rep.mode is Mode.RUNNING
    assert rep.desired_force_n == pytest.approx(-200.0 * (1.5 - 1.2), rel=1e-3)
    assert _moving_controller(-1.5, 0.0).desired_force_n == pytest.approx(60.0, rel=1e-3)
    assert _moving_controller(1.1, 0.0).desired_force_n == 0.0
    assert all(c > 0.0 for c in rep.current_a)


def test_a_wheel_braked_to_a_stop_is_at_rest_when_it_stops_not_half_a_window_later():
    """40 rad/s² from 2 rad/s: the window's mean rate still reads ~0.2 rad/s when the wheel
    has stopped; the rate the brakes are classified by has reached the rest band by then."""
    from firmware_py.controller import Estimator
    params = paper_robot()
    est = Estimator(params, ControllerConfig())
    state = _state()
    joints = state.joints
    rate, angle = 2.0, 0.0
    stop_k = None
    for k in range(200):
        joints.timestamp_s = k * 0.001
        joints.dt_s = 0.001 if k else 0.0
        joints.new = True
        joints.sequence = k
        new_rate = max(rate - 40.0 * 0.001, 0.0) if k else rate
        step = 0.5 * (rate + new_rate) * 0.001 if k else 0.0
        rate = new_rate
        angle += step
        for i in range(2):
            joints.wheel_increment_rad[i] = step
            joints.wheel_angle_rad[i] = angle
        est.update(state)
        if rate == 0.0 and stop_k is None:
            stop_k = k
            assert est.wheel_rate_rad_s[0] > 0.15           # the window lags …
            assert est.wheel_rate_sure_rad_s[0] < 0.1       # … the classifying rate does not
        # never of the other sign than the window's rate, never farther from zero
        w, sure = est.wheel_rate_rad_s[0], est.wheel_rate_sure_rad_s[0]
        assert sure * w >= 0.0 and abs(sure) <= abs(w)
        if 20 <= k < 40:
            # still 1.2–2 rad/s: the classifying rate follows the wheel, not zero
            assert sure == pytest.approx(rate, abs=0.15)
    assert stop_k is not None


@pytest.mark.parametrize("window", [1, 4, 7, 10])
def test_at_a_steady_rate_the_classifying_rate_is_the_rate(window):
    from firmware_py.controller import Estimator
    params = paper_robot()
    est = Estimator(params, ControllerConfig(rate_window=window))
    state = _state()
    for k in range(60):
        _roll(state, k, 0.0015)                      # 1.5 rad/s
        est.update(state)
    assert est.wheel_rate_rad_s[0] == pytest.approx(1.5, rel=1e-6)
    assert est.wheel_rate_sure_rad_s[0] == pytest.approx(1.5, rel=1e-6)
    # a sample that did not come (not new) changes nothing
    state.joints.new = False
    est.update(state)
    assert est.wheel_rate_sure_rad_s[0] == pytest.approx(1.5, rel=1e-6)
