"""Three simulated robots, a bridge each, a fleet table and a Foxglove client — as separate
processes, the way they run on robots and laptops. Zenoh on loopback only, multicast
scouting off: each bridge listens on its own port and the fleet connects to all three."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_py import log_channels as lc
from foxglove_ws_client import FoxgloveClient

pytest.importorskip("zenoh")
pytest.importorskip("foxglove")
CLI = [sys.executable, "-m", "tools.entry"]
ROOT = Path(__file__).resolve().parents[1]


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _wait_for(path: Path, timeout_s: float = 20.0) -> dict:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if path.exists():
            return json.loads(path.read_text())
        time.sleep(0.05)
    raise TimeoutError(f"{path} not written in {timeout_s} s")


def _stop(procs: list[subprocess.Popen]) -> list[tuple[int | None, str]]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    out = []
    for p in procs:
        try:
            stdout, stderr = p.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            stdout, stderr = p.communicate()
        out.append((p.returncode, stdout + stderr))
    return out


@pytest.fixture
def fleet(tmp_path):
    ids = ["ward-a", "ward-b", "dock-1"]
    zenoh_ports = _free_ports(3)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    robots, bridges = [], []
    try:
        for k, rid in enumerate(ids):
            robots.append(subprocess.Popen(
                CLI + ["run", "--backend", "sim", "--duration", "60", "--robot-id", rid,
                       "--live-socket", str(tmp_path / f"{rid}.sock"),
                       "--telemetry", str(tmp_path / f"log-{rid}"), "--quiet",
                       "--no-realtime"],
                cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True))
            bridges.append(subprocess.Popen(
                CLI + ["bridge", "--socket", str(tmp_path / f"{rid}.sock"), "--robot-id", rid,
                       "--port", "0", "--no-multicast",
                       "--zenoh-listen", f"tcp/127.0.0.1:{zenoh_ports[k]}",
                       "--ready-file", str(tmp_path / f"{rid}.ready")],
                cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True))
        ready = {rid: _wait_for(tmp_path / f"{rid}.ready") for rid in ids}
        yield ids, zenoh_ports, ready, robots, bridges
    finally:
        results = _stop(bridges + robots)
        for _code, text in results:
            assert "Traceback" not in text, text


def test_three_robots_on_the_fleet_table_and_a_foxglove_client_live(fleet, tmp_path):
    ids, zenoh_ports, ready, robots, bridges = fleet
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    connect = [a for p in zenoh_ports for a in ("--zenoh-connect", f"tcp/127.0.0.1:{p}")]
    deadline = time.monotonic() + 30
    listed: list[dict] = []
    while time.monotonic() < deadline:
        done = subprocess.run(CLI + ["fleet", "--once", "--json", "--no-multicast",
                                     "--timeout", "3", "--expect", "3", *connect],
                              cwd=tmp_path, env=env, capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 0, done.stderr
        listed = json.loads(done.stdout)
        if len(listed) == 3 and all(r["state"] not in ("OFFLINE",) for r in listed):
            break
        time.sleep(0.5)
    assert sorted(r["robot_id"] for r in listed) == sorted(ids)
    for r in listed:
        assert r["state"] in ("SELFTEST", "READY", "RUNNING", "FAULT", "STOPPED"), r
        assert r["loop_p99_us"] is not None and r["uptime_s"] > 0
    # the table form lists them too
    table = subprocess.run(CLI + ["fleet", "--once", "--no-multicast", "--expect", "3",
                                  "--timeout", "3", *connect], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=60).stdout
    assert all(rid in table for rid in ids)

    # a Foxglove client on the first robot's bridge: the channels of the MCAP log, live
    client = FoxgloveClient("127.0.0.1", ready[ids[0]]["port"])
    try:
        assert client.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
        channels = client.wait_for_topics({lc.STATE_TOPIC, lc.CYCLE_TOPIC, lc.TF_TOPIC})
        state = channels[lc.STATE_TOPIC]
        assert state["schemaName"] == "casterbrake.State" and state["encoding"] == "json"
        cycle = channels[lc.CYCLE_TOPIC]
        assert cycle["encoding"] == "cdr" and cycle["schemaEncoding"] == "ros2msg"
        assert "float64 x_m  # [m]" in cycle["schema"]
        client.subscribe(1, int(state["id"]))
        client.subscribe(2, int(cycle["id"]))
        got = client.messages(1, 3, timeout_s=15)
        states = [json.loads(payload) for _, payload in got]
        assert {s["robot_id"] for s in states} == {ids[0]}
        assert all(s["state"] in ("RUNNING", "FAULT", "READY", "SELFTEST") for s in states)
        rows = client.messages(2, 50, timeout_s=15)
        fields = [line for line in cycle["schema"].splitlines()
                  if line.startswith("float64 ")]
        assert {p[:4] for _, p in rows} == {lc.CDR_LE}
        assert {len(p) for _, p in rows} == {4 + 8 * len(fields)}
        times = [t for t, _ in rows]
        assert times == sorted(times) and abs(times[-1] / 1e9 - time.time()) < 30
    finally:
        client.close()


def test_kill_9_of_the_bridge_mid_run_leaves_the_loop_and_its_log_whole(tmp_path):
    """The bridge killed outright while the firmware runs in real time: the firmware's log
    has every cycle (nothing dropped in the loop or on disk), no FAULT, and a bridge
    started again picks the stream up."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sock = tmp_path / "r.sock"
    summary = tmp_path / "summary.json"
    robot = subprocess.Popen(
        CLI + ["run", "--backend", "sim", "--duration", "6", "--robot-id", "r",
               "--live-socket", str(sock), "--telemetry", str(tmp_path / "log"), "--quiet",
               "--no-realtime", "--summary", str(summary)],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    port = _free_ports(1)[0]

    def bridge(name):
        return subprocess.Popen(
            CLI + ["bridge", "--socket", str(sock), "--robot-id", "r", "--port", "0",
                   "--no-multicast", "--zenoh-listen", f"tcp/127.0.0.1:{port}",
                   "--ready-file", str(tmp_path / name)],
            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = bridge("1.ready")
    second = None
    try:
        _wait_for(tmp_path / "1.ready")
        time.sleep(1.5)
        first.kill()                                      # SIGKILL: no goodbye
        first.wait(10)
        time.sleep(0.5)
        second = bridge("2.ready")
        _wait_for(tmp_path / "2.ready")
        deadline = time.monotonic() + 20
        status: dict = {}
        while time.monotonic() < deadline:
            done = subprocess.run(CLI + ["fleet", "--once", "--json", "--no-multicast",
                                         "--expect", "1", "--timeout", "2",
                                         "--zenoh-connect", f"tcp/127.0.0.1:{port}"],
                                  cwd=tmp_path, env=env, capture_output=True, text=True,
                                  timeout=60)
            found = json.loads(done.stdout or "[]")
            if found and found[0]["state"] == "RUNNING" and found[0]["bridge"]["rows"] > 0:
                status = found[0]
                break
            time.sleep(0.3)
        assert status, "the restarted bridge never served the stream"
        stdout, stderr = robot.communicate(timeout=30)      # its --duration ends it
        assert robot.returncode == 0, stdout + stderr
    finally:
        _stop([p for p in (first, second, robot) if p is not None])
    result = json.loads(summary.read_text())
    t = result["telemetry"]
    assert result["fault"] is None
    assert t["written"] == t["recorded"] == result["cycles"]
    assert t["dropped_in_loop"] == 0 and t["lost_on_disk"] == 0
    assert t["live"]["accepted"] == 2
    from firmware_py.telemetry import read_log
    assert read_log(tmp_path / "log")[1].shape[0] == result["cycles"]
