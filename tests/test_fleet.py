"""Three simulated robots, a bridge each, a fleet table and a Foxglove client — as separate
processes, the way they run on robots and laptops. Zenoh on loopback only, multicast
scouting off: each bridge listens on its own port and the fleet connects to all three.

The robots run in real time, so on a busy machine one may FAULT (a late sample): the fleet
test is about the processes finding and serving each other, and waits for each event (a
ready file, an answer, a message) with a timeout a machine loaded on every core meets; the
kill -9 test's no-FAULT, nothing-lost verdict runs in make test-realtime."""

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
from waiting import wait_for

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


# a process's start (an interpreter, Zenoh, the Foxglove server) on a busy machine
START_TIMEOUT_S = 120.0


def _ready(path: Path) -> dict:
    """What a bridge writes once serving (its port, robot id, socket; written atomically)."""
    return json.loads(wait_for(lambda: path.exists() and path.read_text(),
                               timeout_s=START_TIMEOUT_S, interval_s=0.02,
                               what=f"the bridge's {path.name}"))


def _fleet(args: list[str], cwd: Path, env: dict) -> list[dict]:
    """``casterbrake fleet --once --json`` with ``args``: the robots that answered."""
    done = subprocess.run(CLI + ["fleet", "--once", "--json", "--no-multicast", *args],
                          cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _stop(procs: list[subprocess.Popen]) -> list[tuple[int | None, str]]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    out = []
    for p in procs:
        try:
            stdout, stderr = p.communicate(timeout=60)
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
    started = time.time()
    try:
        for k, rid in enumerate(ids):
            # (a duration only as a bound: the test ends them)
            robots.append(subprocess.Popen(
                CLI + ["run", "--backend", "sim", "--duration", "900", "--robot-id", rid,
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
        ready = {rid: _ready(tmp_path / f"{rid}.ready") for rid in ids}
        yield ids, zenoh_ports, ready, started
    finally:
        results = _stop(bridges + robots)
        for _code, text in results:
            assert "Traceback" not in text, text


def test_three_robots_on_the_fleet_table_and_a_foxglove_client_live(fleet, tmp_path):
    ids, zenoh_ports, ready, started = fleet
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    connect = [a for p in zenoh_ports for a in ("--zenoh-connect", f"tcp/127.0.0.1:{p}")]

    def all_three_live():
        # each bridge answers OFFLINE until its firmware's stream and status came, STALE
        # while its cycle records are late: wait until all three are past that
        listed = _fleet(["--timeout", "10", "--expect", "3", *connect], tmp_path, env)
        live = len(listed) == 3 and all(r["state"] not in ("OFFLINE", "STALE")
                                        for r in listed)
        return listed if live else None
    listed = wait_for(all_three_live, timeout_s=START_TIMEOUT_S, interval_s=0.1,
                      what="the three robots live on the fleet table")
    assert sorted(r["robot_id"] for r in listed) == sorted(ids)
    for r in listed:
        assert r["state"] in ("SELFTEST", "READY", "RUNNING", "FAULT", "STOPPED"), r
        assert r["loop_p99_us"] is not None and r["uptime_s"] > 0

    # the table form lists them too
    def table():
        text = subprocess.run(CLI + ["fleet", "--once", "--no-multicast", "--expect", "3",
                                     "--timeout", "10", *connect], cwd=tmp_path, env=env,
                              capture_output=True, text=True, timeout=120).stdout
        return text if all(rid in text for rid in ids) else None
    wait_for(table, timeout_s=START_TIMEOUT_S, interval_s=0.1,
             what="the three robots in the fleet's table")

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
        got = client.messages(1, 3)
        states = [json.loads(payload) for _, payload in got]
        assert {s["robot_id"] for s in states} == {ids[0]}
        assert all(s["state"] in ("RUNNING", "FAULT", "READY", "SELFTEST") for s in states)
        rows = client.messages(2, 50)
        fields = [line for line in cycle["schema"].splitlines()
                  if line.startswith("float64 ")]
        assert {p[:4] for _, p in rows} == {lc.CDR_LE}
        assert {len(p) for _, p in rows} == {4 + 8 * len(fields)}
        # log times are the time of day (the run's epoch offset applied): each cycle's, so
        # after the robots started and never in the future, however late they came (2 s:
        # the monotonic and the wall clock may drift apart that much at most)
        times = [t for t, _ in rows]
        assert times == sorted(times)
        assert started - 2 <= times[0] / 1e9 and times[-1] / 1e9 <= time.time() + 2
    finally:
        client.close()


@pytest.mark.realtime
def test_kill_9_of_the_bridge_mid_run_leaves_the_loop_and_its_log_whole(tmp_path):
    """The bridge killed outright while the firmware runs in real time: the firmware's log
    has every cycle (nothing dropped in the loop or on disk), no FAULT, and a bridge
    started again picks the stream up.

    Real time (make test-realtime): no FAULT and every record on disk are verdicts of a
    machine that keeps up with the 1 kHz loop. The same on the simulated clock, in the
    default suite, through the log process and on a thread (tests/test_live_stream.py):
    test_a_reader_killed_mid_run_is_dropped_and_a_new_one_picks_the_stream_up."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sock = tmp_path / "r.sock"
    summary = tmp_path / "summary.json"
    # (a duration only as a bound: a SIGTERM ends it once the second bridge served)
    robot = subprocess.Popen(
        CLI + ["run", "--backend", "sim", "--duration", "120", "--robot-id", "r",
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
    def serving():
        found = _fleet(["--expect", "1", "--timeout", "10",
                        "--zenoh-connect", f"tcp/127.0.0.1:{port}"], tmp_path, env)
        ok = found and found[0]["state"] == "RUNNING" and found[0]["bridge"]["rows"] > 0
        return found[0] if ok else None

    first = bridge("1.ready")
    second = None
    try:
        _ready(tmp_path / "1.ready")
        wait_for(serving, timeout_s=START_TIMEOUT_S, interval_s=0.1,
                 what="the first bridge serving the stream")
        first.kill()                                      # SIGKILL: no goodbye
        first.wait(60)
        second = bridge("2.ready")
        _ready(tmp_path / "2.ready")
        wait_for(serving, timeout_s=START_TIMEOUT_S, interval_s=0.1,
                 what="the restarted bridge serving the stream")
        robot.send_signal(signal.SIGTERM)                  # systemd's stop: a clean one
        stdout, stderr = robot.communicate(timeout=60)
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
