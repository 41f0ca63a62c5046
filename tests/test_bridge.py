"""The bridge against a hostile or silent stream, and the fleet against two robots of one
id: in process, with a fake firmware end on an AF_UNIX socket the test owns."""

from __future__ import annotations

import json
import math
import socket
import struct
import threading

import pytest

from firmware_py import live
from waiting import ManualClock, wait_for

pytest.importorskip("zenoh")
pytest.importorskip("foxglove")

from tools import bridge as bridge_mod  # noqa: E402
from tools import fleet  # noqa: E402

COLUMNS = ["t_s", "state", "mode", "x_m", "y_m", "heading_rad", "vx_m_s"]
UNITS = ["s", "", "", "m", "m", "rad", "m/s"]


def _hello(**over):
    h = {"protocol": 1, "robot_id": "r1", "columns": COLUMNS, "units": UNITS,
         "rate_hz": 1000.0, "epoch_offset_ns": 1_797_000_000_000_000_000, "pid": 1}
    h.update(over)
    return live.HELLO + json.dumps(h).encode()


def _rows(*times):
    body = b"".join(struct.pack("<7d", t, 3, 1, 0.1 * t, 0.0, 0.0, 0.5) for t in times)
    return live.ROWS + struct.pack("<I", len(times)) + body


@pytest.fixture
def stream(tmp_path):
    path = tmp_path / "live.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    listener.bind(str(path))
    listener.listen(1)
    clock = ManualClock()
    b = bridge_mod.Bridge(str(path), None, foxglove_server=True, host="127.0.0.1", port=0,
                          zenoh_config=None, retry_s=0.05, clock=clock)
    b.start()
    thread = threading.Thread(target=b.run, daemon=True)
    thread.start()
    listener.settimeout(60)
    conn, _ = listener.accept()
    yield b, conn, thread, clock
    b.stop()
    thread.join(60)
    b.close()
    conn.close()
    listener.close()


# The bridge takes packets in order on its thread, counting each as it begins on it: the
# tests wait for the last one's effect, which also says every earlier one was taken.

def _send_status(b, conn, packet):
    """Send a status packet and wait until the bridge has taken it (its status is a new
    one: every packet sent before it was taken too)."""
    before = b.status
    conn.send(packet)
    wait_for(lambda: b.status is not before, what="the bridge taking the status")


def _send_rows(b, conn, packet, clock):
    """Send a rows packet and wait until the bridge has taken it (its cycle records are
    as fresh as ``clock`` says)."""
    conn.send(packet)
    wait_for(lambda: b.last_rows == clock(), what="the bridge taking the rows")


def test_hostile_packets_are_counted_and_the_bridge_serves_on(stream):
    b, conn, thread, _ = stream
    hostile = [
        b"\xff garbage", b"R\x01\x00",                    # not a packet
        _rows(0.001),                                      # rows before any hello
        _hello(robot_id="**"), _hello(robot_id=""),        # not robot ids (Zenoh keys)
        _hello(robot_id="a/b"), _hello(robot_id="r1\n"), _hello(epoch_offset_ns=10 ** 30),
        _hello(columns=["x"], units=[""]),                 # no t_s
        _hello(), _rows(float("nan")), _rows(-1e10), _rows(1e12),
        live.EVENT + json.dumps({"t_s": math.inf, "level": 2, "text": "x"}).encode()
        .replace(b"Infinity", b"1e999"),
        live.EVENT + json.dumps({"t_s": 1.0, "level": 99, "text": "x"}).encode(),
        live.STATUS + b"[1, 2]", live.STATUS + b"[" * 100000,
    ]
    for packet in hostile:
        conn.send(packet)
    good = [_rows(0.001, 0.002, 0.003), live.STATUS + json.dumps(
        {"robot_id": "r1", "state": "RUNNING", "mode": "RUNNING"}).encode(),
        live.EVENT + json.dumps({"t_s": 0.002, "level": 2, "text": "ok",
                                 "transition": ["READY", "RUNNING", "start"]}).encode()]
    for packet in good:
        conn.send(packet)
    wait_for(lambda: b.last_event == "ok", what="the bridge taking the last packet")
    assert thread.is_alive() and b.packets == len(hostile) + len(good)
    assert b.bad_packets == len(hostile) - 1                 # all but the good hello
    assert b.rows == 3 and b.robot_id == "r1" and b.last_event == "ok"
    assert b.fleet_status()["state"] == "RUNNING"


def test_a_stream_without_cycles_is_stale_not_running(stream):
    """A frozen firmware: its status may still come (an old one, or from a thread that
    lives on), but no cycle records: STALE after ``STALE_S`` (on the bridge's clock,
    driven here by hand), with the last state; rows again make it fresh."""
    b, conn, _, clock = stream
    status = live.STATUS + json.dumps({"robot_id": "r1", "state": "RUNNING",
                                       "mode": "RUNNING"}).encode()
    conn.send(_hello())
    conn.send(_rows(0.001, 0.002))
    _send_status(b, conn, status)
    assert b.rows == 2
    assert b.fleet_status()["state"] == "RUNNING" and b.fleet_status()["age_s"] == 0.0
    # statuses, no rows, for just under the limit: still what the firmware said
    for _ in range(5):
        clock.advance((bridge_mod.STALE_S - 0.01) / 5)
        _send_status(b, conn, status)
    almost = b.fleet_status()
    assert almost["state"] == "RUNNING" and "why" not in almost, almost
    assert almost["age_s"] == pytest.approx(bridge_mod.STALE_S, abs=0.05)
    clock.advance(0.02)                                      # past it: a status is no news
    _send_status(b, conn, status)
    stale = b.fleet_status()
    assert stale["state"] == "STALE" and "last state RUNNING" in stale["why"]
    assert stale["age_s"] >= bridge_mod.STALE_S
    _send_rows(b, conn, _rows(0.003), clock)                 # cycles again: fresh
    assert b.fleet_status()["state"] == "RUNNING" and b.fleet_status()["age_s"] == 0.0


def test_two_robots_with_one_id_are_two_rows_flagged(tmp_path):
    import zenoh

    from tools import zenoh_net

    class Args:
        zenoh_config = None
        no_multicast = True
        zenoh_connect: list[str] = []
        zenoh_listen: list[str] = []
    ports = []
    for _ in range(2):
        s = socket.socket()
        s.bind(("127.0.0.1", 0))
        ports.append(s.getsockname()[1])
        s.close()
    bridges = []
    try:
        for k, port in enumerate(ports):
            args = Args()
            args.zenoh_listen = [f"tcp/127.0.0.1:{port}"]
            clock = ManualClock()
            b = bridge_mod.Bridge(str(tmp_path / f"none{k}.sock"), "raspberrypi",
                                  foxglove_server=False, host="127.0.0.1", port=0,
                                  zenoh_config=zenoh_net.session_config(args), retry_s=1.0,
                                  clock=clock)
            b.start()
            b.status = {"robot_id": "raspberrypi", "state": ["FAULT", "RUNNING"][k],
                        "mode": "", "fault": "encoders: stale" if k == 0 else None}
            b.last_rows = clock()              # (rows just now; its clock stands still)
            bridges.append(b)
        args = Args()
        args.zenoh_connect = [f"tcp/127.0.0.1:{p}" for p in ports]
        session = zenoh.open(zenoh_net.session_config(args, listen_by_default=False))
        try:
            # Zenoh learns the other sessions in its first moments: ask until both answered
            def both():
                found = fleet.query(session, 1.0)
                return found if len(found) >= 2 else None
            robots = wait_for(both, timeout_s=60, interval_s=0.05,
                              what="both bridges answering the fleet's query")
            assert len(robots) == 2, robots
            assert {r["state"] for r in robots} == {"FAULT", "RUNNING"}
            assert all(r["duplicate_id"] for r in robots)
            assert "DUPLICATE ID" in fleet.table(robots)
        finally:
            session.close()
    finally:
        for b in bridges:
            b.close()
