"""The CAN I/O node end to end on python-can's virtual bus: the firmware through the real
driver and protocol against a simulated node backed by the physics sim; the node's watchdog;
dropped, corrupted and error frames, bus-off and a full transmit queue."""

from __future__ import annotations

import math
import types

import can
import numpy as np
import pytest

from control import paper_robot
from drivers import io_node_protocol as p
from firmware_py.config import parse_firmware
from firmware_py.firmware import STATE_CODES, Firmware, State
from firmware_py.telemetry import read_log
from hal.errors import BusError, CorruptData, DeviceFault, DeviceTimeout, StaleSample
from hal.registry import create_io
from hal.sim.io_node import SimIoNode
from tools.sim import prepare, run_scenario


def _io(**sim):
    return create_io("can-sim", paper_robot(), sim)


def test_path_scenario_through_the_can_driver():
    args = types.SimpleNamespace(scenario="path", config=None, seed=None, no_brakes=False,
                                 set=["scenario.backend=can-sim", "scenario.duration_s=8.0"])
    m = run_scenario(prepare(args)).metrics
    assert m["constraint_violations"] == 0 and m["fault"] is None
    assert m["lateral_rms_m"] <= 0.03 and m["odometry_error_m"] < 0.05


def test_setpoints_reach_the_node_and_counts_come_back():
    io = _io()
    io.configure()
    io.activate()
    io.brakes.write([0.2, 0.3])
    io.clock.sleep_until(io.clock.now() + 0.001)
    assert io.truth.amp_setpoint_a == [pytest.approx(0.2, abs=1e-4), pytest.approx(0.3, abs=1e-4)]
    node, client = io.truth.can
    assert node.state == p.NODE_ACTIVE and node.bad_checksums == 0
    s = io.encoders.read(io.clock.now())
    assert s.sequence == client.encoder_tick >= 1
    io.shutdown()


def test_node_watchdog_takes_over_when_the_controller_dies():
    io = _io(can={"watchdog_ms": 20}, amplifiers={"safe_current_a": 0.45})
    io.configure()
    io.activate()
    node, _ = io.truth.can
    t0 = io.clock.now()
    for k in range(1, 50):                      # a live controller: setpoint every 1 ms
        io.brakes.write([0.0, 0.0])
        io.clock.sleep_until(t0 + k * 0.001)
    assert io.truth.amp_setpoint_a == [0.0, 0.0] and node.state == p.NODE_ACTIVE
    killed_at = io.clock.now()                  # the controller process dies: no setpoints
    k = 50
    while io.truth.amp_setpoint_a != [0.45, 0.45]:
        io.clock.sleep_until(t0 + k * 0.001)
        k += 1
        assert io.clock.now() - killed_at < 0.03
    assert io.clock.now() - killed_at <= 0.020 + 0.002
    assert node.state == p.NODE_SAFE and node.watchdog_trips == 1
    io.shutdown()


def test_node_config_is_acknowledged_and_applied():
    io = _io(can={"watchdog_ms": 15}, amplifiers={"safe_current_a": 0.4})
    node, client = io.truth.can
    assert node.watchdog_s == SimIoNode.FACTORY_WATCHDOG_MS / 1000   # power-up value
    t0 = io.clock.now()
    io.brakes.configure()
    assert node.configured == 1 and node.watchdog_s == pytest.approx(0.015)
    assert node.safe_current_a == pytest.approx(0.4, abs=1e-4)
    assert client.config_ack == (15, pytest.approx(0.4, abs=1e-4), 0)
    assert io.clock.now() - t0 <= 0.002              # answered in the next node cycle
    io.shutdown()


def test_a_node_that_does_not_acknowledge_fails_the_selftest():
    fw, io = _firmware({"silent": [[0.0, 9.0]]})
    fw.run(duration_s=0.5)
    assert isinstance(fw.io.brakes.last_error, DeviceTimeout)
    assert "selftest" in fw.fault_reason and "NODE_CONFIG_ACK" in fw.fault_reason
    assert fw.state is State.STOPPED
    io.shutdown()


def test_a_refused_or_altered_config_is_a_device_fault():
    io = _io()
    node, client = io.truth.can
    real_send = client.bus.send

    def corrupt_config(msg, timeout=None):    # the host's frame arrives corrupted …
        if msg.arbitration_id == p.NODE_CONFIG_ID:
            msg = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                              data=bytes(msg.data[:6]) + bytes([msg.data[6] ^ 1, msg.data[7]]))
        return real_send(msg, timeout)
    client.bus.send = corrupt_config
    with pytest.raises(DeviceFault, match="rejected NODE_CONFIG"):
        io.brakes.configure()
    assert node.configured == 0 and node.watchdog_s == SimIoNode.FACTORY_WATCHDOG_MS / 1000
    client.bus.send = real_send
    # … or the node echoes another value than it was sent (a node clamping the timeout)
    real_pack = p.pack_config_ack

    def clamp(out, watchdog_ms, safe_current_a, result, tick=0):
        real_pack(out, min(watchdog_ms, 10), safe_current_a, result, tick)
    p.pack_config_ack = clamp
    try:
        with pytest.raises(DeviceFault, match="applied watchdog 10 ms"):
            io.brakes.configure()
    finally:
        p.pack_config_ack = real_pack
    io.shutdown()


def test_corrupted_setpoints_are_ignored_by_the_node():
    io = _io()
    io.configure()
    io.activate()
    node, client = io.truth.can
    bad = can.Message(arbitration_id=p.BRAKE_SETPOINT_ID, is_extended_id=False, data=bytes(8))
    p.pack_setpoint(bad.data, 1.0, 1.0, 9, True)
    bad.data[0] ^= 0xFF                          # corrupted on the wire: CRC fails
    io.brakes.write([0.1, 0.1])
    client.bus.send(bad)
    io.clock.sleep_until(io.clock.now() + 0.001)
    assert node.bad_checksums == 1
    assert io.truth.amp_setpoint_a == [pytest.approx(0.1, abs=1e-4)] * 2
    io.shutdown()


def _firmware(faults=None, patch=None):
    config = parse_firmware({"firmware": {"scenario": "path"},
                             "scenario": {"backend": "can-sim"},
                             "sim": {"realtime": False, "can": {"faults": faults or {}}},
                             "telemetry": {"enabled": False}})
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    if patch:
        patch(io)
    return Firmware(config, io), io


@pytest.mark.parametrize("faults, error, needle", [
    ({"silent": [[0.5, 9.0]]}, StaleSample, "old"),
    ({"corrupt": [[0.5, 9.0]]}, CorruptData, "with 7 bytes (8 expected)"),
])
def test_wire_faults_reach_fault_and_the_hold(faults, error, needle):
    fw, io = _firmware(faults)
    seen = {}

    def watch(f):
        if f.state is State.FAULT and "t" not in seen:
            seen["t"] = f.clock.now()
    fw.run(duration_s=1.0, on_cycle=watch)
    assert isinstance(fw.fault_error, error)
    assert needle in fw.fault_reason
    assert seen["t"] - 0.5 <= 0.005
    # the hold reached the node: the last setpoints are the safe current
    assert io.truth.amp_setpoint_a == [pytest.approx(fw.safe_current_a, abs=1e-4)] * 2
    io.shutdown()


def test_error_frames_are_counted_and_survived():
    fw, io = _firmware({"error_frames": [[0.2, 0.4]]})
    fw.run(duration_s=0.8)
    _, client = io.truth.can
    assert client.counters["error_frames"] >= 150
    assert fw.fault_reason is None and fw.state is State.STOPPED
    io.shutdown()


def test_bus_off_is_a_bus_error():
    def patch(io):
        _, client = io.truth.can

        class BusOff:
            state = can.BusState.ERROR

            def __init__(self, bus):
                self._bus = bus

            def __getattr__(self, name):
                return getattr(self._bus, name)
        original = client.bus
        io.truth._bus_off = (client, original, BusOff(original))
    fw, io = _firmware(patch=patch)

    def hook(f):
        if f.clock.now() >= 0.5 and f.state is State.RUNNING:
            client, _, wrapped = io.truth._bus_off
            client.bus = wrapped
    fw.run(duration_s=1.0, on_cycle=hook)
    assert "bus-off" in fw.fault_reason
    assert isinstance(fw.fault_error, BusError)
    io.shutdown()


def _enobufs(io):
    _, client = io.truth.can
    real_send = client.bus.send

    def send(msg, timeout=None):
        if io.clock.now() >= 0.5:
            raise can.CanOperationError("Failed to transmit: No buffer space available "
                                         "[Error Code 105]")
        return real_send(msg, timeout)
    client.bus.send = send


def test_full_transmit_queue_is_a_bus_error_and_the_loop_survives():
    fw, io = _firmware(patch=_enobufs)
    _, client = io.truth.can
    fw.run(duration_s=1.0)
    assert "No buffer space" in fw.fault_reason
    assert isinstance(fw.fault_error, BusError)
    assert fw.state is State.STOPPED and fw.cycles >= 1000      # kept cycling in FAULT
    assert client.counters["send_errors"] >= 1
    io.shutdown()


def _serial_firmware(serial_faults):
    config = parse_firmware({"firmware": {"scenario": "path"},
                             "scenario": {"backend": "can-sim"},
                             "sim": {"realtime": False, "serial": {"faults": serial_faults}},
                             "telemetry": {"enabled": False}})
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    return Firmware(config, io), io


def test_ft_sensor_over_the_pty_matches_the_sim():
    fw, io = _serial_firmware({})
    pairs = []

    def hook(f):
        if f.state is State.RUNNING:
            pairs.append((f.controller.report.human_force_n, io.truth.person_wrench[0]))
    fw.run(duration_s=1.5, on_cycle=hook)
    sensor, ft = io.truth.serial
    assert ft.parser.frames >= 1500 and ft.parser.crc_errors == 0
    assert fw.fault_reason is None
    # the person's push arrives through the wire: F_h matches the simulated person (one
    # sensor period and the sensor's noise apart)
    # (the last 0.1 s is the stop ramp: the controller no longer steps, the person goes on)
    assert max(abs(a - b) for a, b in pairs[100:-150]) < 0.6
    assert max(b for _, b in pairs) > 10.0
    io.shutdown()


def test_garbage_on_the_serial_line_is_resynchronised():
    fw, io = _serial_firmware({"garbage": [[0.3, 0.6]]})
    fw.run(duration_s=1.0)
    _, ft = io.truth.serial
    assert ft.parser.skipped > 0                      # garbage dropped …
    assert fw.fault_reason is None                    # … and no wrong sample, no fault
    io.shutdown()


def test_unplugged_sensor_is_a_bus_error_and_the_safe_hold():
    fw, io = _serial_firmware({"unplug": [[0.5, 9.0]]})
    fw.run(duration_s=1.0)
    assert fw.state is State.STOPPED
    assert isinstance(fw.fault_error, BusError)         # EIO, not only "old"
    assert "Errno 5" in fw.fault_reason or "Input/output" in fw.fault_reason
    assert "ft_sensor" in fw.fault_reason
    assert io.truth.amp_setpoint_a == [pytest.approx(fw.safe_current_a, abs=1e-4)] * 2
    io.shutdown()


@pytest.mark.parametrize("sim, patch, needle", [
    ({"can": {"faults": {"silent": [[0.5, 9.0]]}}}, None, "old"),
    ({"can": {"faults": {"corrupt": [[0.5, 9.0]]}}}, None, "7 bytes"),
    ({"can": {"faults": {"error_frames": [[0.5, 9.0]]}}}, None, None),
    ({}, _enobufs, "No buffer space"),
    ({"serial": {"faults": {"garbage": [[0.5, 0.8]]}}}, None, None),
    ({"serial": {"faults": {"unplug": [[0.5, 9.0]]}}}, None, "ft_sensor"),
], ids=["silent", "corrupt", "error-frames", "enobufs", "garbage", "unplug"])
def test_no_telemetry_is_lost_under_wire_faults(tmp_path, caplog, sim, patch, needle):
    """Every cycle of the run — before, during and after the fault, the ramp and the hold —
    is one row of the log, one period apart; the fault is in the log's state column and the
    reason in the event log."""
    sim = {"realtime": False, **sim}
    config = parse_firmware({"firmware": {"scenario": "path"}, "scenario": {"backend": "can-sim"},
                             "sim": sim, "telemetry": {"enabled": True,
                                                       "folder": str(tmp_path / "log")}})
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    if patch:
        patch(io)
    fw = Firmware(config, io)
    fw.run(duration_s=1.0)
    io.shutdown()
    columns, data, _ = read_log(tmp_path / "log")
    assert fw.ring.dropped == 0 and fw.writer.written == fw.cycles == data.shape[0] >= 1000
    steps = np.diff(data[:, columns.index("t_s")])
    assert np.allclose(steps, 0.001, atol=1e-9)                 # no cycle missing
    states = data[:, columns.index("state")]
    current = data[:, columns.index("current_a_0")]
    if needle is None:                                          # survived
        # the self-test's cycles are logged too (they are the loop's own), then RUNNING
        assert fw.fault_reason is None
        assert set(states) == {STATE_CODES[State.SELFTEST], STATE_CODES[State.READY],
                               STATE_CODES[State.RUNNING]}
        assert states[-1] == STATE_CODES[State.RUNNING]
    else:
        assert needle in fw.fault_reason
        faulted = np.flatnonzero(states == STATE_CODES[State.FAULT])
        assert faulted.size and data[faulted[0], 0] - 0.5 <= 0.005
        assert current[-1] == pytest.approx(fw.safe_current_a)   # the hold, logged
        with caplog.at_level("WARNING", logger="casterbrake.firmware"):
            fw.drain_events()
        assert any("RUNNING -> FAULT" in r.getMessage() and needle in r.getMessage()
                   for r in caplog.records)


def test_error_passive_is_counted_and_survived():
    """Error-passive (error counter > 127, frames still flowing) is a warning: counted,
    reported in the summary, the robot keeps running; only bus-off faults."""
    def patch(io):
        _, client = io.truth.can
        real = client.bus

        class Passive:
            def __init__(self):
                self.state = can.BusState.ACTIVE

            def __getattr__(self, name):
                return getattr(real, name)
        client.bus = Passive()
        io.truth._passive = client.bus
    fw, io = _firmware(patch=patch)

    def hook(f):
        t = f.clock.now()
        io.truth._passive.state = (can.BusState.PASSIVE if 0.3 <= t < 0.4 or 0.6 <= t < 0.7
                                   else can.BusState.ACTIVE)
    fw.run(duration_s=1.0, on_cycle=hook)
    assert fw.fault_reason is None and fw.state is State.STOPPED
    assert io.truth.can[0].watchdog_trips == 0          # fed all along, self-test included
    diag = fw.summary()["devices"]["encoders"]
    assert diag["error_passive"] == 2 and diag["bus_state"] == "ACTIVE"
    io.shutdown()


def test_16_bit_counter_wrap_through_the_can_driver():
    """The node's wheel counters wrap at 2^16 within the first centimetres; odometry and the
    encoder-jump watchdog do not notice."""
    seen = []

    def patch(io):
        io.truth.wheel_glitch_counts[:] = [(1 << 16) - 300, (1 << 16) - 300]
    fw, io = _firmware(patch=patch)
    ph = io.truth.physics
    start = (ph.x_m, ph.y_m)

    errors = []

    def hook(f):
        seen.append(io.truth.can[1].wheel_counts[0])
        if f.state is State.RUNNING and f.clock.now() < 1.9:   # before the stop ramp
            errors.append(math.dist(f.controller.report.pose[:2], (ph.x_m, ph.y_m)))
    fw.run(duration_s=2.0, on_cycle=hook)
    assert fw.fault_reason is None
    assert max(seen) > (1 << 16) - 400 and min(seen) < 5000        # it did wrap
    assert math.dist(start, (ph.x_m, ph.y_m)) > 0.3
    assert max(errors) < 0.002
    io.shutdown()


# -------------------------------------------- what socketcan really reports, and frame loss


def _run_with(faults=None, patch=None, duration=1.0):
    fw, io = _firmware(faults, patch)
    seen = {}

    def watch(f):
        if f.state is State.FAULT and "t" not in seen:
            seen["t"] = f.clock.now()
    fw.run(duration_s=duration, on_cycle=watch)
    io.shutdown()
    return fw, io, seen.get("t")


def test_bus_off_from_the_kernels_error_frame_is_a_bus_error():
    """socketcan does not track `bus.state`: the kernel reports bus-off as an error frame
    with CAN_ERR_BUSOFF, which must fault the robot at once, not 20 ms later as stale."""
    fw, io, t = _run_with({"bus_off": [[0.5, 9.0]]})
    assert isinstance(fw.fault_error, BusError)
    assert "bus-off (error frame" in fw.fault_reason and t - 0.5 <= 0.002
    assert io.truth.amp_setpoint_a == [pytest.approx(fw.safe_current_a, abs=1e-4)] * 2


def test_error_passive_from_the_kernels_error_frames_is_counted_and_survived():
    fw, io, t = _run_with({"error_passive": [[0.3, 0.4], [0.6, 0.7]]})
    assert t is None and fw.fault_reason is None
    diag = fw.summary()["devices"]["encoders"]
    assert diag["error_passive"] == 2 and diag["bus_state"] == "ACTIVE"


def test_protocol_error_frames_are_only_counted():
    fw, io, t = _run_with({"error_frames": [[0.2, 0.4]]})
    assert t is None and io.truth.can[1].counters["error_frames"] >= 190


def test_a_receive_error_is_a_bus_error_not_a_crash():
    def patch(io):
        _, client = io.truth.can
        real = client.bus.recv

        def recv(timeout=None):
            if io.clock.now() >= 0.5:
                raise can.CanOperationError("Error receiving: Network is down [Error Code 100]")
            return real(timeout)
        client.bus.recv = recv
    fw, io, t = _run_with(patch=patch)
    assert isinstance(fw.fault_error, BusError)
    assert "Network is down" in fw.fault_reason and fw.state is State.STOPPED
    assert io.truth.amp_setpoint_a == [pytest.approx(fw.safe_current_a, abs=1e-4)] * 2


def _dropping(frame_id, from_s=0.5):
    def patch(io):
        _, client = io.truth.can
        real = client.bus.recv

        def recv(timeout=None):
            while True:
                msg = real(timeout)
                if msg is None or msg.arbitration_id != frame_id or io.clock.now() < from_s:
                    return msg
        client.bus.recv = recv
    return patch


@pytest.mark.parametrize("frame_id, role", [(p.ENCODER_PIVOTS_ID, "encoders"),
                                            (p.BRAKE_STATUS_ID, "brakes")])
def test_losing_one_kind_of_frame_is_stale(frame_id, role):
    """Pivot counts or amplifier status that stop coming age out like the wheel counts:
    steering on 0.5 s old pivot angles, or missing an amplifier fault, is not allowed."""
    fw, io, t = _run_with(patch=_dropping(frame_id))
    assert isinstance(fw.fault_error, StaleSample)
    assert fw.fault_reason.startswith(f"{role}:") and t - 0.5 <= 0.005


def test_setpoints_that_do_not_reach_the_node_are_a_fault():
    """The node in its own safe hold while the host believes it steers: every setpoint
    arrives with a bad CRC, the node's watchdog trips, and the host notices."""
    def patch(io):
        _, client = io.truth.can
        real = client.bus.send

        def send(msg, timeout=None):
            if msg.arbitration_id == p.BRAKE_SETPOINT_ID and io.clock.now() >= 0.5:
                msg = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                  data=bytes(msg.data[:7]) + bytes([msg.data[7] ^ 0xFF]))
            return real(msg, timeout)
        client.bus.send = send
    fw, io, t = _run_with(patch=patch)
    assert isinstance(fw.fault_error, DeviceFault)
    assert "own safe hold" in fw.fault_reason
    assert t - 0.5 <= 0.020 + 0.015          # the node's watchdog, then the grace reads


def test_encoder_status_bits_are_a_fault():
    def patch(io):
        node, _ = io.truth.can
        real = p.pack_encoder

        def pack(out, frame_id, c0, c1, tick, status):
            real(out, frame_id, c0, c1, tick, p.ENCODER_STATUS_SIGNAL_LOST
                 if io.clock.now() >= 0.5 else status)
        node_module = __import__("hal.sim.io_node", fromlist=["p"])
        node_module.p = types.SimpleNamespace(**{**vars(p), "pack_encoder": pack})
        io.truth._restore = lambda: setattr(node_module, "p", p)
    fw, io = _firmware(patch=patch)
    try:
        fw.run(duration_s=1.0)
    finally:
        io.truth._restore()
        io.shutdown()
    assert isinstance(fw.fault_error, DeviceFault)
    assert "a channel lost" in fw.fault_reason


def test_sequence_gaps_are_counted():
    """Every 10th wheel frame lost: each loss is one gap, and the robot carries on (a
    frame a millisecond late does not age the sample past its limit)."""
    def patch(io):
        _, client = io.truth.can
        real = client.bus.recv
        count = [0]

        def recv(timeout=None):
            while True:
                msg = real(timeout)
                if msg is None or msg.arbitration_id != p.ENCODER_WHEELS_ID:
                    return msg
                count[0] += 1
                if count[0] % 10:
                    return msg
        client.bus.recv = recv
    fw, io, t = _run_with(patch=patch)
    gaps = io.truth.can[1].counters["sequence_gaps"]
    assert t is None and 90 <= gaps <= 115


def test_the_receive_queue_is_drained_while_holding_in_fault():
    fw, io = _firmware({"corrupt": [[0.5, 0.6]]})
    node_bus = io.truth.can[1].bus
    fw.run(duration_s=3.0)
    assert fw.fault_reason and fw.state is State.STOPPED
    # 2.4 s in FAULT at 3 frames/ms: without draining ~7000 frames would be waiting
    waiting = 0
    while node_bus.recv(timeout=0.0) is not None:
        waiting += 1
    assert waiting < 20
    io.shutdown()


def test_invalid_measurements_from_the_sensor_are_corrupt_data():
    """The sensor's own status bits through the wire: an invalid-measurement frame (the sim
    flags a NaN sample so) faults with the status named."""
    config = parse_firmware({"firmware": {"scenario": "path"}, "scenario": {"backend": "can-sim"},
                             "sim": {"realtime": False, "faults": {"ft_nan": [[0.5, 0.6]]}},
                             "telemetry": {"enabled": False}})
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    fw.run(duration_s=1.0)
    io.shutdown()
    assert isinstance(fw.fault_error, CorruptData)
    assert "invalid measurements (status 0x0004)" in fw.fault_reason


def test_the_sensor_setup_is_answered_through_the_pty():
    fw, io = _serial_firmware({})
    fw.run(duration_s=0.2)
    sensor, _ = io.truth.serial
    assert [c[:1] for c in sensor.commands] == [b"I", b"C", b"c", b"f", b"R"]
    assert io.ft_sensor.identity == (sensor.NAME, str(sensor.SERIAL_NUMBER),
                                     sensor.FIRMWARE_VERSION)
    assert fw.fault_reason is None and sensor.streaming
    io.shutdown()


def test_a_sensor_that_does_not_answer_fails_the_selftest():
    fw, io = _serial_firmware({"mute": [[0.0, 9.0]]})
    fw.run(duration_s=1.0)
    assert "selftest" in fw.fault_reason and "no identity" in fw.fault_reason
    assert fw.state is State.STOPPED
    io.shutdown()


def _frozen_host_run(wall: str, freeze_s: float = 0.03):
    config = parse_firmware({"firmware": {"scenario": "path"}, "scenario": {"backend": "can-sim"},
                             "sim": {"realtime": True, "wall_clock": wall,
                                     "encoders": {"max_age_s": 0.02}, "ft": {"max_age_s": 0.02},
                                     "faults": {"freeze": [[0.8, freeze_s]]}},
                             "telemetry": {"enabled": False}}, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    try:
        fw.run(duration_s=1.2)
    finally:
        io.shutdown()
    return fw


@pytest.mark.parametrize("wall", ["virtual", pytest.param("monotonic", marks=pytest.mark.realtime)])
def test_a_host_frozen_after_its_wake_up_reads_fresh_frames(wall):
    """A real node goes on sending while the host is frozen (a VM steal, a page fault): the
    frames waiting after a 30 ms freeze are fresh. The simulated node lives in the host's
    thread, so the real-time sim clock lets it catch up when read late; without that, a
    freeze between the wake-up and the read aged the sample past its 20 ms limit (the one
    spurious FAULT in 20 real-time runs). On the virtual wall clock the freeze is exactly
    30 ms whatever the machine's load; on the host's clock (make test-realtime) it is a real
    sleep, and the machine may add its own lateness."""
    fw = _frozen_host_run(wall)
    assert fw.fault_reason is None, fw.fault_reason
    late = fw.lateness.summary()
    if wall == "virtual":
        assert late["max"] == pytest.approx(30_000, abs=1.0)     # the freeze, and only it
    else:
        assert 30_000 <= late["max"] < 50_000


def test_without_the_catch_up_a_frozen_host_would_read_stale_frames(monkeypatch):
    """The catch-up is what keeps the frozen host's frames fresh: without it (a clock read
    never lets the world catch up) the same 30 ms freeze ages the samples past 20 ms."""
    from hal.errors import StaleSample
    from hal.sim.backend import SimClock
    monkeypatch.setattr(SimClock, "CATCH_UP_S", 1.0)
    fw = _frozen_host_run("virtual")
    assert isinstance(fw.fault_error, StaleSample), fw.fault_reason


@pytest.mark.parametrize("realtime, wall, waits", [
    (False, "monotonic", True), (True, "virtual", True), (True, "monotonic", False)])
def test_the_sim_sensor_waits_for_the_pty_only_where_no_wall_clock_gives_the_kernel_time(
        realtime, wall, waits):
    """The simulated Bota device shares the host's thread: on the host's clock a wait for
    the kernel's pty hand-off of each frame (up to 50 ms of busy waiting once) made a
    58.9 ms gap and a FAULT, so there it never waits (the clock's own sleeps give the kernel
    its time); in simulated time and on the virtual wall clock nothing else does, so it
    waits. (The real-time consequence is in make test-realtime; this is its wiring.)"""
    config = parse_firmware({"firmware": {"scenario": "path"}, "scenario": {"backend": "can-sim"},
                             "sim": {"realtime": realtime, "wall_clock": wall},
                             "telemetry": {"enabled": False}}, "test")
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    try:
        device, host = io.truth.serial
        assert (device.host_port is not None) is waits
        if waits:
            assert device.host_port is host.port
    finally:
        io.shutdown()


def test_a_hidden_forger_is_seen_in_the_nodes_sequence_gaps():
    """A forger whose setpoints reach only the node, for 50 ms while the path needs little
    brake (the readback may not tell): the node's heartbeat counts setpoints out of our
    sequence, and the next heartbeat ends in FAULT."""
    fw, io = _firmware({"forged_hidden": [[0.55, 0.6]]})
    seen = {}
    try:
        fw.run(duration_s=1.0, on_cycle=lambda f: seen.setdefault("t", f.clock.now())
               if f.state is State.FAULT else None)
    finally:
        io.shutdown()
    assert isinstance(fw.fault_error, DeviceFault)
    assert "out of our sequence" in fw.fault_reason
    assert 0.55 <= seen["t"] <= 0.55 + 0.1 + 0.002          # within one heartbeat
