"""HAL: backend registry, lifecycle, read/write checks and the error tree (sim backend)."""

from __future__ import annotations

import math

import pytest

from control import paper_robot
from control.config import ConfigError
from hal.errors import (
    CorruptData,
    DeviceFault,
    DeviceTimeout,
    HalError,
    LifecycleError,
    StaleSample,
)
from hal.interfaces import LifecycleState
from hal.registry import available_backends, create_io


def _io(**options):
    return create_io("sim", paper_robot(), options)


def test_backend_chosen_by_name():
    assert "sim" in available_backends()
    io = _io()
    assert io.backend == "sim"
    with pytest.raises(ConfigError, match="unknown backend; known: can, can-sim, sim, sysfs"):
        create_io("vcan0", paper_robot(), {})


def test_error_tree():
    for cls in (LifecycleError, DeviceTimeout, StaleSample, CorruptData, DeviceFault):
        assert issubclass(cls, HalError)
    # a bad setting is not a device failure: the loop's HalError handling must not take it
    assert not issubclass(ConfigError, HalError)


def test_lifecycle_states_and_guards():
    io = _io()
    enc = io.encoders
    assert enc.state is LifecycleState.UNCONFIGURED
    with pytest.raises(LifecycleError, match="not allowed in state unconfigured"):
        enc.read(0.0)
    with pytest.raises(LifecycleError):
        enc.activate()
    io.configure()
    assert all(d.state is LifecycleState.INACTIVE for d in io.devices)
    # INACTIVE: the amplifiers hold the safe current, setpoints are refused
    assert io.truth.amp_setpoint_a == [io.brakes.limits.safe_current_a] * 2
    with pytest.raises(LifecycleError):
        io.brakes.write([0.0, 0.0])
    io.activate()
    io.brakes.write([0.1, 0.2])
    assert io.truth.amp_setpoint_a == [0.1, 0.2]
    io.deactivate()
    assert io.truth.amp_setpoint_a == [io.brakes.limits.safe_current_a] * 2
    io.shutdown()
    io.shutdown()
    assert all(d.state is LifecycleState.FINALIZED for d in io.devices)


def test_on_error_holds_the_brakes():
    io = _io()
    io.configure()
    io.activate()
    io.brakes.write([0.0, 0.0])
    io.brakes.on_error(DeviceTimeout("encoders", "gone"))
    assert io.brakes.state is LifecycleState.ERROR
    assert io.truth.amp_setpoint_a == [io.brakes.limits.safe_current_a] * 2
    assert isinstance(io.brakes.last_error, DeviceTimeout)
    io.brakes.configure()                 # leaving ERROR takes configure again
    assert io.brakes.state is LifecycleState.INACTIVE


def test_write_clamps_and_rejects_non_finite():
    io = _io()
    io.configure()
    io.activate()
    io.brakes.write([-1.0, 99.0])
    assert io.truth.amp_setpoint_a == [0.0, io.brakes.limits.max_current_a]
    with pytest.raises(CorruptData, match="non-finite current setpoint"):
        io.brakes.write([0.1, math.nan])
    assert io.truth.amp_setpoint_a == [io.brakes.limits.safe_current_a] * 2


def test_reads_fill_preallocated_samples():
    io = _io()
    io.configure()
    io.activate()
    s1 = io.encoders.read(io.clock.now())
    io.clock.sleep_until(0.001)
    s2 = io.encoders.read(io.clock.now())
    assert s1 is s2 is io.encoders.joints
    assert s2.sequence == 2 and s2.timestamp_s == pytest.approx(0.001)
    assert s2.new and s2.dt_s == pytest.approx(0.001)
    s3 = io.encoders.read(io.clock.now())           # the same sample again: not new
    assert s3.sequence == 2 and not s3.new and s3.dt_s == 0.0
    assert s3.wheel_increment_rad == [0.0, 0.0]
    w = io.ft_sensor.read(io.clock.now())
    assert w is io.ft_sensor.sample and w.status == 0


def test_sim_clock_runs_the_world_faster_than_real_time(monkeypatch):
    """Simulated time never waits on the wall clock: 2 s of world without one sleep or one
    read of the host's clock (how fast that is, is the machine's business: make bench)."""
    import time

    def no_wall(*args):
        raise AssertionError("the simulated clock touched the wall clock")
    io = _io()
    for name in ("sleep", "monotonic", "perf_counter", "time"):
        monkeypatch.setattr(time, name, no_wall)
    io.clock.sleep_until(2.0)
    assert io.clock.now() == pytest.approx(2.0)
    io.clock.sleep_until(1.0)             # in the past: returns at once
    assert io.clock.now() == pytest.approx(2.0)
    monkeypatch.undo()
    assert io.truth.time_s == pytest.approx(2.0)


@pytest.mark.parametrize("faults, role, error", [
    ({"encoder_dropout": [[0.01, 0.05]]}, "encoders", DeviceTimeout),
    ({"ft_dropout": [[0.01, 0.05]]}, "ft_sensor", StaleSample),
    ({"ft_nan": [[0.01, 0.05]]}, "ft_sensor", CorruptData),
    ({"amplifier_fault": [[0.01, 0.05]]}, "brakes", DeviceFault),
    ({"latency_s": 0.02}, "ft_sensor", StaleSample),
])
def test_fault_knobs_raise_typed_errors(faults, role, error):
    io = _io(faults=faults)
    io.configure()
    io.activate()
    device = {"encoders": io.encoders, "ft_sensor": io.ft_sensor, "brakes": io.brakes}[role]
    device.read(io.clock.now())          # fine before the fault
    io.clock.sleep_until(0.03)
    with pytest.raises(error) as info:
        device.read(io.clock.now())
    assert info.value.device == role
    if faults.get("latency_s") is None:
        io.clock.sleep_until(0.06)        # and fine again after the window
        device.read(io.clock.now())


def test_encoder_glitch_and_frozen_sensor():
    io = _io(faults={"encoder_glitches": [[0.005, 1, 500]], "ft_frozen": [[0.01, 0.1]]},
             ft={"noise_force_n": 0.5})
    io.configure()
    io.activate()
    before = list(io.encoders.read(0.0).wheel_angle_rad)
    io.clock.sleep_until(0.006)
    after = io.encoders.read(io.clock.now()).wheel_angle_rad
    k = io.encoders.wheel_rad_per_count
    assert after[1] - before[1] == pytest.approx(500 * k) and after[0] == before[0]
    io.clock.sleep_until(0.02)
    a = list(io.ft_sensor.read(io.clock.now()).force_n)
    seq = io.ft_sensor.sample.sequence
    io.clock.sleep_until(0.03)
    b = list(io.ft_sensor.read(io.clock.now()).force_n)
    assert a == b and io.ft_sensor.sample.sequence > seq      # values frozen, stream alive


@pytest.mark.parametrize("options, field", [
    ({"seed": "one"}, "sim.seed"),
    ({"brakes": {"torque_lag_s": -1}}, "sim.brakes.torque_lag_s"),
    ({"encoders": {"counter_bits": 4}}, "sim.encoders.counter_bits"),
    ({"ft": {"bias": [1, 2]}}, "sim.ft.bias"),
    ({"faults": {"ft_dropout": [[2.0, 1.0]]}}, "sim.faults.ft_dropout[0]"),
    ({"faults": {"encoder_glitches": [[0.1, 7, 3]]}}, "sim.faults.encoder_glitches[0]"),
    ({"person": {"behaviour": "wander"}}, "sim.person.behaviour"),
    ({"obstacles": [[1, 2, -3]]}, "sim.obstacles[0]"),
    ({"gravity": 9.81}, "sim.gravity"),
])
def test_bad_sim_options_name_the_field(options, field):
    with pytest.raises(ConfigError) as info:
        _io(**options)
    assert info.value.field == field
