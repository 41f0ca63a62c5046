"""The firmware loop and state machine on the sim backend, in simulated time (no sleeping):
transitions, every fault to FAULT and the ramped safe hold within bounded time, reset,
overruns, hands-off, telemetry that never blocks."""

from __future__ import annotations

import dataclasses
import logging
import math

import pytest

from control.config import ConfigError
from firmware_py.config import load_firmware_config, parse_firmware
from firmware_py.controller import Mode
from firmware_py.firmware import Firmware, State
from firmware_py.run_log import RunLog
from firmware_py.telemetry import TelemetryRing, TelemetryWriter, firmware_columns, read_log
from hal.registry import create_io


def _firmware(tmp_path, sim=None, controller=None, safety=None, loop=None, telemetry=False):
    document = {"firmware": {"scenario": "path"}, "sim": {"realtime": False, **(sim or {})},
                "telemetry": {"enabled": telemetry, "folder": str(tmp_path / "log")}}
    if controller:
        document["controller"] = controller
    if safety:
        document["safety"] = safety
    if loop:
        document["loop"] = loop
    config = parse_firmware(document, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    return Firmware(config, io), io


def test_shipped_config_loads():
    config = load_firmware_config(None)
    assert config.scenario.backend == "sim"
    assert config.loop.rate_hz == 1000.0
    assert config.scenario.backend_options["realtime"] is True


def test_states_boot_to_stopped(tmp_path):
    fw, io = _firmware(tmp_path)
    assert fw.state is State.BOOT
    final = fw.run(duration_s=1.0)
    assert final is State.STOPPED
    states = [t[2] for t in fw.transitions]
    assert states == ["SELFTEST", "READY", "RUNNING", "STOPPED"]
    assert 1050 <= fw.cycles <= 1050 + 101      # + the 50 self-test cycles and the 0.1 s stop ramp
    assert fw.overruns == 0
    assert io.truth.amp_setpoint_a == [fw.safe_current_a] * 2  # left holding


@pytest.mark.parametrize("faults, needle, within_s", [
    ({"ft_dropout": [[0.5, 9.0]]}, "ft_sensor", 0.006),
    ({"encoder_dropout": [[0.5, 9.0]]}, "encoders", 0.002),
    ({"ft_nan": [[0.5, 9.0]]}, "non-finite", 0.002),
    ({"amplifier_fault": [[0.5, 9.0]]}, "amplifier 0 fault", 0.002),
    ({"encoder_glitches": [[0.5, 0, 3000]]}, "wheel 0 jumped 30", 0.002),
    ({"latency_s": 0.02}, "old", 0.03),
])
def test_each_fault_reaches_the_safe_hold_in_bounded_time(tmp_path, caplog, faults, needle,
                                                          within_s):
    fw, io = _firmware(tmp_path, sim={"faults": faults}, safety={"safe_ramp_s": 0.05})
    seen = {}

    def watch(f):
        if f.state is State.FAULT and "fault" not in seen:
            seen["fault"] = f.clock.now()
        if "fault" in seen and "hold" not in seen and \
                io.truth.amp_setpoint_a == [f.safe_current_a] * 2:
            seen["hold"] = f.clock.now()
    caplog.set_level(logging.INFO, logger="casterbrake.firmware")
    fw.run(duration_s=1.0, on_cycle=watch)
    fw.drain_events()
    start = 0.5 if "latency_s" not in faults else 0.0
    assert "fault" in seen, fw.transitions
    assert seen["fault"] - start <= within_s + 0.001
    assert needle in fw.fault_reason
    # the ramp reaches the hold in safe_ramp_s (from wherever the current was)
    assert seen["hold"] - seen["fault"] <= 0.05 + 0.002
    assert any("-> FAULT" in r.message and needle in r.message for r in caplog.records)


def test_fault_ramp_is_gradual(tmp_path):
    # hands-off slow (it cannot be off): its brake-to-a-stop is a step by design, not the
    # fault path's ramp
    fw, io = _firmware(tmp_path, sim={"faults": {"ft_dropout": [[0.5, 9.0]]}},
                       safety={"safe_ramp_s": 0.1, "safe_current_a": 0.5},
                       controller={"hands_off_time_s": 0.5})
    cycles = []
    fw.run(duration_s=0.8, on_cycle=lambda f: cycles.append(
        (f.state, list(io.truth.amp_setpoint_a))))
    # from the last RUNNING setpoint on (what the controller asked before is its own: the
    # moment-first law moves small currents between the brakes cycle to cycle)
    first = next(k for k, (state, _) in enumerate(cycles) if state is State.FAULT)
    currents = [c for _, c in cycles[first - 1:]]
    assert len(currents) > 50
    steps = [abs(b[i] - a[i]) for a, b in zip(currents, currents[1:], strict=False)
             for i in range(len(a))]
    assert max(steps) <= 0.5 * 0.001 / 0.1 + 1e-12          # never a jump to the hold


def test_reset_leaves_fault_without_a_jump(tmp_path):
    fw, io = _firmware(tmp_path, sim={"faults": {"ft_dropout": [[0.5, 0.6]]}})
    marks = {}

    def hook(f):
        t = f.clock.now()
        if f.state is State.FAULT and "pose" not in marks:
            marks["pose"] = list(f.controller.report.pose)
        if t > 0.8 and "reset" not in marks:
            marks["reset"] = True
            f.request_reset()
    fw.run(duration_s=2.5, on_cycle=hook)            # (the reset's self-test: 1 s)
    states = [t[2] for t in fw.transitions]
    # the reset goes through the self-test again
    assert states[:7] == ["SELFTEST", "READY", "RUNNING", "FAULT", "SELFTEST", "READY",
                          "RUNNING"]
    assert fw.fault_reason is None
    after = fw.controller.report.pose
    assert math.dist(after[:2], marks["pose"][:2]) < 0.5      # continues from where it was


def test_a_reset_clears_only_a_cause_absent_for_reset_clear_s(tmp_path):
    """Resets sent every 10 ms from the FAULT's start (issue #23's SIGHUP loop) against a
    cause that comes and goes: the F/T sample is stale 0.5–0.6 s, fresh for 0.5 s, stale
    again 1.1–1.2 s. The reset taken at 0.6 s runs its self-test for reset_clear_s (1 s);
    the cause's return at 1.1 s is a FAULT again within it, so the robot never runs
    between, and the brakes hold all the while (the true robot stays where it stopped)."""
    fw, io = _firmware(tmp_path, sim={"faults": {"ft_dropout": [[0.5, 0.6], [1.1, 1.2]]}})
    world = io.truth
    seen = {"running_after_fault": False, "moved_m": 0.0}
    start = {}

    def hook(f):
        t = f.clock.now()
        if f.state is State.FAULT:
            f.request_reset()
            start.setdefault("xy", world.true_pose()[:2])
        if "xy" in start and t < 1.25:
            seen["moved_m"] = max(seen["moved_m"], math.dist(start["xy"],
                                                             world.true_pose()[:2]))
            seen["running_after_fault"] |= f.state is State.RUNNING
    fw.run(duration_s=1.25, on_cycle=hook)
    states = [t[2] for t in fw.transitions]
    assert states[:6] == ["SELFTEST", "READY", "RUNNING", "FAULT", "SELFTEST", "FAULT"]
    assert 1.1 <= fw.transitions[5][0] <= 1.11, fw.transitions     # the cause, back
    assert "RUNNING" not in states[3:] and not seen["running_after_fault"]
    assert seen["moved_m"] < 0.1, seen
    assert world.speed_m_s < 0.01


def test_at_most_three_resets_a_minute(tmp_path):
    """A fourth reset within 60 s is ignored, with a warning: resets in a loop are not a
    person answering a FAULT. After the minute a reset is taken again."""
    fw, io = _firmware(tmp_path)
    from firmware_py.firmware import MAX_RESETS_PER_MINUTE
    assert MAX_RESETS_PER_MINUTE == 3
    fw.state = State.FAULT
    fw._fault_since = -10.0
    now = {"t": 0.0}
    fw.clock.now = lambda: now["t"]
    taken = []
    for k in range(5):
        now["t"] = 1.0 + k
        taken.append(fw.request_reset())
        fw._reset_requested = False
    assert taken == [True, True, True, False, False]
    # a request while one is pending (the same cycle, before the loop takes it) is not
    # another reset: it uses none of the minute's budget
    now["t"] = 61.0 + 1.0
    fw._reset_times.clear()
    assert fw.request_reset() and fw.request_reset() and len(fw._reset_times) == 1
    fw._reset_requested = False
    fw._reset_times.clear()
    fw._reset_times.extend([1.0, 2.0, 3.0])          # (the first three, as they were)
    now["t"] = 61.5
    assert fw.request_reset()
    warnings = []
    while not fw.events.empty():
        e = fw.events.get()
        if e[0] == "warning":
            warnings.append(e[1])
    assert sum("at most 3 a minute" in w for w in warnings) == 2


def test_overrun_streak_is_a_fault_and_missed_cycles_are_skipped(tmp_path):
    fw, io = _firmware(tmp_path, loop={"overrun_fault_streak": 5})
    update = fw.controller.update

    def slow_update(state, t):
        command = update(state, t)
        if fw.clock.now() > 0.5:
            io.truth.advance_to(fw.clock.now() + 0.0025)     # 2.5 ms of "compute"
        return command
    fw.controller.update = slow_update
    fw.run(duration_s=1.0)
    assert "overrun streak" in (fw.fault_reason or "")
    assert fw.overruns >= 5 and fw.skipped >= 2 * 5
    assert fw.compute.maximum >= 2500


def test_catch_up_policy_runs_missed_cycles(tmp_path):
    fw, io = _firmware(tmp_path, loop={"overrun_policy": "catch_up", "overrun_fault_streak": 1000})
    update = fw.controller.update
    done = []

    def once_slow(state, t):
        command = update(state, t)
        if 0.5 < fw.clock.now() and not done:
            done.append(1)
            io.truth.advance_to(fw.clock.now() + 0.0105)     # one 10.5 ms stall
        return command
    fw.controller.update = once_slow
    fw.run(duration_s=1.0)
    assert fw.skipped == 0 and fw.overruns >= 10              # ran them back to back
    assert fw.cycles >= 1000


def test_hands_off_brakes_to_a_stop_and_holds(tmp_path):
    # the person pushes for 1.5 s, then lets go
    fw, io = _firmware(tmp_path, controller={"hands_off_force_n": 2.0, "hands_off_time_s": 0.5})
    modes = []
    # the person lets go at 1.5 s: no force, and no hands' weight on the handle either
    io.truth.person = dataclasses.replace(io.truth.opts.person, let_go_s=1.5).actor()

    def hook(f):
        t = f.clock.now()
        modes.append((t, f.controller.report.mode, io.truth.physics.speed_m_s))
    fw.run(duration_s=4.0, on_cycle=hook)
    running = [m for t, m, v in modes if 1.0 < t < 1.5]
    assert set(running) == {Mode.RUNNING}
    late = [(m, v) for t, m, v in modes if t > 3.0]
    assert {m for m, _ in late} == {Mode.HANDS_OFF}
    assert max(abs(v) for _, v in late) < 0.01               # stopped, held


def test_telemetry_written_and_readable(tmp_path):
    fw, io = _firmware(tmp_path, telemetry=True)
    fw.run(duration_s=0.5)
    columns, data, meta = read_log(tmp_path / "log")
    assert data.shape == (fw.cycles, len(columns))
    assert fw.writer.written == fw.cycles and fw.ring.dropped == 0
    assert data[-1, columns.index("current_a_0")] == pytest.approx(fw.safe_current_a)


def test_full_ring_drops_and_never_stalls():
    ring = TelemetryRing(["a", "b"], capacity=8)
    for k in range(20):
        base = ring.slot()
        if base >= 0:
            ring.buffer[base] = k
            ring.commit()
    assert ring.head == 8 and ring.dropped == 12
    chunk = ring.take(100)
    assert len(chunk) == 8 * 2 * 8 and ring.tail == 8
    assert ring.slot() == 0                                   # space again


def test_disk_errors_are_counted_not_raised(tmp_path):
    class FullDisk:
        def write(self, data):
            raise OSError(28, "No space left on device")

        def flush(self):
            pass

        def close(self):
            pass
    columns = firmware_columns(2)
    ring = TelemetryRing(columns, capacity=64)
    run_log = RunLog([c.name for c in columns], [c.unit for c in columns], robot_id="t",
                     epoch_offset_ns=0, state_names={}, mode_names={})
    writer = TelemetryWriter(ring, tmp_path / "full", run_log, period_s=0.001,
                             opener=lambda path: FullDisk())
    writer.start()
    for _ in range(50):
        base = ring.slot()
        ring.buffer[base] = 1.0
        ring.commit()
    writer.stop()
    assert writer.written == 0 and writer.lost_on_disk == 50 and writer.errors >= 1
    assert "No space left" in writer.last_error


@pytest.mark.parametrize("document, field", [
    ({"loop": {"rate_hz": 5.0}}, "loop.rate_hz"),
    ({"loop": {"overrun_policy": "pray"}}, "loop.overrun_policy"),
    ({"realtime": {"priority": 120}}, "realtime.priority"),
    ({"realtime": {"cpu_affinity": [-1]}}, "realtime.cpu_affinity"),
    ({"safety": {"safe_ramp_s": -1}}, "safety.safe_ramp_s"),
    ({"telemetry": {"capacity": 2}}, "telemetry.capacity"),
    ({"telemetry": {"colour": "red"}}, "telemetry.colour"),
    ({"firmware": {"scenario": "/nope.toml"}}, "firmware.scenario"),
    ({"controller": {"hands_off_force_n": -2}}, "controller.hands_off_force_n"),
])
def test_bad_firmware_config_names_the_field(document, field):
    with pytest.raises(ConfigError) as info:
        parse_firmware(document)
    assert info.value.field == field


def test_a_bug_in_the_controller_is_a_fault_with_its_traceback(tmp_path, caplog):
    """Not a HAL error: any exception in a cycle ends in FAULT, the ramp and the hold, with
    the type named and the traceback in the log."""
    fw, io = _firmware(tmp_path, safety={"safe_ramp_s": 0.05})
    update = fw.controller.update

    def buggy(state, t):
        if t > 0.5:
            raise ZeroDivisionError("division by zero")
        return update(state, t)
    fw.controller.update = buggy
    held = []

    def watch(f):
        if f.state is State.FAULT and not f.stopping:
            held.append(list(io.truth.amp_setpoint_a))
    caplog.set_level(logging.INFO, logger="casterbrake.firmware")
    assert fw.run(duration_s=1.0, on_cycle=watch) is State.STOPPED
    fw.drain_events()
    assert fw.fault_reason.startswith("ZeroDivisionError: division by zero")
    assert isinstance(fw.fault_error, ZeroDivisionError)
    assert held[-1] == [fw.safe_current_a] * 2 and len(held) > 300
    assert any("Traceback" in r.message and "ZeroDivisionError" in r.message
               for r in caplog.records)


def test_an_error_in_the_controllers_reset_stays_in_fault(tmp_path):
    """A reset that fails (here: the controller's own reset raises) is a FAULT again, the
    brakes held; it never escapes the loop."""
    fw, io = _firmware(tmp_path, sim={"faults": {"ft_dropout": [[0.5, 0.6]]}})
    original = fw.controller.reset
    calls = []

    def reset(pose=None):
        calls.append(pose)
        if len(calls) > 1:
            raise ValueError("reset blew up")
        original(pose)
    fw.controller.reset = reset

    def hook(f):
        if f.state is State.FAULT and f.clock.now() > 0.8 and len(calls) == 1:
            f.request_reset()
    assert fw.run(duration_s=2.5, on_cycle=hook) is State.STOPPED
    # (the controller is reset when the reset's self-test, reset_clear_s, has passed)
    assert "controller reset: ValueError: reset blew up" in fw.fault_reason
    assert [t[2] for t in fw.transitions][-2:] == ["FAULT", "STOPPED"]
    assert io.truth.amp_setpoint_a == [fw.safe_current_a] * 2


def test_an_exception_outside_the_cycle_holds_the_brakes_before_it_propagates(tmp_path):
    fw, io = _firmware(tmp_path)

    def hook(f):
        f.io.brakes.write([0.0, 0.0])          # released, as a stray command might leave them
        if f.clock.now() > 0.5:
            raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        fw.run(duration_s=1.0, on_cycle=hook)
    assert io.truth.amp_setpoint_a == [fw.safe_current_a] * 2
    assert fw.state is State.FAULT and "KeyboardInterrupt" in fw.fault_reason


def test_odometry_follows_the_robot_through_a_fault_and_the_log_says_fault(tmp_path):
    """In FAULT the estimator keeps reading the encoders (the robot rolls on while the brakes
    ramp): the pose at the reset is where the robot is, and the log's mode column is FAULT."""
    fw, io = _firmware(tmp_path, sim={"faults": {"ft_nan": [[1.0, 1.5]]}}, telemetry=True)
    marks = {}

    def hook(f):
        if f.state is State.FAULT and "at_fault" not in marks:
            marks["at_fault"] = f.clock.now()
        if f.clock.now() > 1.6 and "reset" not in marks and f.state is State.FAULT:
            ph = io.truth.physics
            marks["reset"] = (list(f.controller.report.pose), (ph.x_m, ph.y_m))
            f.request_reset()
    fw.run(duration_s=3.0, on_cycle=hook)            # (the reset's self-test: 1 s)
    assert [t[2] for t in fw.transitions][-3:] == ["READY", "RUNNING", "STOPPED"]
    pose, truth = marks["reset"]
    assert math.dist(pose[:2], truth) < 0.01
    columns, data, _ = read_log(tmp_path / "log")
    state = data[:, columns.index("state")]
    mode = data[:, columns.index("mode")]
    faulted = state == int(State.FAULT)
    assert faulted.any() and set(mode[faulted]) == {int(Mode.FAULT)}
    assert int(Mode.FAULT) not in set(mode[state == int(State.RUNNING)])


# ------------------------------------------------------------------- the FAULT latch


def _persistent(tmp_path, **kw):
    state = str(tmp_path / "s.json")
    config = parse_firmware({"firmware": {"scenario": "path", "state_file": state},
                             "sim": {"realtime": False, **kw.get("sim", {})},
                             "telemetry": {"enabled": False}}, "test")
    io = create_io(config.scenario.backend, config.scenario.params,
                   config.scenario.backend_options)
    return Firmware(config, io), io


def test_a_reset_made_before_the_fault_does_not_clear_it(tmp_path):
    """The issue's case: a SIGHUP while RUNNING (0.5 s), a FAULT at 1.5 s: the reset is
    ignored (logged), the FAULT stays to the end."""
    fw, io = _firmware(tmp_path, sim={"faults": {"encoder_glitches": [[1.5, 0, 100000]]}})
    taken = []

    def hook(f):
        if abs(f.clock.now() - 0.5) < 1e-9:
            taken.append(f.request_reset())
    fw.run(duration_s=2.0, on_cycle=hook)
    io.shutdown()
    assert taken == [False]
    assert [t[2] for t in fw.transitions] == ["SELFTEST", "READY", "RUNNING", "FAULT",
                                              "STOPPED"]
    warnings = []
    while not fw.events.empty():
        event = fw.events.get()
        if event[0] == "warning":
            warnings.append(event[1])
    assert any("reset ignored: the firmware is RUNNING" in w for w in warnings)


def test_a_restarted_process_comes_up_in_the_fault_until_a_reset(tmp_path):
    """The restart interlock: a FAULT is written to the state file; the next process (a
    crash, a watchdog kill, a power loss) comes up in FAULT with the old reason and the
    brakes held, never RUNNING, until a reset's self-test passes; then the file is clear
    and the process after it starts normally."""
    from firmware_py.fault_store import FaultStore
    fw, io = _persistent(tmp_path, sim={"faults": {"ft_nan": [[0.5, 9.0]]}})
    fw.run(duration_s=0.8)
    io.shutdown()
    assert fw.fault_reason and "non-finite" in fw.fault_reason
    reason, _ = FaultStore(tmp_path / "s.json").load()
    assert reason == fw.fault_reason
    # the next process: no fault knob any more, but the FAULT holds
    fw, io = _persistent(tmp_path)
    fw.run(duration_s=0.5)
    assert [t[2] for t in fw.transitions] == ["SELFTEST", "FAULT", "STOPPED"]
    assert "FAULT from before the restart" in fw.fault_reason and "non-finite" in fw.fault_reason
    assert io.truth.amp_setpoint_a == [fw.safe_current_a] * 2
    io.shutdown()
    # … until a person resets it
    fw, io = _persistent(tmp_path)
    fw.run(duration_s=1.6, on_cycle=lambda f: f.request_reset()
           if f.state is State.FAULT and f.clock.now() > 0.2 else None)
    io.shutdown()
    assert [t[2] for t in fw.transitions][:5] == ["SELFTEST", "FAULT", "SELFTEST", "READY",
                                                  "RUNNING"]
    assert FaultStore(tmp_path / "s.json").load() is None
    fw, io = _persistent(tmp_path)
    fw.run(duration_s=0.2)
    io.shutdown()
    assert fw.fault_reason is None and "RUNNING" in [t[2] for t in fw.transitions]


@pytest.mark.parametrize("content", [b"{not json", b'{"state": "maybe"}', b"\xff\xfe",
                                     b'{"state": "FAULT"}'])
def test_a_damaged_state_file_is_a_fault(tmp_path, content):
    (tmp_path / "s.json").write_bytes(content)
    fw, io = _persistent(tmp_path)
    fw.run(duration_s=0.2)
    io.shutdown()
    assert fw.fault_reason and "FAULT from before the restart" in fw.fault_reason
    assert "damaged" in fw.fault_reason


def test_the_state_file_is_never_followed_through_a_link(tmp_path):
    """A link planted where the state file goes: reading refuses it (a FAULT: the last
    state is unknown), writing replaces the link, never its target."""
    from firmware_py.fault_store import FaultStore
    target = tmp_path / "victim"
    target.write_text("precious\n")
    (tmp_path / "s.json").symlink_to(target)
    store = FaultStore(tmp_path / "s.json")
    assert "cannot be read" in store.load()[0]
    store.save_fault("x")
    assert target.read_text() == "precious\n" and not (tmp_path / "s.json").is_symlink()
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_a_reset_whose_selftest_fails_is_a_fault_again(tmp_path):
    """The reset's self-test checks the devices again: with the F/T sensor still silent it
    fails, and the FAULT (persisted anew) holds."""
    from firmware_py.fault_store import FaultStore
    fw, io = _persistent(tmp_path, sim={"faults": {"ft_dropout": [[0.5, 9.0]]}})
    fw.run(duration_s=1.0, on_cycle=lambda f: f.request_reset()
           if f.state is State.FAULT and abs(f.clock.now() - 0.8) < 1e-9 else None)
    io.shutdown()
    states = [t[2] for t in fw.transitions]
    assert states[:6] == ["SELFTEST", "READY", "RUNNING", "FAULT", "SELFTEST", "FAULT"]
    assert "RUNNING" not in states[4:]
    assert "selftest" in fw.fault_reason
    assert FaultStore(tmp_path / "s.json").load()[0] == fw.fault_reason


# ------------------------------------------------------- telemetry that cannot stop it


def _logged_run(tmp_path, folder, seconds=0.3, **telemetry):
    config = parse_firmware({"firmware": {"scenario": "path"}, "sim": {"realtime": False},
                             "telemetry": {"enabled": True, "folder": str(folder),
                                           **telemetry}}, "test")
    io = create_io(config.scenario.backend, config.scenario.params,
                   config.scenario.backend_options)
    fw = Firmware(config, io)
    try:
        fw.run(duration_s=seconds)
    finally:
        io.shutdown()
    return fw


def test_each_run_writes_its_own_folder_and_a_second_run_never_appends(tmp_path):
    first = _logged_run(tmp_path, tmp_path / "log")
    second = _logged_run(tmp_path, tmp_path / "log")
    assert first.writer.folder != second.writer.folder
    for fw in (first, second):
        columns, data, meta = read_log(fw.writer.folder)
        assert data.shape[0] == fw.writer.written == fw.cycles
        t = data[:, columns.index("t_s")]
        assert (t[1:] > t[:-1]).all()                      # time never runs backwards
    assert read_log(tmp_path / "log")[2]["folder"] == str(second.writer.folder)


def test_an_unwritable_log_folder_does_not_stop_the_robot(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    fw = _logged_run(tmp_path, blocker / "log")
    assert fw.fault_reason is None and "RUNNING" in [t[2] for t in fw.transitions]
    assert fw.writer.errors >= 1 and fw.writer.written == 0
    assert fw.writer.lost_on_disk == fw.cycles


def test_segments_rotate_and_the_retention_deletes_the_oldest(tmp_path):
    """Segments of 1 MiB and 2 MiB kept (checked as each segment opens, so at most one
    segment more): a run of 12 s (about 4 MiB of records) rotates, the earlier runs go
    first, then its own oldest segments, and what is left reads back in order."""
    for _ in range(2):
        _logged_run(tmp_path, tmp_path / "log", seconds=2.0, segment_mb=1.0, retention_mb=2.0)
    fw = _logged_run(tmp_path, tmp_path / "log", seconds=12.0, segment_mb=1.0,
                     retention_mb=2.0)
    runs = [p for p in (tmp_path / "log").iterdir()]
    assert runs == [fw.writer.folder]                       # the older runs deleted
    segments = sorted(fw.writer.folder.glob("casterbrake-*.mcap"))
    assert fw.writer.segments >= 3 and len(segments) < fw.writer.segments
    assert sum(f.stat().st_size for f in segments) <= 2 * (1 << 20) + (1 << 20)
    columns, data, _ = read_log(fw.writer.folder)
    t = data[:, columns.index("t_s")]
    assert (t[1:] > t[:-1]).all()


def test_telemetry_files_are_never_written_through_a_link(tmp_path):
    """A link planted where a log file would go is never followed: the writer makes a new
    run folder, and creates each file with O_EXCL | O_NOFOLLOW."""
    from firmware_py.telemetry import _exclusive
    target = tmp_path / "victim"
    target.write_text("precious\n")
    link = tmp_path / "casterbrake-0000.mcap"
    link.symlink_to(target)
    with pytest.raises(OSError):
        _exclusive(link)
    assert target.read_text() == "precious\n"


def test_a_run_that_ends_without_a_clean_stop_leaves_the_next_start_in_fault(tmp_path):
    """Armed before it runs, cleared by a clean stop: a process that dies while RUNNING (a
    crash, a kill, a power loss) — or whose FAULT could not be written — leaves the file
    armed, and the next start comes up in FAULT."""
    from firmware_py.fault_store import FaultStore
    store = FaultStore(tmp_path / "s.json")
    fw, io = _persistent(tmp_path)
    fw.run(duration_s=0.2)                       # a clean stop
    io.shutdown()
    assert store.load() is None
    fw, io = _persistent(tmp_path)
    fw.selftest()
    fw._go_running("start")
    io.shutdown()                                # … and the process dies here: still armed
    assert "without a clean stop" in store.load()[0]
    fw, io = _persistent(tmp_path)
    fw.run(duration_s=0.2)
    io.shutdown()
    assert [t[2] for t in fw.transitions] == ["SELFTEST", "FAULT", "STOPPED"]
    assert "without a clean stop" in fw.fault_reason


def test_a_fault_that_cannot_be_written_still_holds_after_a_restart(tmp_path, monkeypatch):
    """A full disk when the FAULT is written: the file stays armed, so the restart comes up
    in FAULT all the same."""
    from firmware_py.fault_store import FaultStore
    fw, io = _persistent(tmp_path, sim={"faults": {"ft_nan": [[0.3, 9.0]]}})

    def full(self, reason):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(FaultStore, "save_fault", full)
    fw.run(duration_s=0.5)
    io.shutdown()
    monkeypatch.undo()
    assert fw.fault_reason and "non-finite" in fw.fault_reason
    fw, io = _persistent(tmp_path)
    fw.run(duration_s=0.2)
    io.shutdown()
    assert [t[2] for t in fw.transitions] == ["SELFTEST", "FAULT", "STOPPED"]


def test_a_reset_runs_the_boot_self_tests_checks_again(tmp_path):
    """A FAULT at boot because the amplifiers' limit is far below the brakes' (the
    calibration table goes beyond it, and the hold would not hold): a reset finds the same
    and stays in FAULT."""
    fw, io = _persistent(tmp_path, sim={"amplifiers": {"max_current_a": 1e-6}})
    fw.run(duration_s=0.6, on_cycle=lambda f: f.request_reset()
           if f.state is State.FAULT and f.clock.now() > 0.3 else None)
    io.shutdown()
    states = [t[2] for t in fw.transitions]
    assert "RUNNING" not in states and states.count("FAULT") >= 2     # the reset refused
    assert fw.fault_reason.startswith("reset failed") and "amplifiers stop at" in fw.fault_reason


def test_a_reset_landing_as_the_fault_begins_is_ignored(tmp_path):
    fw, io = _firmware(tmp_path, sim={"faults": {"ft_nan": [[0.5, 0.6]]}})
    taken = []

    def hook(f):
        if f.state is State.FAULT and not taken:
            taken.append(f.request_reset())      # the same millisecond
    fw.run(duration_s=1.0, on_cycle=hook)
    io.shutdown()
    assert taken == [False] and "RUNNING" not in [t[2] for t in fw.transitions][3:]


def test_a_state_file_that_breaks_the_parser_is_a_fault_not_a_crash(tmp_path):
    (tmp_path / "s.json").write_text("[" * 30000 + "]" * 30000)   # RecursionError in json
    fw, io = _persistent(tmp_path)
    fw.run(duration_s=0.2)
    io.shutdown()
    assert "damaged" in fw.fault_reason
