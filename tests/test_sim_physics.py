"""The simulated robot: physics checked against first principles and against the control
core's independent kinematics, brakes as powder brakes, sensors as sensors."""

from __future__ import annotations

import math
import statistics

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import finite
from control import caster_rates_from_twist, paper_robot
from hal.registry import create_io
from hal.sim.physics import BrakeTruth, RobotPhysics


def _brakes(**changes) -> BrakeTruth:
    base = dict(residual_torque_nm=0.04, gain_nm_per_a=3.92, max_torque_nm=2.0,
                current_lag_s=0.005, torque_lag_s=0.03, hysteresis_nm=0.0, rest_band_rad_s=0.005)
    base.update(changes)
    return BrakeTruth(**base)


def _push(ph: RobotPhysics, seconds: float, force: float, currents=(0.0, 0.0), moment=0.0,
          dt=0.0005, each=None):
    for _ in range(int(round(seconds / dt))):
        ph.step(dt, currents, force, 0.0, moment, -0.3, 0.0)
        if each:
            each(ph)


@settings(max_examples=60)
@given(st.lists(st.floats(0.0, 0.5, **finite), min_size=2, max_size=2),
       st.floats(-40.0, 40.0, **finite), st.floats(-3.0, 3.0, **finite),
       st.floats(-1.0, 1.0, **finite))
def test_brakes_only_ever_resist(currents, force, moment, start_speed):
    """Whatever the currents and the push: the true brake torque opposes each wheel's
    rotation (eq. 7 holds physically), never exceeds τ_max, and the brakes only take energy."""
    ph = RobotPhysics(paper_robot(), _brakes())
    ph.speed_m_s = start_speed

    def check(p):
        for tau, _omega in zip(p.brake_torque_nm, p.wheel_rate_rad_s, strict=True):
            assert abs(tau) <= 2.0 + 1e-12
    _push(ph, 0.5, force, currents, moment, each=check)
    for _ in range(2):
        # the torque of the last step was computed at the step's start rate; sign check there
        assert ph.work_j >= -1e-9
    # torque sign against the rate at which it was evaluated
    ph2 = RobotPhysics(paper_robot(), _brakes())
    ph2.speed_m_s = start_speed
    for _ in range(200):
        rates = list(ph2.wheel_rate_rad_s)
        ph2.step(0.0005, currents, force, 0.0, moment, -0.3, 0.0)
        for tau, omega in zip(ph2.brake_torque_nm, rates, strict=True):
            assert tau * omega <= 1e-15


def test_sim_kinematics_agree_with_the_control_core():
    """Two independent implementations: the simulator's caster rates for its true twist equal
    the control core's inverse kinematics (rolling without slip, eq. 1–6 corrected)."""
    params = paper_robot()
    ph = RobotPhysics(params, _brakes(), pivot_angles_rad=(0.4, -0.3))
    ph.speed_m_s = 0.6
    ph.turn_rate_rad_s = 0.5
    for _ in range(40):
        phis = list(ph.pivot_angle_rad)
        ph.step(0.0005, (0.05, 0.2), 10.0, 0.0, 1.0, -0.3, 0.0)
        twist = ph.origin_velocity()
        wheel, pivot = [0.0, 0.0], [0.0, 0.0]
        caster_rates_from_twist(params, twist, list(ph.pivot_angle_rad), wheel, pivot)
        assert wheel == pytest.approx(ph.wheel_rate_rad_s, rel=1e-9, abs=1e-12)
        # the pivot moved by its rate over the step (explicit integration, first order)
        caster_rates_from_twist(params, twist, phis, wheel, pivot)
        for i in range(2):
            assert ph.pivot_angle_rad[i] - phis[i] == pytest.approx(pivot[i] * 0.0005, rel=1e-9)


def test_trailing_casters_align_with_the_motion():
    ph = RobotPhysics(paper_robot(), _brakes(), pivot_angles_rad=(math.pi / 2, -2.0))
    ph.speed_m_s = 0.5
    _push(ph, 3.0, 5.0)
    for phi in ph.pivot_angle_rad:
        assert math.remainder(phi, 2 * math.pi) == pytest.approx(0.0, abs=math.radians(1.0))


def test_rigid_wheel_never_slips_sideways():
    params = paper_robot()
    ph = RobotPhysics(params, _brakes(), pivot_angles_rad=(0.3, 0.2))
    ph.speed_m_s = 0.5
    ph.turn_rate_rad_s = 0.4
    for _ in range(400):
        before = ph.point_world(*params.rigid_wheel_m)
        heading = ph.heading_rad
        ph.step(0.0005, (0.3, 0.0), 20.0, 0.0, 0.0, -0.3, 0.0)
        after = ph.point_world(*params.rigid_wheel_m)
        dx, dy = after[0] - before[0], after[1] - before[1]
        # displacement along the mean heading over the step, nothing across it
        mean = 0.5 * (heading + ph.heading_rad)
        assert abs(-math.sin(mean) * dx + math.cos(mean) * dy) < 1e-9


def test_free_rolling_keeps_its_momentum():
    """No brakes (zero residual), no damping, no push: speed and turn rate are constant."""
    t = paper_robot().to_table()
    t.update(damping_n_s_per_m=0.0, damping_n_m_s_per_rad=0.0)
    from control import RobotParameters
    ph = RobotPhysics(RobotParameters.from_table(t), _brakes(residual_torque_nm=0.0))
    ph.speed_m_s = 0.7
    ph.turn_rate_rad_s = 0.2
    _push(ph, 2.0, 0.0)
    assert ph.speed_m_s == pytest.approx(0.7, abs=1e-12)
    assert ph.turn_rate_rad_s == pytest.approx(0.2, abs=1e-12)


def test_brake_torque_lags_the_current():
    """Current step at t = 0: torque reaches 63 % of its rise after about the two lags."""
    ph = RobotPhysics(paper_robot(), _brakes(current_lag_s=0.005, torque_lag_s=0.03))
    ph.speed_m_s = 0.5
    dt = 0.0005
    times, torque = [], []
    for k in range(400):
        ph.step(dt, (0.5, 0.5), 60.0, 0.0, 0.0, -0.3, 0.0)
        times.append((k + 1) * dt)
        torque.append(ph.torque_magnitude_nm[0])
    target = 0.04 + 0.63 * (2.0 - 0.04)
    t63 = next(t for t, q in zip(times, torque, strict=True) if q >= target)
    assert 0.030 <= t63 <= 0.040          # two first-order lags in series: ≈ 0.035 s
    assert torque[-1] == pytest.approx(2.0, rel=2e-3)


def test_residual_torque_saturation_and_hysteresis():
    ph = RobotPhysics(paper_robot(),
                      _brakes(torque_lag_s=0.0, current_lag_s=0.0, hysteresis_nm=0.2))
    ph.speed_m_s = 0.5
    ph.step(0.0005, (0.0, 5.0), 40.0, 0.0, 0.0, -0.3, 0.0)
    assert ph.torque_magnitude_nm[0] == pytest.approx(0.04)          # residual at 0 A
    assert ph.torque_magnitude_nm[1] == pytest.approx(2.0 - 0.1)     # saturated, less play
    rising = []
    for c in (0.1, 0.2, 0.3):
        ph.step(0.0005, (c, 0.0), 40.0, 0.0, 0.0, -0.3, 0.0)
        rising.append(ph.torque_magnitude_nm[0])
    falling = []
    for c in (0.3, 0.2, 0.1):
        ph.step(0.0005, (c, 0.0), 40.0, 0.0, 0.0, -0.3, 0.0)
        falling.append(ph.torque_magnitude_nm[0])
    assert falling[1] - rising[1] == pytest.approx(0.2, abs=1e-9)    # the two branches


def test_brakes_hold_the_robot_still():
    """At rest with both brakes at τ_max, a 40 N push (below their 80 N) moves it < 1 mm."""
    ph = RobotPhysics(paper_robot(), _brakes(current_lag_s=0.0, torque_lag_s=0.0))
    _push(ph, 5.0, 40.0, currents=(0.5, 0.5))
    assert abs(ph.x_m) < 1e-3
    assert abs(ph.speed_m_s) < 1e-3


def test_encoders_quantise_and_wrap():
    io = create_io("sim", paper_robot(), {"encoders": {"counter_bits": 12,
                                                         "wheel_counts_per_rev": 4096},
                                          "start_pivot_deg": [0.0, 0.0]})
    io.configure()
    io.activate()
    io.brakes.write([0.0, 0.0])                  # activation leaves the safe hold on
    world = io.truth
    world.physics.speed_m_s = 1.0                 # free-rolls ~ 1 m: ~3 wheel turns
    seen = []
    for k in range(1, 1001):
        io.clock.sleep_until(k * 0.001)
        io.encoders.read(io.clock.now())
        seen.append(io.encoders.sample.wheel_counts[0])      # the backend's raw counts
    assert max(seen) < 4096 and min(seen) >= 0
    assert any(b < a for a, b in zip(seen, seen[1:], strict=False))             # it wrapped
    angle = world.physics.wheel_angle_rad[0]
    assert seen[-1] == math.floor(angle / (2 * math.pi) * 4096) % 4096


def test_ft_sensor_rate_mounting_bias_and_noise():
    io = create_io("sim", paper_robot(), {
        "ft": {"rate_hz": 500.0, "mount_yaw_deg": 90.0, "bias": [1.0, -2.0, 0.5, 0, 0, 0.1],
               "noise_force_n": 0.2},
        "person": {"start_delay_s": 0.0, "ramp_s": 0.0}, "seed": 7})
    io.configure()
    io.activate()
    samples = []
    for k in range(1, 2001):
        io.clock.sleep_until(k * 0.001)
        s = io.ft_sensor.read(io.clock.now())
        samples.append((s.sequence, s.force_n[0], s.force_n[1], s.torque_nm[2]))
    assert samples[-1][0] - samples[0][0] == pytest.approx(999, abs=1)     # 500 Hz over 2 s
    fx_true = io.truth.person_wrench[0]
    # sensor yawed +90°: the robot's x force appears on the sensor's −y axis
    ys = [s[2] for s in samples[-200:]]
    assert statistics.mean(ys) == pytest.approx(-fx_true - 2.0, abs=0.1)
    assert statistics.stdev(s[1] for s in samples[-200:]) == pytest.approx(0.2, rel=0.25)


def test_same_seed_same_run_different_seed_different_noise():
    def run(seed):
        io = create_io("sim", paper_robot(), {"seed": seed, "ft": {"noise_force_n": 0.3}})
        io.configure()
        io.activate()
        out = []
        for k in range(1, 101):
            io.clock.sleep_until(k * 0.001)
            out.append(io.ft_sensor.read(io.clock.now()).force_n[0])
        return out
    assert run(3) == run(3)
    assert run(3) != run(4)


def test_the_noise_stream_is_seeded_standard_normal_and_makes_no_arrays():
    import tracemalloc

    import numpy as np

    from hal.sim.noise import NormalStream
    a, b, c = NormalStream("ft-1", block=64), NormalStream("ft-1", block=64), \
        NormalStream("ft-2", block=64)
    first = [a.draw() for _ in range(1000)]            # across 15 refills
    assert first == [b.draw() for _ in range(1000)]
    assert first != [c.draw() for _ in range(1000)]
    assert all(isinstance(v, float) for v in first)
    many = np.array([a.draw() for _ in range(20000)])
    assert abs(many.mean()) < 0.03 and abs(many.std() - 1.0) < 0.03
    tracemalloc.start()
    try:
        before = tracemalloc.take_snapshot()
        for _ in range(5000):
            a.draw()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    domain = tracemalloc.DomainFilter(True, np.lib.tracemalloc_domain)
    diff = after.filter_traces([domain]).compare_to(before.filter_traces([domain]), "filename")
    assert sum(d.count_diff for d in diff) == 0


def test_the_slope_and_the_full_brakes_as_the_truth_reports_them():
    from hal.sim.physics import Floor
    p = paper_robot()
    brake = BrakeTruth(0.05, 2.0 / p.brake_rated_current_a * 0.85, 2.0, 0.0, 0.0, 0.0, 0.005)
    ph = RobotPhysics(p, brake, (0.0, 0.0, 0.0), (0.0, math.radians(60.0)),
                      Floor(slope_rad=math.radians(5.0), downhill_rad=0.0, friction=5.0))
    g = p.mass_kg * 9.80665 * math.sin(math.radians(5.0))
    assert ph.gravity_force_n() == pytest.approx(g)
    ph.heading_rad = math.radians(90.0)
    assert ph.gravity_force_n() == pytest.approx(0.0, abs=1e-9)
    # each brake at its rated current with 85 % of the nominal gain, the second at 60°
    torque = 0.05 + 0.85 * 2.0
    assert ph.full_brake_force_n() == pytest.approx(torque / p.wheel_radius_m * 1.5)


@settings(max_examples=200, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi),
       st.lists(st.tuples(st.floats(-4, 4), st.floats(-4, 4), st.floats(0.05, 0.5)),
                max_size=6))
def test_the_simulators_clearance_agrees_with_the_controllers(x, y, heading, obstacles):
    """Two implementations, one in the simulator and one in the control core: the same
    distance from the footprint to the nearest obstacle (negative inside)."""
    from control.laws import footprint_clearance
    from hal.sim.physics import nearest_clearance
    ph = RobotPhysics(paper_robot(), BrakeTruth(0.05, 3.9, 2.0, 0.0, 0.0, 0.0, 0.005),
                      (x, y, heading))
    footprint = (-0.1, 0.6, -0.3, 0.3)
    sim = nearest_clearance(ph, footprint, obstacles)
    ctl = footprint_clearance((ph.x_m, ph.y_m, ph.heading_rad), footprint, obstacles)
    assert sim == pytest.approx(ctl, abs=1e-9) or (sim == ctl == math.inf)


def test_a_clock_step_that_takes_no_physics_step_samples_no_new_encoder_reading():
    """Advancing the world to where it already is (or within 1e-12 s of it) takes no step and
    draws no new edge jitter: a second reading at the same instant would be a count jump in
    0 ms to the encoder check (an avoid sweep run once faulted so)."""
    from control.parameters import paper_robot
    from hal.sim.backend import SimWorld, parse_options
    params = paper_robot()
    world = SimWorld(params, parse_options(params, {"encoders": {"noise_counts": 1.0}}))
    world.advance_to(0.010)
    sequence, counts = world.encoder_sequence, [world.encoder_counts(i) for i in range(2)]
    for t in (0.010, world.time_s + 1e-13, 0.005):
        world.advance_to(t)
        assert world.encoder_sequence == sequence
        assert [world.encoder_counts(i) for i in range(2)] == counts
    world.advance_to(0.011)
    assert world.encoder_sequence == sequence + 1


def test_only_the_loops_thread_moves_the_simulated_world_in_real_time():
    """In real time a clock read ahead of the world lets the world catch up, but only on the
    loop's own thread: the live status or the log writer reading the clock from theirs
    must not run the physics and the node's frames concurrently with the loop (the
    real-time runs' "frame out of order" FAULTs, issue #23)."""
    import threading

    from control import paper_robot
    from hal.registry import create_io
    io = create_io("sim", paper_robot(), {"realtime": True, "wall_clock": "virtual"})
    try:
        clock, world = io.clock, io.truth
        clock.sleep_until(0.01)                       # the loop's thread: this one
        before = world.time_s
        clock.real.freeze(0.05)                       # the wall moves on, the host frozen
        seen = []
        other = threading.Thread(target=lambda: seen.append(clock.now()))
        other.start()
        other.join()
        assert seen[0] > before + 0.04 and world.time_s == before    # read, not stepped
        clock.now()                                   # the loop's own read catches up
        assert world.time_s > before + 0.04
    finally:
        io.shutdown()
