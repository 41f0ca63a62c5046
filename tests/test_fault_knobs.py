"""Every fault knob the docs list, turned on through the firmware: each ends in its typed
FAULT with the brakes on their ramp to the hold, or — for the knobs that model a
degradation the robot is meant to ride through — runs to the end without a fault.

A second test checks that the knobs named in docs/hal.md are exactly the knobs the
simulator parses, so a knob cannot be documented without being tested here, or added
without being documented."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware, State
from hal.errors import (
    BusError,
    CorruptData,
    DeadlineMissed,
    DeviceFault,
    DeviceTimeout,
    Inconsistent,
    StaleSample,
)
from hal.registry import create_io
from hal.sim.backend import SimFaults

ROOT = Path(__file__).resolve().parents[1]
ON = [[0.5, 9.0]]

# (backend, [sim] table, the typed error it must end in or None: ridden through, the bound
# from the fault's start to FAULT in s)
def _sim(faults):
    return ("sim", {"faults": faults})


def _can(faults):
    return ("can-sim", {"can": {"faults": faults}})


def _serial(faults):
    return ("can-sim", {"serial": {"faults": faults}})


KNOBS = {
    "sim.faults.ft_dropout": (*_sim({"ft_dropout": ON}), StaleSample, 0.007),
    # values bit-identical while the stamp advances: a frozen sensor, stale after its age
    "sim.faults.ft_frozen": (*_sim({"ft_frozen": ON}), StaleSample, 0.007),
    "sim.faults.ft_noise_burst": (*_sim({"ft_noise_burst": ON}), None, None),
    "sim.faults.ft_noise_burst_factor": (*_sim({"ft_noise_burst": ON,
                                                 "ft_noise_burst_factor": 5.0}), None, None),
    "sim.faults.ft_nan": (*_sim({"ft_nan": ON}), CorruptData, 0.003),
    "sim.faults.encoder_dropout": (*_sim({"encoder_dropout": ON}), DeviceTimeout, 0.003),
    "sim.faults.encoder_glitches": (*_sim({"encoder_glitches": [[0.5, 0, 3000]]}),
                         CorruptData, 0.003),
    # one frame moves a pivot 180°: faster than any caster swivels
    "sim.faults.pivot_glitches": (*_sim({"pivot_glitches": [[0.5, 1, 180.0]]}),
                       CorruptData, 0.003),
    "sim.faults.amplifier_fault": (*_sim({"amplifier_fault": ON}), DeviceFault, 0.003),
    # (a latency from the start: stale from the first samples on)
    "sim.faults.latency_s": (*_sim({"latency_s": 0.02}), StaleSample, 0.03,
                             {"start": 0.0}),
    # one 80 ms stall of the loop: a FAULT at the late cycle itself
    "sim.faults.stall": (*_sim({"stall": [[0.5, 0.08]]}), DeadlineMissed, 0.081),
    # the host frozen for 80 ms after a wake-up, before its reads: the same late cycle
    "sim.faults.freeze": (*_sim({"freeze": [[0.5, 0.08]]}), DeadlineMissed, 0.081),
    "sim.can.faults.silent": (*_can({"silent": ON}), StaleSample, 0.025),
    "sim.can.faults.corrupt": (*_can({"corrupt": ON}), CorruptData, 0.003),
    "sim.can.faults.error_frames": (*_can({"error_frames": ON}), None, None),
    "sim.can.faults.bus_off": (*_can({"bus_off": ON}), BusError, 0.003),
    "sim.can.faults.error_passive": (*_can({"error_passive": ON}), None, None),
    "sim.serial.faults.garbage": (*_serial({"garbage": [[0.5, 0.8]]}), None, None),
    "sim.serial.faults.unplug": (*_serial({"unplug": ON}), BusError, 0.003),
    # the sensor answers no setup command: the self-test fails before anything moves
    "sim.serial.faults.mute": (*_serial({"mute": [[0.0, 9.0]]}), DeviceTimeout, None),
    # the same frame again and again (values and the sensor's own stamp): not new, so stale
    "sim.serial.faults.frozen": (*_serial({"frozen": ON}), StaleSample, 0.025),
    # 1e6 × the push with status 0: beyond the rated range
    "sim.serial.faults.over_range": (*_serial({"over_range": ON}), CorruptData, 0.003),
    "sim.serial.faults.raw": (*_serial({"raw": ON}), CorruptData, 0.003),
    "sim.serial.faults.too_long": (*_serial({"too_long": ON}), CorruptData, 0.003),
    # the node's heartbeat (every 100 ms) reports NODE_FAULT
    "sim.can.faults.node_fault": (*_can({"node_fault": ON}), DeviceFault, 0.102),
    # one encoder frame with the counts-lost bit, a good one after it in the same poll
    "sim.can.faults.counts_lost": (*_can({"counts_lost": ON}), DeviceFault, 0.003),
    # while the stop rule brakes hard (0.5 A; latched at 8.67 s, the stop barrier slowing
    # the robot from about 5 s with a setpoint that moves): the amplifier applies 0 A and
    # says so, or
    # another sender's valid 0 A setpoints follow ours; the readback exposes both within the
    # amplifiers' response time (50 ms)
    "sim.faults.amplifier_ignores": (*_sim({"amplifier_ignores": [[9.0, 30.0]]}),
                          DeviceFault, 0.053, {"scenario": "avoid_dead_ahead", "start": 9.0}),
    # another sender's setpoints are on the bus: the host sees them (it never receives its
    # own) at once; while the forger goes on the node obeys it whatever we send: the hold is
    # checked once it stops (docs/threat-model.md)
    "sim.can.faults.forged_setpoints": (*_can({
        "forged_setpoints": [[7.0, 7.2]]}), CorruptData, 0.003, {
        "scenario": "avoid_dead_ahead", "start": 7.0, "hold_after": 7.2, "ramped": False}),
    "sim.can.faults.amplifier_ignores": (*_can({"amplifier_ignores": [[9.0, 30.0]]}),
                                         DeviceFault, 0.053,
                                         {"scenario": "avoid_dead_ahead", "start": 9.0}),
    # a forger whose frames only the node hears (its socket's loopback off): the node counts
    # the setpoints out of our sequence in its heartbeat, and the readback no longer follows
    # our setpoints (50 ms), whichever comes first
    "sim.can.faults.forged_hidden": (*_can({"forged_hidden": [[9.0, 9.2]]}), DeviceFault, 0.053,
                                     {"scenario": "avoid_dead_ahead", "start": 9.0,
                                      "hold_after": 9.2, "ramped": False}),
    # the node repeats its last frames (same tick, same counts, same CRC): not new, so the
    # sample ages past its limit (3 ms)
    "sim.can.faults.frozen": (*_can({"frozen": ON}), StaleSample,
                              0.005),
    # the frames of 2 ms ago sent again after the current ones: their ticks go back
    "sim.can.faults.replay": (*_can({"replay": ON}), CorruptData,
                              0.003),
    "sim.can.faults.replay_delay_s": (*_can({
        "replay": ON, "replay_delay_s": 0.05}), CorruptData, 0.003),
    "sim.can.faults.pivot_glitches": (*_can({
        "pivot_glitches": [[0.5, 0, 180.0]]}), CorruptData, 0.003),
    # a 10° pivot offset rising over 0.5 s (20°/s: within the pivot-rate limit): only the
    # kinematic cross-check sees it (band 1 cm/s + 5 % rim speed, 0.2 s)
    "sim.can.faults.pivot_offset": (*_can({
        "pivot_offset": [[2.0, 30.0, 0, 10.0]]}), CorruptData, 0.75, {
        "start": 2.0, "needle": "fit no rigid-body motion"}),
    # the grip switch (issue #23): both channels closed (B welded) is released at once and a
    # DeviceFault after the 50 ms discrepancy time; stuck open, the brakes hold and the
    # person's push the F/T sensor reads with no hand on the grip is a FAULT after 1 s;
    # stuck closed, the F/T's own hands-off is left (ridden through)
    "sim.faults.grip_channels_disagree": (*_sim({"grip_channels_disagree": ON}), DeviceFault,
                                          0.053),
    "sim.faults.grip_stuck_open": (*_sim({"grip_stuck_open": ON}), CorruptData, 1.06,
                                   {"needle": "grip switch open", "duration": 2.2}),
    "sim.faults.grip_stuck_closed": (*_sim({"grip_stuck_closed": ON}), None, None),
    # a wrong-but-fresh F/T sensor, then the person lets go at 9 s (issue #23): the grip's
    # opening holds the brakes whatever the sensor says, and its reading with no hand on the
    # grip is a FAULT 1 s later (stuck at the push; drifted 2 N/s × 8.5 s = 17 N)
    "sim.faults.ft_stuck": ("sim", {"faults": {"ft_stuck": [[8.5, 30.0]]},
                                    "person": {"let_go_s": 9.0}}, CorruptData, 1.1,
                            {"start": 9.0, "needle": "grip switch open", "duration": 10.7}),
    "sim.faults.ft_drift": ("sim", {"faults": {"ft_drift": [[0.5, 30.0, 0, 2.0]]},
                                    "person": {"let_go_s": 9.0}}, CorruptData, 1.1,
                            {"start": 9.0, "needle": "grip switch open", "duration": 10.7}),
    # wrong-but-fresh motion sensors (issue #23; tests/test_motion_check.py has the robot's
    # true motion on each): the IMU's own checks, and the cross-checks' vote naming the
    # sensor the other two outvote. The path's person pushes from rest from 0.5 s
    "sim.faults.imu_dropout": (*_sim({"imu_dropout": ON}), StaleSample, 0.012),
    "sim.faults.imu_frozen": (*_sim({"imu_frozen": ON}), DeviceFault, 0.025),
    "sim.faults.imu_gyro_offset": (*_sim({"imu_gyro_offset": [[0.5, 9.0, 0.2]]}),
                                   Inconsistent, 0.3, {"needle": "gyro", "device": "imu"}),
    "sim.faults.imu_accel_offset": (*_sim({"imu_accel_offset": [[0.5, 9.0, 0, 1.0]]}),
                                    Inconsistent, 0.4, {"needle": "faulty IMU",
                                                        "device": "imu"}),
    "sim.faults.encoder_frozen": (*_sim({"encoder_frozen": [[2.0, 9.0, 0, "both"],
                                                            [2.0, 9.0, 1, "both"]]}),
                                  Inconsistent, 0.3, {"start": 2.0, "needle": "encoders",
                                                      "device": "encoders"}),
    "sim.faults.encoder_scale": (*_sim({"encoder_scale": [[2.0, 9.0, 0, 0.7],
                                                          [2.0, 9.0, 1, 0.7]]}),
                                 Inconsistent, 0.3, {"start": 2.0, "needle": "encoders",
                                                     "device": "encoders"}),
    "sim.faults.ft_scale": (*_sim({"ft_scale": [[0.5, 9.0, 0.2]]}), Inconsistent, 1.0,
                            {"needle": "F/T push cannot explain", "duration": 3.0,
                             "device": "ft_sensor"}),
    "sim.faults.pivot_offset": (*_sim({"pivot_offset": [[2.0, 30.0, 1, -10.0]]}),
                                CorruptData, 0.75, {"start": 2.0,
                                                    "needle": "fit no rigid-body motion"}),
}


def run_knob(knob: str):
    """Run the knob's scenario through the firmware: (firmware, its config, the first FAULT
    cycle's time or None, the amplifier setpoints of each FAULT cycle from ``hold_after``).
    ``benchmarks/fault_detection.py`` measures the detection times with it."""
    backend, sim, error, within_s, *more = KNOBS[knob]
    extra = more[0] if more else {}
    start = extra.get("start", 0.5)
    config = parse_firmware({"firmware": {"scenario": extra.get("scenario", "path")},
                             "scenario": {"backend": backend},
                             "sim": {"realtime": False, **sim},
                             "telemetry": {"enabled": False}}, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    seen = {}
    applied = []             # what the amplifiers were told, each FAULT cycle before the stop
    world = io.truth

    hold_after = extra.get("hold_after", 0.0)

    def watch(f):
        if f.state is State.FAULT and not f.stopping:
            seen.setdefault("fault", f.clock.now())
            if f.clock.now() >= hold_after:
                applied.append((f.clock.now(), list(world.amp_setpoint_a)))
    try:
        fw.run(duration_s=extra.get("duration", start + 0.7), on_cycle=watch)
    finally:
        io.shutdown()
    return fw, config, seen.get("fault"), applied


@pytest.mark.parametrize("knob", sorted(KNOBS))
def test_each_knob_ends_in_its_typed_fault_and_the_hold(knob):
    backend, sim, error, within_s, *more = KNOBS[knob]
    extra = more[0] if more else {}
    start = extra.get("start", 0.5)
    hold_after = extra.get("hold_after", 0.0)
    fw, config, fault_t, applied = run_knob(knob)
    seen = {} if fault_t is None else {"fault": fault_t}
    assert fw.state is State.STOPPED
    if error is None:
        assert fw.fault_reason is None, fw.fault_reason
        return
    assert isinstance(fw.fault_error, error), (fw.fault_reason, type(fw.fault_error))
    assert fw.fault_reason and extra.get("needle", "") in fw.fault_reason
    if "device" in extra:
        assert fw.fault_error.device == extra["device"], fw.fault_reason
    if within_s is not None:
        # after the fault's start (not some earlier fault of the same type), and in time
        assert 0.0 <= seen["fault"] - start <= within_s + 0.001, seen["fault"]
    # the brakes were on their ramp to the hold and held, in FAULT itself (not only after
    # the end-of-run stop): never released below where they were at the fault, each step
    # at most the ramp's rate × the time since the step before, at the hold within
    # safe_ramp_s and there from then on
    hold = fw.safe_current_a
    rate = fw.ramp_rate_a_per_s
    first = applied[0][1]
    ramped = extra.get("ramped", True)      # (a forger's 0 A ends in a step to the hold)
    for (ta, a), (tb, b) in zip(applied, applied[1:], strict=False):
        for i in range(2):
            assert b[i] >= min(a[i], hold) - 1e-9, (a, b)
            assert not ramped or abs(b[i] - a[i]) <= rate * (tb - ta) + 1e-9, (a, b)
    assert all(v >= min(first[i], hold) - 1e-9 for _, c in applied for i, v in enumerate(c))
    ramp_s = config.safety.safe_ramp_s
    # (a brake above the hold at the FAULT keeps its current: a FAULT never lowers braking,
    # but for the amplifiers' own faults, which ramp to the hold)
    own = isinstance(fw.fault_error, DeviceFault) and fw.fault_error.device == "brakes"
    target = [hold if own else max(hold, first[i]) for i in range(2)]
    held = [t for t, c in applied if all(abs(c[i] - target[i]) < 1e-9 for i in range(2))]
    assert held and held[0] - max(seen["fault"], hold_after) <= ramp_s + 0.003
    assert all(all(abs(c[i] - target[i]) < 1e-9 for i in range(2))
               for t, c in applied if t >= held[0])


def _documented_knobs() -> set[str]:
    """``table.knob`` for every row of the knob tables under each ``[sim.…faults]`` heading
    of docs/hal.md's fault-knob section."""
    text = (ROOT / "docs" / "hal.md").read_text()
    section = text[text.index("### Fault knobs"):]
    section = section[:section.index("What the firmware does under each wire fault")]
    names = set()
    pieces = re.split(r"^`\[(sim\.(?:\w+\.)?faults)\]`", section, flags=re.M)
    for table, body in zip(pieces[1::2], pieces[2::2], strict=True):
        names |= {f"{table}.{k}" for k in re.findall(r"^\| `(\w+)` \|", body, flags=re.M)}
    return names


def test_the_documented_knobs_are_the_simulators_and_all_are_tested():
    from hal.sim.backend import CAN_FAULTS, SERIAL_FAULTS
    code = ({f"sim.faults.{k}" for k in SimFaults.__dataclass_fields__}
            | {f"sim.can.faults.{k}" for k in CAN_FAULTS}
            | {f"sim.serial.faults.{k}" for k in SERIAL_FAULTS})
    assert _documented_knobs() == code
    assert set(KNOBS) == code


# the wire knobs again in real time (casterbrake run's clock), on the path from 0.5 s: each
# still ends in its typed FAULT with the brakes at the hold (the simulated-time test above
# holds the detection bounds). On the virtual wall clock ([sim] wall_clock) the real-time
# path runs with no lateness but the injected; on the host's clock (make test-realtime) a
# busy machine may make the run late by some cycles, or fault it first on a late cycle
REALTIME = {
    "sim.can.faults.frozen": _can({"frozen": ON}),
    "sim.can.faults.replay": _can({"replay": ON}),
    "sim.can.faults.forged_setpoints": _can({"forged_setpoints": [[0.5, 0.6]]}),
    "sim.can.faults.forged_hidden": _can({"forged_hidden": [[0.5, 0.6]]}),
    "sim.can.faults.counts_lost": _can({"counts_lost": ON}),
    "sim.can.faults.pivot_glitches": _can({"pivot_glitches": [[0.5, 0, 180.0]]}),
    "sim.serial.faults.frozen": _serial({"frozen": ON}),
    "sim.serial.faults.over_range": _serial({"over_range": ON}),
    "sim.faults.stall": ("can-sim", {"faults": {"stall": [[0.5, 0.15]]}}),
    "sim.faults.freeze": ("can-sim", {"faults": {"freeze": [[0.5, 0.15]]}}),
}


@pytest.mark.parametrize("wall", ["virtual", pytest.param("monotonic", marks=pytest.mark.realtime)])
@pytest.mark.parametrize("knob", sorted(REALTIME))
def test_the_wire_knobs_in_real_time(knob, wall):
    backend, sim = REALTIME[knob]
    error = KNOBS[knob][2]
    config = parse_firmware({"firmware": {"scenario": "path"},
                             "scenario": {"backend": backend},
                             # the age limits of the shipped real-time config
                             "sim": {"realtime": True, "wall_clock": wall,
                                     "encoders": {"max_age_s": 0.02},
                                     "ft": {"max_age_s": 0.02}, **sim},
                             "safety": {"max_cycle_gap_s": 0.1},
                             "telemetry": {"enabled": False}}, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    seen = {}

    def watch(f):
        if f.state is State.FAULT:
            seen.setdefault("fault", f.clock.now())
    try:
        fw.run(duration_s=0.9, on_cycle=watch)
        held = list(io.truth.amp_setpoint_a)
    finally:
        io.shutdown()
    assert isinstance(fw.fault_error, error), (fw.fault_reason, type(fw.fault_error))
    assert seen["fault"] >= 0.5 - 0.002
    assert held == [pytest.approx(fw.safe_current_a, abs=1e-4)] * 2


def test_the_fault_ramp_reaches_the_hold_by_time_on_a_slow_loop():
    """A loop slowed to 250 Hz in FAULT (a CAN storm, a starved process: each wake-up 3 ms
    late) still has the brakes at the hold ``safe_ramp_s`` after the FAULT: the ramp is a
    function of the time since it began, not of cycles (a ramp that counted 1 kHz cycles
    would take four times as long)."""
    stalls = [[round(0.52 + 0.004 * k, 6), 0.003] for k in range(200)]
    config = parse_firmware({"firmware": {"scenario": "path"},
                             "scenario": {"backend": "sim"},
                             "sim": {"realtime": False,
                                     "faults": {"ft_nan": [[0.5, 9.0]], "stall": stalls}},
                             "telemetry": {"enabled": False}}, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    world = io.truth
    applied = []

    def watch(f):
        if f.state is State.FAULT and not f.stopping:
            applied.append((f.clock.now(), list(world.amp_setpoint_a)))
    try:
        fw.run(duration_s=1.3, on_cycle=watch)
    finally:
        io.shutdown()
    assert isinstance(fw.fault_error, CorruptData), fw.fault_reason
    fault_t = applied[0][0]
    gaps = [b[0] - a[0] for a, b in zip(applied, applied[1:], strict=False)]
    assert sorted(gaps)[len(gaps) // 2] >= 0.0035           # the loop really ran at ~250 Hz
    # the last setpoint of RUNNING was well below the hold: the ramp had a long way to go
    assert min(applied[0][1]) < fw.safe_current_a - 0.5 * fw.ramp_rate_a_per_s * \
        config.safety.safe_ramp_s
    hold = [fw.safe_current_a] * 2
    held = [t for t, c in applied if c == hold]
    assert held and held[0] - fault_t <= config.safety.safe_ramp_s + 0.004
    assert all(c == hold for t, c in applied if t >= held[0])
    # and the robot was held: it stopped after the FAULT (the true motion, not the state)
    assert world.speed_m_s < 0.01
