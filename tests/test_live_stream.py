"""The firmware's live stream (firmware_py/live.py) through the simulated robot: what a
reader gets, and that a reader's absence, slowness or death changes nothing for the loop or
the MCAP log."""

from __future__ import annotations

import json
import os
import socket
import threading

import numpy as np
import pytest

from firmware_py import live
from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware
from firmware_py.telemetry import read_log
from hal.registry import create_io


def _firmware(tmp_path, sock_path, writer="thread"):
    """The firmware with its live stream; the log and stream on a thread of its own
    process (``writer="thread"``: the LiveServer is there to look at) or in the log
    process (the default of the robot's config)."""
    config = parse_firmware({"firmware": {"scenario": "path"}, "sim": {"realtime": False},
                             "telemetry": {"enabled": True, "folder": str(tmp_path / "log"),
                                           "robot_id": "r7", "live_socket": str(sock_path),
                                           "writer": writer}},
                            "test")
    io_ = create_io(config.scenario.backend, config.scenario.params,
                    config.scenario.backend_options)
    return Firmware(config, io_), io_


class Reader(threading.Thread):
    """A bridge's side in a thread: every packet, parsed, until the firmware closes."""

    def __init__(self, path, read=True):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self.sock.connect(str(path))
        self.read = read
        self.packets = []
        self.width = 0

    def run(self):
        while True:
            try:
                packet = self.sock.recv(1 << 20)
            except OSError:
                return
            if not packet:
                return
            kind, content = live.parse_packet(packet, self.width)
            if kind == live.HELLO:
                self.width = len(content["columns"])
            self.packets.append((kind, content))

    def rows(self):
        parts = [np.frombuffer(c[1], dtype="<f8").reshape(c[0], self.width)
                 for k, c in self.packets if k == live.ROWS]
        return np.concatenate(parts) if parts else np.zeros((0, self.width))


def _until(condition, timeout_s=10.0):
    """Wait (wall time, bounded) for ``condition()``: the faster-than-real-time run waits
    for the log process, which runs in real time."""
    import time
    end = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.005)


def _run(fw, io_, seconds, hook=None):
    """``hook(k)`` with k the run's cycle count, from 1 (the self-test ran before)."""
    count = [0]

    def on_cycle(f):
        count[0] += 1
        hook(count[0])
    try:
        fw.run(duration_s=seconds, on_cycle=on_cycle if hook else None)
    finally:
        io_.shutdown()


@pytest.mark.parametrize("writer", ["thread", "process"])
def test_a_reader_gets_the_hello_every_row_the_events_and_the_status(tmp_path, writer):
    path = tmp_path / "live.sock"
    fw, io_ = _firmware(tmp_path, path, writer)
    readers = []

    def hook(k):
        if k == 1:
            _until(path.exists)                         # the log process is serving
            readers.append(Reader(path))
            readers[0].start()
            _until(lambda: readers[0].packets)         # the hello: the reader is in
    _run(fw, io_, 2.0, hook)
    reader = readers[0]
    reader.join(5.0)
    assert not reader.is_alive()                         # the firmware closed the stream
    kind, hello = reader.packets[0]
    assert kind == live.HELLO and hello["robot_id"] == "r7" and hello["protocol"] == 1
    columns, data, _ = read_log(tmp_path / "log")
    assert hello["columns"] == columns
    rows = reader.rows()
    assert fw.writer.live.dropped == 0
    # every row the log has, from the first the reader was there for, bit for bit
    first = int(np.searchsorted(data[:, 0], rows[0, 0]))
    assert len(rows) == len(data) - first and (rows == data[first:]).all()
    events = [c for k, c in reader.packets if k == live.EVENT]
    assert events[-1]["transition"] == ["RUNNING", "STOPPED", "duration"]
    statuses = [c for k, c in reader.packets if k == live.STATUS]
    assert statuses and statuses[0]["robot_id"] == "r7"
    assert statuses[-1]["state"] in ("READY", "RUNNING")


def test_a_stalled_reader_loses_messages_not_the_log(tmp_path):
    """A reader that connects and never reads: its buffer fills, the stream drops for it
    (counted), and the log still has every cycle."""
    path = tmp_path / "live.sock"
    fw, io_ = _firmware(tmp_path, path)
    stalled = []

    def hook(k):
        if k == 1:
            stalled.append(Reader(path))                 # never started: never reads
    _run(fw, io_, 12.0, hook)              # 3.4 MB of rows: more than its socket buffer
    assert fw.writer.live.dropped > 0
    assert fw.writer.written == fw.cycles and fw.writer.lost_on_disk == 0
    assert fw.fault_reason is None
    assert read_log(tmp_path / "log")[1].shape[0] == fw.cycles
    stalled[0].sock.close()


def test_a_reader_killed_mid_run_is_dropped_and_a_new_one_picks_the_stream_up(tmp_path):
    path = tmp_path / "live.sock"
    fw, io_ = _firmware(tmp_path, path)
    readers = []

    def hook(k):
        if k == 1:
            readers.append(Reader(path))
            readers[-1].start()
        elif k == 800:
            # kill -9 of the bridge: its socket closes with unread data in it
            readers[0].sock.shutdown(socket.SHUT_RDWR)
            readers[0].sock.close()
        elif k == 1600:
            readers.append(Reader(path))
            readers[-1].start()
    _run(fw, io_, 3.0, hook)
    second = readers[1]
    second.join(5.0)
    assert second.packets[0][0] == live.HELLO
    rows = second.rows()
    columns, data, _ = read_log(tmp_path / "log")
    assert len(rows) > 500 and rows[-1, 0] == data[-1, 0]
    assert fw.writer.live.accepted == 2 and fw.writer.written == fw.cycles
    assert fw.fault_reason is None


def test_a_stale_socket_is_replaced_and_a_file_that_is_no_socket_is_never_touched(tmp_path):
    path = tmp_path / "live.sock"
    stale = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    stale.bind(str(path))
    stale.close()                                        # left behind by a dead process
    server = live.LiveServer(str(path), robot_id="x", columns=["t_s"], units=["s"],
                             epoch_offset_ns=0, rate_hz=1000.0)
    server.start()
    assert server.listener is not None and oct(os.stat(path).st_mode & 0o777) == "0o660"
    other = live.LiveServer(str(path), robot_id="y", columns=["t_s"], units=["s"],
                            epoch_offset_ns=0, rate_hz=1000.0)
    other.start()                                        # a second firmware: refused
    assert other.listener is None and "another process" in other.last_error
    server.close()
    assert not path.exists()
    precious = tmp_path / "precious"
    precious.write_text("keep")
    third = live.LiveServer(str(precious), robot_id="z", columns=["t_s"], units=["s"],
                            epoch_offset_ns=0, rate_hz=1000.0)
    third.start()
    assert third.listener is None and precious.read_text() == "keep"


def test_a_firmware_whose_live_socket_cannot_be_made_runs_on(tmp_path):
    fw, io_ = _firmware(tmp_path, tmp_path / "no" / "such" / "folder" / "live.sock")
    _run(fw, io_, 0.5)
    assert fw.fault_reason is None and fw.writer.written == fw.cycles
    assert fw.writer.live.listener is None and fw.writer.live.errors == 1


@pytest.mark.parametrize("packet, width, match", [
    (b"", 1, "empty"), (b"R\x01", 1, "rows packet"), (b"R\x02\x00\x00\x00" + b"\x00" * 8, 1,
                                                      "for 2 rows"),
    (b"H{not json", 1, "not JSON"), (b"Zabc", 1, "unknown packet kind"),
    (b"S" + b"[" * 100000, 1, "not JSON")])
def test_malformed_packets_are_named(packet, width, match):
    with pytest.raises(ValueError, match=match):
        live.parse_packet(packet, width)


def test_a_log_process_that_dies_is_replaced_and_the_robot_never_notices(tmp_path):
    """kill -9 of the log process mid-run: a warning, no FAULT, the records it could not
    take counted as lost, a new process (a new run folder) after the respawn delay; both
    folders read back."""
    import signal
    import time
    fw, io_ = _firmware(tmp_path, tmp_path / "live.sock", writer="process")
    killed = []

    def hook(k):
        if k == 1:
            fw.writer.respawn_s = 0.1
        if k == 4000 and not killed:
            _until(lambda: fw.writer.written > 0)      # something of its own on disk
            os.kill(fw.writer._pid, signal.SIGKILL)
            killed.append(fw.writer._pid)
        if killed and fw.writer.children == 1 and k % 200 == 0:
            time.sleep(0.05)              # (wall time for the forwarder to respawn it)
        if k == 7000:
            _until(lambda: fw.writer.children == 2)
    _run(fw, io_, 8.0, hook)
    w = fw.writer
    assert fw.fault_reason is None and w.children == 2
    runs = sorted(p for p in (tmp_path / "log").iterdir())
    assert len(runs) == 2
    first = read_log(runs[0])[1]
    second = read_log(runs[1])[1]
    assert len(first) > 0 and len(second) > 0
    # what is lost is one stretch: the dead child's open chunk (≤ 1 s of log), what was in
    # its socket, and what came while there was none (counted)
    t1, t2 = first[:, 0], second[:, 0]
    assert (np.diff(t1) > 0).all() and (np.diff(t2) > 0).all() and t2[0] > t1[-1]
    assert t2[-1] == pytest.approx(fw.summary()["transitions"][-1][0], abs=0.01)
    assert t2[0] - t1[-1] < 3.0
    # counted lost: all the dead one was given and had not confirmed, and what came while
    # there was none; the rest is confirmed written; together, every record
    assert w.errors == 1 and w.written + w.lost_on_disk == fw.ring.head
    assert w.lost_on_disk >= fw.cycles - len(first) - len(second)
    warnings = []
    while not fw.events.empty():
        event = fw.events.get_nowait()
        if event[0] == "warning":
            warnings.append(event[1])
    assert any("log process" in text for text in warnings), warnings


def test_a_clean_stop_counts_every_record_and_no_error(tmp_path):
    fw, io_ = _firmware(tmp_path, tmp_path / "live.sock", writer="process")
    _run(fw, io_, 2.0)
    w = fw.writer
    assert w.errors == 0 and w.last_error is None, w.last_error
    assert w.written == fw.ring.head == fw.cycles and w.lost_on_disk == 0
    assert w._pid is None                                # reaped


@pytest.mark.parametrize("socket_buffer", [4 << 20, 8192])
def test_a_hung_log_process_is_killed_and_replaced(tmp_path, monkeypatch, socket_buffer):
    """SIGSTOP of the log process (it lives but takes nothing): after hang_s without a
    confirmation it is killed and replaced, with a warning; no FAULT; the stop is not
    held up by it."""
    import signal
    import time
    fw, io_ = _firmware(tmp_path, tmp_path / "live.sock", writer="process")
    stopped = []

    def hook(k):
        if k == 1:
            fw.writer.respawn_s = 0.1
            fw.writer.hang_s = 0.5
        if k == 2000 and not stopped:
            stopped.append(fw.writer._pid)
            os.kill(fw.writer._pid, signal.SIGSTOP)
        if stopped and k == 2500:
            _until(lambda: fw.writer.children == 2)
    started = time.monotonic()
    _run(fw, io_, 5.0, hook)
    assert time.monotonic() - started < 20
    w = fw.writer
    assert fw.fault_reason is None and w.children == 2 and w.errors == 1
    assert "hung" in w.last_error
    with pytest.raises(ProcessLookupError):
        os.kill(stopped[0], 0)                           # killed and reaped
    assert w.written + w.lost_on_disk == fw.ring.head
    runs = sorted((tmp_path / "log").iterdir())
    assert len(runs) == 2 and read_log(runs[1])[1].shape[0] > 0


def test_sigterm_to_the_whole_group_stops_cleanly_and_finishes_the_log(tmp_path):
    """systemd's stop (SIGTERM to every process of the unit) and Ctrl-C (SIGINT to the
    process group) reach the log process too: it ignores them, the firmware ramps to the
    hold, stops, hands over its summary, and the segment is finished (its summary section,
    read by the seeking reader); no log process is left."""
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    from mcap.reader import make_reader
    root = Path(__file__).resolve().parents[1]
    for sig in (signal.SIGTERM, signal.SIGINT):
        log = tmp_path / f"log-{sig.name}"
        proc = subprocess.Popen(
            [sys.executable, "-m", "tools.entry", "run", "--no-realtime", "--quiet",
             "--telemetry", str(log), "--live-socket", str(tmp_path / f"{sig.name}.sock"),
             "--summary", str(tmp_path / f"{sig.name}.json")],
            cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(root)},
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            _until(lambda log=log: any(log.glob("*/casterbrake-0000.mcap")), timeout_s=30)
            time.sleep(1.0)
            children = [int(p) for p in Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
                        .read_text().split()]
            assert children                                  # the log process
            os.killpg(proc.pid, sig)                         # the whole group
            out, err = proc.communicate(timeout=30)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0, err
        summary = json.loads((tmp_path / f"{sig.name}.json").read_text())
        t = summary["telemetry"]
        assert summary["state"] == "STOPPED" and summary["fault"] is None
        assert t["written"] == t["recorded"] == summary["cycles"] and t["disk_errors"] == 0
        for pid in children:
            assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(
                f"/proc/{pid}/status").read_text()
        segment = next(log.glob("*/casterbrake-0000.mcap"))
        with open(segment, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            assert reader.get_summary().statistics.message_count > summary["cycles"]
            names = {m.name for m in reader.iter_metadata()}
        assert {"casterbrake.run", "casterbrake.summary"} <= names
