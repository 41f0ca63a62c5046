"""The firmware's live stream (firmware_py/live.py) through the simulated robot: what a
reader gets, and that a reader's absence, slowness or death changes nothing for the loop or
the MCAP log."""

from __future__ import annotations

import json
import os
import signal
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

from firmware_py import live, log_process
from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware
from firmware_py.telemetry import read_log
from hal.registry import create_io
from waiting import ManualClock, wait_for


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


# The log process runs at nice 10: on a machine busy on every core it gets little of a CPU,
# and its cold start alone (an interpreter, numpy) can take seconds. Waits on it get this.
CHILD_TIMEOUT_S = 120.0


@pytest.fixture
def forwarders(monkeypatch):
    """Every LogForwarder the firmware makes in the test supervises its log process on a
    :class:`ManualClock` of its own (``w.clock``: no hang or respawn unless the test moves
    it), waits up to CHILD_TIMEOUT_S for the child's last report, and counts its cycles
    (``w.test_cycles``). The list of those made; a log process a failed test left (stopped,
    or its forwarder blocked) is killed at the end."""
    made = []

    class Forwarder(log_process.LogForwarder):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, clock=ManualClock(), finish_s=CHILD_TIMEOUT_S, **kwargs)
            self.test_cycles = 0
            made.append(self)

        def _cycle(self):
            super()._cycle()
            self.test_cycles += 1

    # (the firmware imports it when it makes its writer)
    monkeypatch.setattr(log_process, "LogForwarder", Forwarder)
    yield made
    for w in made:
        w._stop.set()
        pid = w._pid
        if pid is not None:
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass


def _after_cycles(w, n=2):
    """Wait until the forwarder ``w`` has run ``n`` more cycles (with n ≥ 2, at least one
    of them wholly after the call: it has looked at its clock as it stands now)."""
    start = w.test_cycles
    wait_for(lambda: w.test_cycles >= start + n, what=f"{n} cycles of the log forwarder")


def _reported(w):
    """The forwarder's current log process has sent its first report."""
    return "received" in w.counters


def _events(fw):
    """The firmware's events, taken from its queue."""
    out = []
    while not fw.events.empty():
        out.append(fw.events.get_nowait())
    return out


def _gone(pid):
    """The process is gone, or dead and not yet reaped (a zombie)."""
    try:
        return "zombie" in Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True


class Reader(threading.Thread):
    """A bridge's side in a thread: every packet, parsed, until the firmware closes."""

    def __init__(self, path, read=True):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            self.sock.connect(str(path))
        except OSError:
            self.sock.close()
            raise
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


def _respawn(w, seen):
    """The respawn delay on the test's clock: no new log process 10 ms before it
    (``seen["children_before_respawn"]``), a second one, reporting, 10 ms after."""
    w.clock.advance(w.respawn_s - 0.01)
    _after_cycles(w)
    seen["children_before_respawn"] = w.children
    w.clock.advance(0.02)
    wait_for(lambda: w.children == 2 and _reported(w), timeout_s=CHILD_TIMEOUT_S,
             what="a new log process, reporting")


def _run(fw, io_, seconds, hook=None, paced=False):
    """``hook(k)`` with k the run's cycle count, from 1 (the self-test ran before).

    ``paced``: every packet of rows (64 cycles), the loop waits until the log process has
    taken all it was given. A loop stepped as fast as it computes outruns a log process
    the machine starves (it runs at nice 10), and whether its socket then holds the backlog
    depends on the kernel's ``net.core.wmem_max`` (4 MiB here, 212992 on a stock kernel):
    a verdict of nothing lost is about the accounting, not about that race."""
    count = [0]

    def on_cycle(f):
        count[0] += 1
        if hook:
            hook(count[0])
        w = f.writer
        if paced and count[0] % 64 == 0 and getattr(w, "_sock", None) is not None:
            wait_for(lambda: w._sock is None or (w._taken == w._sent
                                                 and w._sent + w.lost_in_transfer
                                                 >= f.ring.head - 64),
                     timeout_s=CHILD_TIMEOUT_S, what="the log process taking its records")
    try:
        fw.run(duration_s=seconds, on_cycle=on_cycle if hook or paced else None)
    finally:
        io_.shutdown()


def _connect(path, readers):
    """A reader on the stream at ``path``, in once it has the hello (the firmware's loop,
    blocked in its hook meanwhile, records nothing it could miss)."""
    def connected():
        # the socket file is there from its bind, but refuses until the listen that follows
        try:
            return Reader(path)
        except (FileNotFoundError, ConnectionRefusedError):
            return None
    reader = wait_for(connected, timeout_s=CHILD_TIMEOUT_S, what="the live socket listening")
    reader.start()
    wait_for(lambda: reader.packets, timeout_s=CHILD_TIMEOUT_S, what="the hello")
    readers.append(reader)


@pytest.mark.parametrize("writer", ["thread", "process"])
def test_a_reader_gets_the_hello_every_row_the_events_and_the_status(tmp_path, writer,
                                                                     forwarders):
    path = tmp_path / "live.sock"
    fw, io_ = _firmware(tmp_path, path, writer)
    readers = []

    def hook(k):
        if k == 1:
            _connect(path, readers)
            # a status while the robot runs (one comes at once to a reader that just came,
            # or with the firmware's next, once a second)
            wait_for(lambda: any(kind == live.STATUS for kind, _ in readers[0].packets),
                     timeout_s=CHILD_TIMEOUT_S, what="a status")
    _run(fw, io_, 2.0, hook)
    reader = readers[0]
    reader.join(60)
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
    # (a later one may be the stop's: how many come depends on the wall time the run took)
    statuses = [c for k, c in reader.packets if k == live.STATUS]
    assert statuses[0]["robot_id"] == "r7" and statuses[0]["state"] in ("READY", "RUNNING")
    states = [s["state"] for s in statuses]
    assert set(states) <= {"READY", "RUNNING", "STOPPED"}
    assert states == sorted(states, key=["READY", "RUNNING", "STOPPED"].index)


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


@pytest.mark.parametrize("writer", ["thread", "process"])
def test_a_reader_killed_mid_run_is_dropped_and_a_new_one_picks_the_stream_up(tmp_path, writer,
                                                                            forwarders):
    """kill -9 of the bridge mid-run (its socket closed with unread data in it), then a
    bridge started again: the loop and the log lose nothing (every cycle on disk, none
    dropped in the loop or on the way, no FAULT), and the new reader gets the hello and
    every row from its start to the end. (The same through real processes in real time:
    tests/test_fleet.py, make test-realtime.)"""
    path = tmp_path / "live.sock"
    fw, io_ = _firmware(tmp_path, path, writer)
    readers = []
    recorded = []

    def hook(k):
        if k == 1:
            _connect(path, readers)
        elif k == 800:
            readers[0].sock.shutdown(socket.SHUT_RDWR)
            readers[0].sock.close()
        elif k == 1600:
            recorded.append(fw.cycles)
            _connect(path, readers)
    _run(fw, io_, 3.0, hook, paced=True)
    second = readers[1]
    second.join(60)
    assert not second.is_alive() and second.packets[0][0] == live.HELLO
    rows = second.rows()
    columns, data, _ = read_log(tmp_path / "log")
    # in before the next cycle was recorded: every row from then on, bit for bit, to the last
    assert len(rows) >= fw.cycles - recorded[0]
    assert (rows == data[len(data) - len(rows):]).all()
    w = fw.writer
    assert w.live.accepted == 2 and w.live.dropped == 0
    assert w.written == fw.cycles == len(data) and w.lost_on_disk == 0
    assert fw.ring.dropped == 0 and fw.fault_reason is None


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


def test_a_log_process_that_dies_is_replaced_and_the_robot_never_notices(tmp_path,
                                                                       forwarders):
    """kill -9 of the log process mid-run: a warning, no FAULT, the records it could not
    take counted as lost, a new process (a new run folder) after the respawn delay — not
    before (on the supervision's clock, moved here by hand) — and both folders read back."""
    fw, io_ = _firmware(tmp_path, tmp_path / "live.sock", writer="process")
    seen = {}

    def hook(k):
        w = fw.writer
        if k == 4000:
            # everything so far confirmed on disk by the first log process
            wait_for(lambda: w.written == fw.ring.head, timeout_s=CHILD_TIMEOUT_S,
                     what="the log process confirming every record")
        elif k == 4500:
            # 500 more that it may not have confirmed yet: kill -9
            seen.update(confirmed=w.written, head=fw.ring.head)
            failures = w._errors
            os.kill(w._pid, signal.SIGKILL)
            # (not only the socket gone: the death's time is taken after the reap, and the
            # clock must not move between the two, or the respawn delay counts from later)
            wait_for(lambda: w._sock is None and w._errors > failures,
                     what="the forwarder seeing it gone")
            _respawn(w, seen)
    _run(fw, io_, 8.0, hook)
    w = fw.writer
    assert seen["children_before_respawn"] == 1
    assert fw.fault_reason is None and w.children == 2 and w.errors == 1
    runs = sorted(p for p in (tmp_path / "log").iterdir())
    assert len(runs) == 2
    first = read_log(runs[0])[1]
    second = read_log(runs[1])[1]
    t1, t2 = first[:, 0], second[:, 0]
    assert (np.diff(t1) > 0).all() and (np.diff(t2) > 0).all() and t2[0] > t1[-1]
    assert t2[-1] == pytest.approx(fw.summary()["transitions"][-1][0], abs=0.01)
    # what the dead one confirmed is in its file; the new one has every record from its
    # start to the end; what is in neither is one stretch, at most what came after the
    # dead one's last confirmation: its open chunk, its socket, the ring while there was
    # no process
    assert len(first) >= seen["confirmed"]
    assert len(second) == fw.ring.head - seen["head"]
    missing = fw.ring.head - len(first) - len(second)
    assert 0 <= missing <= seen["head"] - seen["confirmed"]
    # counted lost: all the dead one was given and had not confirmed, and what came while
    # there was none; the rest is confirmed written; together, every record
    assert w.written + w.lost_on_disk == fw.ring.head and w.lost_on_disk >= missing
    warnings = [e[1] for e in _events(fw) if e[0] == "warning"]
    assert any("log process" in text for text in warnings), warnings


def test_a_clean_stop_counts_every_record_and_no_error(tmp_path, forwarders):
    fw, io_ = _firmware(tmp_path, tmp_path / "live.sock", writer="process")
    _run(fw, io_, 2.0, paced=True)
    w = fw.writer
    assert w.errors == 0 and w.last_error is None, w.last_error
    assert w.written == fw.ring.head == fw.cycles and w.lost_on_disk == 0
    assert w.counters.get("done") and w._pid is None    # its last report, then reaped


# 212992: a stock kernel's net.core.wmem_max, all that a 4 MiB request gets there (this
# machine's may be larger); the sends into the full socket are then dropped, not waited on.
# (Below one packet of rows, 64 of them, the socket could take none: EMSGSIZE.)
@pytest.mark.parametrize("socket_buffer", [4 << 20, 212992])
def test_a_hung_log_process_is_killed_and_replaced(tmp_path, monkeypatch, forwarders,
                                                   socket_buffer):
    """SIGSTOP of the log process (it lives but takes nothing): after hang_s without a
    confirmation while fed — not before — it is killed, with a warning, and replaced after
    respawn_s (both on the supervision's clock, moved here by hand); no FAULT; the stop
    then finishes with the new one's last report."""
    monkeypatch.setattr(log_process, "SOCKET_BUFFER", socket_buffer)
    fw, io_ = _firmware(tmp_path, tmp_path / "live.sock", writer="process")
    seen = {}

    def hook(k):
        w = fw.writer
        if k == 2000:
            wait_for(lambda: _reported(w) and w._taken == w._sent, timeout_s=CHILD_TIMEOUT_S,
                     what="the log process taking every record")
            seen["pid"] = pid = w._pid
            os.kill(pid, signal.SIGSTOP)
            wait_for(lambda: Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
                     == "T", what="the log process stopped")
        elif k == 2100:
            wait_for(lambda: w._sent > w._taken, what="records given and not taken")
            w.clock.advance(w.hang_s - 0.01)
            _after_cycles(w)
            seen["before_hang"] = (w.children, w.errors, w._pid)
            w.clock.advance(0.02)
            wait_for(lambda: w.errors >= 1, what="the hung log process found")
            seen["why"] = w.last_error
            _respawn(w, seen)
        elif k == 4900:
            # the new one caught up before the stop: the last 200 records and the summary
            # fit in its socket (the summary is sent once: a full socket would drop it, and
            # the stop would kill the log process after finish_s)
            wait_for(lambda: w._taken == w._sent, timeout_s=CHILD_TIMEOUT_S,
                     what="the new log process taking every record")
    _run(fw, io_, 5.0, hook)
    w = fw.writer
    assert seen["before_hang"] == (1, 0, seen["pid"])
    assert "hung" in seen["why"] and seen["children_before_respawn"] == 1
    assert fw.fault_reason is None and w.children == 2 and w.errors == 1, w.last_error
    wait_for(lambda: _gone(seen["pid"]), what="the hung log process killed")
    assert w.written + w.lost_on_disk == fw.ring.head
    assert w.counters.get("done") and w._pid is None
    runs = sorted((tmp_path / "log").iterdir())
    assert len(runs) == 2 and read_log(runs[1])[1].shape[0] > 0
    warnings = [e[1] for e in _events(fw) if e[0] == "warning"]
    assert any("hung" in text for text in warnings), warnings


def test_the_summary_reaches_a_log_process_behind_at_the_stop(tmp_path, monkeypatch,
                                                            forwarders):
    """The stop's summary is what makes the log process finish its segment. A log process
    behind at the stop (stopped here with SIGSTOP until its socket is full: the loop's
    records are dropped and counted) gets it once it drains, not never: the summary is
    offered again until the socket takes it, within the finish's bound. (Sent once, it was
    dropped, and the stop killed the log process after finish_s: no summary in its log.)"""
    monkeypatch.setattr(log_process, "SOCKET_BUFFER", 212992)
    fw, io_ = _firmware(tmp_path, tmp_path / "live.sock", writer="process")
    seen = {}

    def resume_when_finishing(w, pid):
        wait_for(lambda: w._finishing, timeout_s=CHILD_TIMEOUT_S, what="the stop's finish")
        seen["full_at_stop"] = w.lost_in_transfer
        os.kill(pid, signal.SIGCONT)

    def hook(k):
        w = fw.writer
        if k == 500:
            wait_for(lambda: _reported(w), timeout_s=CHILD_TIMEOUT_S,
                     what="the log process's first report")
            seen["pid"] = pid = w._pid
            os.kill(pid, signal.SIGSTOP)
            seen["resumer"] = t = threading.Thread(target=resume_when_finishing,
                                                   args=(w, pid), daemon=True)
            t.start()
        elif k == 2999:
            wait_for(lambda: w.lost_in_transfer > 0, what="the stopped child's socket full")
    _run(fw, io_, 3.0, hook)
    seen["resumer"].join(CHILD_TIMEOUT_S)
    w = fw.writer
    assert seen["full_at_stop"] > 0                      # the socket was full at the stop
    assert w.children == 1 and w.errors == 0, w.last_error
    assert w.counters.get("done") and w._pid is None and _gone(seen["pid"])
    assert w.written + w.lost_on_disk == fw.ring.head
    from mcap.reader import make_reader
    segment = next((tmp_path / "log").glob("*/casterbrake-0000.mcap"))
    with open(segment, "rb") as f:
        names = [m.name for m in make_reader(f).iter_metadata()]
    assert "casterbrake.summary" in names, names


def test_the_log_process_ignores_a_stop_s_signals_and_finishes_the_log(tmp_path, forwarders):
    """What the SIGTERM test below shows through `casterbrake run` in real time, here on
    the simulated clock: SIGTERM, SIGINT and SIGHUP (systemd's stop of the unit, Ctrl-C to
    the group) to the log process change nothing — it ignores them, takes the rest of the
    run, and the stop finishes its segment with the summary; it is reaped."""
    from mcap.reader import make_reader
    fw, io_ = _firmware(tmp_path, tmp_path / "live.sock", writer="process")
    seen = {}
    signals = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)

    def hook(k):
        if k == 500:
            w = fw.writer
            # (its handlers are set before its first report)
            wait_for(lambda: _reported(w), timeout_s=CHILD_TIMEOUT_S,
                     what="the log process's first report")
            seen["pid"] = pid = w._pid
            status = Path(f"/proc/{pid}/status").read_text()
            seen["ignored"] = int(status.split("SigIgn:")[1].split()[0], 16)
            for sig in signals:
                os.kill(pid, sig)
    _run(fw, io_, 2.0, hook, paced=True)
    w = fw.writer
    assert all(seen["ignored"] >> (sig - 1) & 1 for sig in signals), hex(seen["ignored"])
    assert w.children == 1 and w.errors == 0, w.last_error
    assert w.written == fw.ring.head == fw.cycles and w.lost_on_disk == 0
    assert w.counters.get("done") and w._pid is None and _gone(seen["pid"])
    segment = next((tmp_path / "log").glob("*/casterbrake-0000.mcap"))
    with open(segment, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        assert reader.get_summary().statistics.message_count > fw.cycles
        names = {m.name for m in reader.iter_metadata()}
    assert {"casterbrake.run", "casterbrake.summary"} <= names


@pytest.mark.realtime
def test_sigterm_to_the_whole_group_stops_cleanly_and_finishes_the_log(tmp_path):
    """systemd's stop (SIGTERM to every process of the unit) and Ctrl-C (SIGINT to the
    process group) reach the log process too: it ignores them, the firmware ramps to the
    hold, stops, hands over its summary, and the segment is finished (its summary section,
    read by the seeking reader); no log process is left.

    Real time (make test-realtime): `casterbrake run` on the wall clock, whose no-FAULT and
    every-record verdicts depend on the machine keeping up. The same on the simulated
    clock, in the default suite (and the firmware's own clean stop on SIGTERM in
    tests/test_service.py):
    test_the_log_process_ignores_a_stop_s_signals_and_finishes_the_log."""
    import subprocess
    import sys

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
            segment = wait_for(lambda log=log: next(log.glob("*/casterbrake-0000.mcap"), None),
                               timeout_s=60, what="the first segment")
            # its first chunk on disk: the log process is taking the run's records
            size = segment.stat().st_size
            wait_for(lambda segment=segment, size=size: segment.stat().st_size > size,
                     timeout_s=60, what="the first chunk")
            children = [int(p) for p in Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
                        .read_text().split()]
            assert children                                  # the log process
            os.killpg(proc.pid, sig)                         # the whole group
            out, err = proc.communicate(timeout=60)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 0, err
        summary = json.loads((tmp_path / f"{sig.name}.json").read_text())
        t = summary["telemetry"]
        assert summary["state"] == "STOPPED" and summary["fault"] is None
        assert t["written"] == t["recorded"] == summary["cycles"] and t["disk_errors"] == 0
        for pid in children:
            assert _gone(pid)
        segment = next(log.glob("*/casterbrake-0000.mcap"))
        with open(segment, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            assert reader.get_summary().statistics.message_count > summary["cycles"]
            names = {m.name for m in reader.iter_metadata()}
        assert {"casterbrake.run", "casterbrake.summary"} <= names
