"""The host's I/O node driver trusts a frame only as far as the node vouches for it: the
E2E CRC, a tick that advances, a receive stamp in the host clock's base. Frames here are
sent by hand on python-can's virtual bus, stamped as the kernel would stamp them."""

from __future__ import annotations

import uuid

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import io_node_protocol as p
from drivers.io_node_can import IoNodeClient
from drivers.source_time import CLOCK_SKEW


@pytest.fixture
def wire():
    channel = f"client-{uuid.uuid4().hex}"
    host = can.Bus(interface="virtual", channel=channel)
    node = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    yield IoNodeClient(host), node
    host.shutdown()
    node.shutdown()


def _encoders(node, tick, stamp_s, wheel=(0, 0), pivot=(0, 0), status=0):
    for frame_id, counts in ((p.ENCODER_WHEELS_ID, wheel), (p.ENCODER_PIVOTS_ID, pivot)):
        data = bytearray(8)
        p.pack_encoder(data, frame_id, counts[0], counts[1], tick, status)
        node.send(can.Message(arbitration_id=frame_id, is_extended_id=False, data=data,
                              timestamp=stamp_s))


def test_time_is_the_nodes_tick_at_the_least_delay_seen(wire):
    client, node = wire
    # ticks 1 ms apart, delivered with 0.4, 0.1 and 0.3 ms of delay, all polled late
    for tick, delay in ((100, 0.0004), (101, 0.0001), (102, 0.0003)):
        _encoders(node, tick, tick * 0.001 + 10.0 + delay)
    client.poll(now_s=10.2)          # a poll 100 ms late does not make the sample fresh
    assert client.encoder_tick == 102
    # (plus the skew allowance over the 1 ms since the least-delay frame)
    assert client.encoder_time_s == pytest.approx(10.102 + 0.0001 + 0.001 * CLOCK_SKEW, abs=1e-9)


def test_the_offset_may_grow_only_as_fast_as_two_crystals_drift(wire):
    client, node = wire
    _encoders(node, 0, 5.0)
    client.poll(5.0)
    # 10 s later every frame comes 2 ms later than its tick says: the offset follows at
    # CLOCK_SKEW, so the sample looks older than it is (safe), never younger
    _encoders(node, 10000, 15.002)
    client.poll(15.002)
    assert client.encoder_time_s == pytest.approx(15.0 + 10.0 * CLOCK_SKEW, abs=1e-9)


def test_a_repeated_frame_is_not_new_and_not_an_error(wire):
    """The same frame again (CAN's double reception, or a stuck node): counted, not new."""
    client, node = wire
    _encoders(node, 7, 1.007, wheel=(5, 5))
    client.poll(1.007)
    _encoders(node, 7, 1.008, wheel=(5, 5))
    client.poll(1.008)
    assert client.wheel_counts == [5, 5] and client.encoder_tick == 7
    assert client.counters["repeated"] == 2 and client.rejected == 0
    assert client.encoder_time_s == pytest.approx(1.007)


def test_the_same_tick_with_other_data_is_a_second_sender(wire):
    """A sender that puts its own frames on the bus with the node's next tick, ahead of the
    node's own: when the node's frame for that tick comes, the two disagree."""
    client, node = wire
    _encoders(node, 7, 1.007, wheel=(5, 5))
    _encoders(node, 8, 1.0075, wheel=(0, 0))        # the forger's, a little ahead
    _encoders(node, 8, 1.008, wheel=(85, 85))       # the node's own
    client.poll(1.008)
    assert client.rejected == 1 and "a second sender" in client.rejection


def test_a_tick_that_runs_ahead_of_the_arrivals_is_refused(wire):
    """A restarted node (its tick began again: half the time that looks like a jump
    forward), or a replay from one tick wrap (65.5 s) ago, runs ahead of the time its frames
    took to come."""
    client, node = wire
    _encoders(node, 40000, 40.0)
    client.poll(40.0)
    _encoders(node, 120, 40.05)          # the node restarted: tick 120, 50 ms later
    client.poll(40.05)
    assert client.rejected == 2 and "tick jumped" in client.rejection
    assert client.encoder_tick == 40000


def test_an_unsolicited_config_ack_is_refused(wire):
    client, node = wire
    data = bytearray(8)
    p.pack_config_ack(data, 1000, 0.0, 0, 5)       # watchdog 1 s, safe current 0 A
    node.send(can.Message(arbitration_id=p.NODE_CONFIG_ACK_ID, is_extended_id=False,
                          data=data, timestamp=1.0))
    client.poll(1.0)
    assert client.rejected == 1 and "reconfigured the I/O node" in client.rejection
    assert client.config_ack is None


def test_a_step_of_the_wall_clock_relearns_the_time_mapping(wire):
    """Frames stamped before a forward step of the wall clock, read after it, look 0.5 s
    old; the mapping follows the frames' own delays for 20 ms after the stamps' base moved,
    then takes the least delay again: the samples are fresh, nothing is refused."""
    client, node = wire
    for k in range(1, 4):                          # wall = monotonic + 100 s
        _encoders(node, k, 100.0 + 0.001 * k)
        client.poll(0.001 * k, bus_time_offset_s=-100.0)
    _encoders(node, 4, 100.004)                    # stamped before a 0.5 s forward step …
    client.poll(0.005, bus_time_offset_s=-100.5)   # … read after it
    for k in range(5, 40):
        _encoders(node, k, 100.5 + 0.001 * k)
        client.poll(0.001 * k, bus_time_offset_s=-100.5)
    assert client.rejected == 0
    assert client.encoder_time_s == pytest.approx(0.039, abs=1e-6)


def test_a_tick_that_goes_back_is_refused(wire):
    client, node = wire
    _encoders(node, 50, 1.05, wheel=(1, 1))
    _encoders(node, 48, 1.051, wheel=(7, 7))       # a replay of 2 ms ago
    client.poll(1.051)
    assert client.wheel_counts == [1, 1] and client.rejected == 2
    assert "out of order" in client.rejection and client.counters["out_of_order"] == 2


def test_ticks_unwrap_across_the_16_bit_wrap(wire):
    client, node = wire
    for k, tick in enumerate((65534, 65535, 0, 1)):
        _encoders(node, tick, 2.0 + 0.001 * k)
        client.poll(2.0 + 0.001 * k)
    assert client.encoder_tick == 65537 and client.rejected == 0


@pytest.mark.parametrize("mangle, needle", [
    (lambda m: m.data.__setitem__(2, m.data[2] ^ 4), "E2E CRC"),
    (lambda m: setattr(m, "arbitration_id", p.ENCODER_PIVOTS_ID), "E2E CRC"),
    (lambda m: setattr(m, "data", m.data[:7]), "7 bytes"),
    (lambda m: setattr(m, "timestamp", m.timestamp + 0.01), "in the future"),
])
def test_frames_that_fail_their_checks_are_refused(wire, mangle, needle):
    client, node = wire
    data = bytearray(8)
    p.pack_encoder(data, p.ENCODER_WHEELS_ID, 3, 3, 9, 0)
    msg = can.Message(arbitration_id=p.ENCODER_WHEELS_ID, is_extended_id=False, data=data,
                      timestamp=1.0)
    mangle(msg)
    node.send(msg)
    client.poll(1.0)
    assert client.rejected == 1 and needle in client.rejection
    assert client.ticks == [-1] * 5


def test_a_setpoint_from_another_sender_is_refused(wire):
    client, node = wire
    data = bytearray(8)
    p.pack_setpoint(data, 0.0, 0.0, 1, True)      # valid in every respect but its sender
    node.send(can.Message(arbitration_id=p.BRAKE_SETPOINT_ID, is_extended_id=False, data=data))
    client.poll(1.0)
    assert client.rejected == 1 and "another sender of frame 0x200" in client.rejection


def test_status_bits_of_every_frame_of_a_poll_count(wire):
    client, node = wire
    for tick, faults, state in ((1, 2, p.NODE_FAULT), (2, 0, p.NODE_ACTIVE)):
        data = bytearray(8)
        p.pack_status(data, 0.1, 0.1, tick, faults, 0, state)
        node.send(can.Message(arbitration_id=p.BRAKE_STATUS_ID, is_extended_id=False,
                              data=data, timestamp=1.0))
    client.poll(1.0)
    assert client.faults == [0, 0] and client.faults_seen == 2 and client.node_fault_seen


@settings(max_examples=50, deadline=None)
@given(st.lists(st.integers(-3, 3), min_size=1, max_size=40))
def test_whatever_the_order_the_newest_tick_never_goes_back(steps):
    """Property: over any sequence of ticks (repeats, replays, gaps), the accepted tick
    only increases and every frame is new, repeated or refused."""
    channel = f"prop-{uuid.uuid4().hex}"
    host = can.Bus(interface="virtual", channel=channel)
    node = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    try:
        client = IoNodeClient(host)
        tick, newest, t = 1000, -1, 1.0
        for d in steps:
            tick += d
            t += 0.001
            _encoders(node, tick & 0xFFFF, t)
            before = (client.counters["repeated"], client.rejected)
            client.poll(t)
            got = client.ticks[0]
            assert got >= newest
            if got > newest:
                newest = got
                assert got == tick
            else:
                assert (client.counters["repeated"], client.rejected) != before
    finally:
        host.shutdown()
        node.shutdown()
