"""The service: systemd notify protocol against a socket the test owns, SIGTERM handling,
watchdog cadence and what a stalled loop does to it; the unit file's hardening.

The service's runs here step the simulated robot as fast as it computes (``[sim] realtime =
false``): the firmware's cycle-gap and sample-age checks read the simulated clock, in which
every cycle comes on time, so a busy machine cannot fault them, and the tests wait for the
messages, never for a time. The pinger's cadence is checked on a clock the test steps; the
same in real time is in the ``realtime`` tests (``make test-realtime``)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware, State
from firmware_py.notify import Notifier, WatchdogPinger
from hal.registry import create_io
from waiting import WaitTimeout, wait_for

ROOT = Path(__file__).resolve().parents[1]

# a subprocess's start (the interpreter, numpy, the config, the devices) and each awaited
# message: generous, for a 2-core machine with a CPU-bound process on each core
PROCESS_TIMEOUT_S = 60.0


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    yield path, sock
    sock.close()


def _fields(message: str) -> list[str]:
    """The ``KEY=VALUE`` fields of one notify datagram."""
    return message.split("\n")


def _pinged(message: str) -> bool:
    return "WATCHDOG=1" in _fields(message)


def _status(message: str) -> str | None:
    """The datagram's ``STATUS=`` text, or None."""
    return next((f[len("STATUS="):] for f in _fields(message) if f.startswith("STATUS=")),
                None)


def _statuses(messages: list[str]) -> list[str]:
    return [s for s in map(_status, messages) if s is not None]


class NotifyListener:
    """Every datagram sent to the test's notify socket, in order, each with the monotonic
    time it was taken off the socket (s); :meth:`expect` waits for what is to come."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        sock.setblocking(False)
        self.received: list[tuple[float, str]] = []

    def poll(self) -> list[str]:
        """Take what has arrived; every message so far."""
        while True:
            try:
                data = self.sock.recv(4096)
            except BlockingIOError:
                return self.messages
            self.received.append((time.monotonic(), data.decode()))

    @property
    def messages(self) -> list[str]:
        return [m for _, m in self.received]

    def expect(self, condition, what: str, timeout_s: float = PROCESS_TIMEOUT_S,
               proc: subprocess.Popen | None = None):
        """Wait until ``condition(messages so far)`` holds (returns its value). A timeout, or
        ``proc`` ending meanwhile, fails naming ``what`` and listing the messages."""
        def check():
            value = condition(self.poll())
            if not value and proc is not None and proc.poll() is not None:
                raise WaitTimeout(f"{what}: the service ended with {proc.returncode} first; "
                                  f"received {self.messages}")
            return value
        try:
            return wait_for(check, timeout_s=timeout_s, what=what)
        except WaitTimeout as exc:
            raise WaitTimeout(f"{exc}; received {self.messages}") from None


def _start_service(tmp_path, notify_path, watchdog_usec: int, config: Path, *extra: str):
    """``casterbrake run`` as systemd starts it (NOTIFY_SOCKET, WATCHDOG_USEC); its output
    to files (a pipe nobody reads could fill and block the loop)."""
    env = dict(os.environ, NOTIFY_SOCKET=str(notify_path), WATCHDOG_USEC=str(watchdog_usec))
    out = (tmp_path / "stdout.txt").open("w")
    err = (tmp_path / "stderr.txt").open("w")
    with out, err:
        return subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "run", "--no-realtime", "--quiet",
             "--config", str(config), *extra],
            cwd=ROOT, env=env, stdout=out, stderr=err, text=True)


def _end(proc: subprocess.Popen) -> None:
    """Wait for the service to exit (generously); kill it if it does not."""
    try:
        proc.wait(timeout=PROCESS_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _shipped_config(tmp_path, realtime: bool) -> Path:
    """The shipped config, its simulated robot stepped in real time or as fast as it
    computes; the live stream to a socket of the test's own."""
    shipped = (ROOT / "firmware_py" / "configs" / "robot.toml").read_text()
    text = shipped.replace("[sim]\nrealtime = true",
                           f"[sim]\nrealtime = {'true' if realtime else 'false'}")
    text = text.replace('live_socket = "out/live.sock"',
                        f'live_socket = "{tmp_path / "live.sock"}"')
    assert "realtime = true" in shipped and str(tmp_path / "live.sock") in text
    if realtime:
        # the widest cycle-gap limit: this is about the notifications, and a busy machine
        # may stall the real-time loop
        text = text.replace("max_cycle_gap_s = 0.05", "max_cycle_gap_s = 0.1")
    else:
        assert "realtime = false" in text
    config = tmp_path / "robot.toml"
    config.write_text(text)
    return config


def _run_the_shipped_service(notify_socket, tmp_path, realtime: bool, watchdog_usec: int,
                             pings: int) -> list[tuple[float, str]]:
    """Start the service on the shipped config, wait for READY=1, STATUS=RUNNING and
    ``pings`` watchdog pings, SIGTERM it, wait for STOPPING=1 and its exit; check the clean
    stop (exit 0, STOPPED, the brakes ramped). Returns what it sent before the SIGTERM
    (arrival time, message)."""
    path, sock = notify_socket
    listener = NotifyListener(sock)
    summary = tmp_path / "summary.json"
    proc = _start_service(tmp_path, path, watchdog_usec, _shipped_config(tmp_path, realtime),
                          "--telemetry", str(tmp_path / "log"), "--summary", str(summary))
    try:
        listener.expect(lambda ms: (sum(map(_pinged, ms)) >= pings
                                    and any(s.startswith("RUNNING") for s in _statuses(ms))),
                        f"READY, STATUS=RUNNING and {pings} watchdog pings", proc=proc)
        signalled = len(listener.poll())
        proc.send_signal(signal.SIGTERM)
        listener.expect(lambda ms: any("STOPPING=1" in _fields(m) for m in ms[signalled:]),
                        "STOPPING=1 after SIGTERM", proc=None)
        _end(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = (tmp_path / "stderr.txt").read_text()
    assert proc.returncode == 0, err
    listener.poll()
    messages = listener.messages
    assert "READY=1" in _fields(messages[0])           # READY first: no ping before it
    assert all("STOPPING=1" not in _fields(m) for m in messages[:signalled])
    result = json.loads(summary.read_text())
    assert result["state"] == "STOPPED"
    assert [t[2] for t in result["transitions"]][-1] == "STOPPED"
    assert "stopping: ramping the brakes" in err
    return listener.received[:signalled]


def test_service_notifies_ready_watchdog_status_and_stopping(notify_socket, tmp_path):
    """The notify protocol end to end: READY=1 first, STATUS=RUNNING and WATCHDOG=1 pings
    while the loop runs, STOPPING=1 on SIGTERM, the brakes ramped, exit 0; no FAULT on the
    way (the simulated robot stepped: no load can make a cycle late in its clock)."""
    _run_the_shipped_service(notify_socket, tmp_path, realtime=False, watchdog_usec=200000,
                             pings=5)
    result = json.loads((tmp_path / "summary.json").read_text())
    assert [t[2] for t in result["transitions"]] == ["SELFTEST", "READY", "RUNNING", "STOPPED"]


@pytest.mark.realtime
def test_service_pings_at_least_every_half_watchdog_usec_in_real_time(notify_socket,
                                                                      tmp_path):
    """The same in real time, the shipped config's own simulated robot: while the loop runs
    (up to the SIGTERM; the stop's ramp and the exit after it are not the running loop's
    cadence), the pings' gaps on the wall clock stay within half of WATCHDOG_USEC (plus the
    scheduler's slack)."""
    running = _run_the_shipped_service(notify_socket, tmp_path, realtime=True,
                                       watchdog_usec=200000, pings=10)
    pings = [t for t, m in running if _pinged(m)]
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    assert len(pings) >= 10 and max(gaps) <= 0.1 + 0.05


def test_sigterm_gives_the_safe_command_within_two_cycles(tmp_path):
    config = parse_firmware({"firmware": {"scenario": "path"}, "sim": {"realtime": False},
                             "telemetry": {"enabled": False}})
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    marks = {}
    previous = signal.signal(signal.SIGTERM, lambda s, f: fw.request_stop())
    try:
        def hook(f):
            if f.cycles == 1500:
                marks["before"] = list(io.truth.amp_setpoint_a)
                marks["at"] = f.cycles
                os.kill(os.getpid(), signal.SIGTERM)
            elif "at" in marks and f.cycles == marks["at"] + 2:
                marks["after"] = list(io.truth.amp_setpoint_a)
        assert fw.run(duration_s=10.0, on_cycle=hook) is State.STOPPED
    finally:
        signal.signal(signal.SIGTERM, previous)
    target = fw.safe_current_a
    before, after = marks["before"], marks["after"]
    # within two cycles every brake is on its ramp towards the hold …
    for b, a in zip(before, after, strict=True):
        assert abs(a - target) < abs(b - target) or a == target
    # … and the run ends holding
    assert io.truth.amp_setpoint_a == [target, target]
    assert fw.cycles < marks["at"] + 0.1 * 1000 + 5


class SteppedTime:
    """The pinger's clock in a test: each wait takes exactly the interval asked for (no
    scheduler in between), and says stop once ``end_s`` is reached."""

    def __init__(self, end_s: float) -> None:
        self.end_s = end_s
        self.now_s = 0.0
        self.waits = 0

    def wait(self, timeout_s: float) -> bool:
        self.waits += 1
        self.now_s += timeout_s
        return self.now_s >= self.end_s - 1e-9


class RecordingNotifier(Notifier):
    """A notifier that records each datagram with the stepped time it went out at."""

    def __init__(self, environ, clock: SteppedTime) -> None:
        super().__init__(environ)
        self.clock = clock
        self.log: list[tuple[float, int, tuple[str, ...]]] = []

    def send(self, *fields: str) -> bool:
        self.log.append((self.clock.now_s, self.clock.waits, fields))
        return True

    def times(self, prefix: str) -> list[float]:
        return [t for t, _, fields in self.log if any(f.startswith(prefix) for f in fields)]


@pytest.mark.parametrize("watchdog_usec, interval_s", [
    ("200000", 0.1),          # half of WatchdogSec=0.2
    ("400000", 0.2),          # the latch test's
    ("5000000", 1.0),         # half would be 2.5 s: at least each second (STATUS)
    (None, 1.0),              # no WatchdogSec=: STATUS only
])
def test_the_pinger_pings_each_half_watchdog_interval_while_the_loop_advances(
        watchdog_usec, interval_s):
    """On a clock the test steps: a loop that advances 1000 cycles a second gets a
    WATCHDOG=1 in every interval, the first one interval after the start, and the
    interval is half of WATCHDOG_USEC (at most 1 s); STATUS= in the first interval and then
    each second (to the interval's step)."""
    clock = SteppedTime(end_s=10.0)
    environ = {"WATCHDOG_USEC": watchdog_usec} if watchdog_usec else {}
    notifier = RecordingNotifier(environ, clock)
    pinger = WatchdogPinger(notifier, heartbeat=lambda: int(clock.now_s * 1000),
                            healthy=lambda: True, status=lambda: "RUNNING", wait=clock.wait)
    pinger.serve()
    assert pinger.interval_s == pytest.approx(interval_s)
    pings = notifier.times("WATCHDOG=1")
    if watchdog_usec is None:
        assert pings == [] and pinger.pings == 0
    else:
        half_s = int(watchdog_usec) / 2e6
        assert len(pings) == pinger.pings == clock.waits - 1   # every interval but the last
        gaps = [b - a for a, b in zip([0.0] + pings, pings, strict=False)]
        assert max(gaps) <= min(half_s, 1.0) + 1e-9
    status = notifier.times("STATUS=")
    assert status[0] == pytest.approx(interval_s)
    status_gaps = [b - a for a, b in zip(status, status[1:], strict=False)]
    assert status_gaps and all(1.0 - 1e-9 <= g <= 1.0 + interval_s + 1e-9
                               for g in status_gaps)
    assert all(f == "STATUS=RUNNING" for _, _, fields in notifier.log for f in fields
               if f.startswith("STATUS="))


def test_a_stalled_loop_stops_the_pings_on_a_stepped_clock():
    """The loop advances 50 cycles an interval for 12 intervals, then stalls: a ping for
    each of those intervals (the 12th reports the last beats) and none in the 27 after."""
    clock = SteppedTime(end_s=2.0)
    notifier = RecordingNotifier({"WATCHDOG_USEC": "100000"}, clock)
    pinger = WatchdogPinger(notifier, heartbeat=lambda: 50 * min(clock.waits, 12),
                            healthy=lambda: True, status=lambda: "RUNNING", wait=clock.wait)
    pinger.serve()
    assert clock.waits == 40
    pinged_in = [waits for _, waits, fields in notifier.log if "WATCHDOG=1" in fields]
    assert pinged_in == list(range(1, 13)) and pinger.pings == 12
    # STATUS goes on while stalled: systemd still hears what the service says
    assert [w for _, w, fields in notifier.log if fields[-1].startswith("STATUS=")][-1] > 12


def test_the_pinger_does_not_vouch_for_an_unhealthy_loop_and_outlives_a_status_bug():
    """A loop that advances but says it is not healthy gets no pings; a ``status()`` that
    raises is reported as such and the pings go on."""
    clock = SteppedTime(end_s=3.0)
    notifier = RecordingNotifier({"WATCHDOG_USEC": "200000"}, clock)

    def broken_status() -> str:
        raise RuntimeError("a bug")
    pinger = WatchdogPinger(notifier, heartbeat=lambda: clock.waits,
                            healthy=lambda: clock.now_s < 1.0 - 1e-9, status=broken_status,
                            wait=clock.wait)
    pinger.serve()
    pings = notifier.times("WATCHDOG=1")
    assert len(pings) == 9 and max(pings) < 1.0          # the intervals ending before 1 s
    assert all(f == "STATUS=status unavailable (RuntimeError)"
               for _, _, fields in notifier.log for f in fields if f.startswith("STATUS="))
    assert len(notifier.times("STATUS=")) >= 2


def test_stalled_loop_stops_the_watchdog_pings(notify_socket):
    """The pinger's own thread and a real socket: each step of the loop's counter gives one
    ping; then the counter stops, and across the next two STATUS= (each second, so over a
    second of stall) no ping comes."""
    path, sock = notify_socket
    listener = NotifyListener(sock)
    notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "100000"})
    beats = {"n": 0}
    pinger = WatchdogPinger(notifier, heartbeat=lambda: beats["n"], healthy=lambda: True,
                            status=lambda: "RUNNING")
    pinger.start()
    try:
        # the thread's first interval (its first STATUS): it has read the counter's start
        listener.expect(lambda ms: _statuses(ms), "the first STATUS")
        for n in range(1, 6):                  # a live loop: the counter moves
            beats["n"] = n
            listener.expect(lambda ms, n=n: sum(map(_pinged, ms)) >= n, f"ping {n}")
        stalled_from = len(listener.poll())    # the loop stalls: the counter stops
        listener.expect(lambda ms: len(_statuses(ms[stalled_from:])) >= 2,
                        "two STATUS= while stalled")
    finally:
        pinger.stop()
    listener.poll()
    assert sum(map(_pinged, listener.messages)) == 5 == pinger.pings
    assert not any(map(_pinged, listener.messages[stalled_from:]))


def test_notifier_without_systemd_is_silent():
    n = Notifier({})
    assert not n.enabled and n.send("READY=1") is False
    abstract = Notifier({"NOTIFY_SOCKET": "@casterbrake-test-nobody"})
    assert abstract.address.startswith("\0")
    assert abstract.send("READY=1") is False and abstract.failures == 1   # nobody listening


UNIT = ROOT / "systemd" / "casterbrake.service"


def test_unit_file_keeps_what_the_firmware_needs():
    text = UNIT.read_text()
    assert "Type=notify" in text and "WatchdogSec=" in text
    assert "CPUSchedulingPolicy=fifo" in text and "LimitMEMLOCK=infinity" in text
    for forbidden in ("RestrictRealtime=yes", "PrivateDevices=yes", "PrivateNetwork=yes"):
        assert forbidden not in text
    assert "AF_CAN" in text and "DeviceAllow=" in text


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_unit_file_security_exposure_at_most_1_8():
    out = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(UNIT)],
                         capture_output=True, text=True, timeout=60)
    lines = [line for line in out.stdout.splitlines() if "Overall exposure level" in line]
    assert lines, out.stdout + out.stderr
    score = float(lines[-1].split("level for")[1].split(":")[1].split()[0])
    assert score <= 1.8, lines[-1]


BRIDGE_UNIT = ROOT / "systemd" / "casterbrake-bridge.service"


def test_the_firmware_unit_keeps_no_network_and_the_bridge_has_its_own():
    """The live view is the bridge's: the real-time unit stays AF_UNIX + AF_CAN with every
    IP address denied; the bridge never runs real-time, never binds to the firmware."""
    firmware = UNIT.read_text().splitlines()
    assert "RestrictAddressFamilies=AF_UNIX AF_CAN" in firmware
    assert "IPAddressDeny=any" in firmware and "RuntimeDirectoryMode=0750" in firmware
    bridge = BRIDGE_UNIT.read_text()
    assert "casterbrake bridge --config /etc/casterbrake/robot.toml" in bridge
    assert "SupplementaryGroups=casterbrake" in bridge and "RestrictRealtime=yes" in bridge
    for forbidden in ("CPUSchedulingPolicy=fifo", "BindsTo=", "Requires=", "PartOf="):
        assert forbidden not in bridge


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_bridge_unit_security_exposure_at_most_1_8():
    out = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(BRIDGE_UNIT)],
                         capture_output=True, text=True, timeout=60)
    lines = [line for line in out.stdout.splitlines() if "Overall exposure level" in line]
    assert lines, out.stdout + out.stderr
    score = float(lines[-1].split("level for")[1].split(":")[1].split()[0])
    assert score <= 1.8, lines[-1]


def test_run_rejects_bad_arguments(capsys):
    from tools.cli import main
    assert main(["run", "--duration", "-1"]) == 2
    assert "--duration = -1.0: must be > 0" in capsys.readouterr().err
    assert main(["run", "--backend", "vcan", "--duration", "1", "--no-realtime"]) == 2
    assert "unknown backend; known: can, can-sim, sim, sysfs" in capsys.readouterr().err


def _catches_sighup(pid: int) -> bool:
    """The process has a handler for SIGHUP (bit 0 of SigCgt in /proc/PID/status)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) & 1)
    except OSError:
        pass
    return False


def test_the_service_latches_a_fault_pings_through_it_and_a_person_resets_it(
        notify_socket, tmp_path):
    """The process end to end: a SIGHUP while starting neither kills it nor is stored up;
    a FAULT holds (STATUS says so, the watchdog pings go on); `casterbrake reset` clears it
    through the self-test; SIGTERM ends it with exit 0. The state file is clear again.
    (The simulated robot is stepped, so the injected fault is the only one a busy machine
    can see; the service's one-hour run keeps it up until the SIGTERM.)"""
    from firmware_py.fault_store import FaultStore
    path, sock = notify_socket
    listener = NotifyListener(sock)
    lock, state, summary = tmp_path / "robot.lock", tmp_path / "state.json", tmp_path / "s.json"
    config = tmp_path / "robot.toml"
    config.write_text(f'[firmware]\nscenario = "path"\nlock_file = "{lock}"\n'
                      f'[scenario]\nduration_s = 3600.0\n'
                      f'[sim]\nrealtime = false\n[sim.faults]\nft_nan = [[1.0, 1.2]]\n'
                      f'[telemetry]\nenabled = false\n')
    proc = _start_service(tmp_path, path, 400000, config, "--state-file", str(state),
                          "--summary", str(summary))
    try:
        # while it starts: as soon as it catches SIGHUP (its first code, before the config
        # and the devices; the interpreter's own ~80 ms come before, and systemd sends a
        # reload only after READY=1): no FAULT to clear
        wait_for(lambda: _catches_sighup(proc.pid) or proc.poll() is not None,
                 timeout_s=PROCESS_TIMEOUT_S, what="the service's SIGHUP handler")
        assert proc.poll() is None, (tmp_path / "stderr.txt").read_text()
        proc.send_signal(signal.SIGHUP)
        listener.expect(lambda ms: any(s.startswith("FAULT") for s in _statuses(ms)),
                        "STATUS=FAULT", proc=proc)
        assert FaultStore(state).load() is not None
        faulted = next(i for i, m in enumerate(listener.messages)
                       if (_status(m) or "").startswith("FAULT"))
        # the FAULT holds, pinged: pings after it and the next STATUS (a second on) still
        # FAULT; the SIGHUP of the start was not kept for it
        listener.expect(lambda ms: (sum(map(_pinged, ms[faulted + 1:])) >= 3
                                    and len(_statuses(ms[faulted + 1:])) >= 1),
                        "3 pings and the next STATUS in FAULT", proc=proc)
        held = _statuses(listener.poll()[faulted:])
        assert len(held) >= 2 and all(s.startswith("FAULT") for s in held), held
        reset = subprocess.run([sys.executable, "-m", "tools.cli", "reset", "--lock",
                                str(lock)], cwd=ROOT, capture_output=True, text=True,
                               timeout=PROCESS_TIMEOUT_S)
        assert reset.returncode == 0, reset.stderr
        reset_at = len(listener.poll())
        listener.expect(lambda ms: any(s.startswith("RUNNING")
                                       for s in _statuses(ms[reset_at:])),
                        "STATUS=RUNNING after the reset", proc=proc)
        proc.send_signal(signal.SIGTERM)
        _end(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = (tmp_path / "stderr.txt").read_text()
    assert proc.returncode == 0, err
    states = [t[2] for t in json.loads(summary.read_text())["transitions"]]
    assert states == ["SELFTEST", "READY", "RUNNING", "FAULT", "SELFTEST", "READY", "RUNNING",
                      "STOPPED"]
    assert FaultStore(state).load() is None
    assert "reset(s) while starting ignored" in err or "reset ignored" in err


def test_a_run_that_ends_in_fault_exits_3(tmp_path):
    from tools.cli import main
    config = tmp_path / "robot.toml"
    config.write_text('[firmware]\nscenario = "path"\n[sim]\nrealtime = false\n'
                      '[sim.faults]\nft_nan = [[0.2, 9.0]]\n[telemetry]\nenabled = false\n')
    assert main(["run", "--config", str(config), "--duration", "0.5", "--no-realtime",
                 "--quiet"]) == 3
    config.write_text('[firmware]\nscenario = "path"\n[sim]\nrealtime = false\n'
                      '[telemetry]\nenabled = false\n')
    assert main(["run", "--config", str(config), "--duration", "0.3", "--no-realtime",
                 "--quiet"]) == 0


def test_reset_refuses_what_is_not_the_firmware(tmp_path, capsys):
    from tools.cli import main
    assert main(["reset", "--lock", str(tmp_path / "none.lock")]) == 2
    assert "cannot read it" in capsys.readouterr().err
    (tmp_path / "other.lock").write_text("casterbrake calibrate pid 1\n")
    assert main(["reset", "--lock", str(tmp_path / "other.lock")]) == 2
    assert main(["reset", "--pid", str(os.getpid())]) == 2      # pytest, not the firmware
    assert "is not a running `casterbrake run`" in capsys.readouterr().err


def test_the_unit_runs_without_capabilities_and_with_the_interlock():
    text = UNIT.read_text()
    assert "CapabilityBoundingSet=\n" in text and "AmbientCapabilities=\n" in text
    assert "LimitRTPRIO=90" in text and "LimitMEMLOCK=infinity" in text
    assert "AF_NETLINK" not in text and "RestrictAddressFamilies=AF_UNIX AF_CAN\n" in text
    assert "--state-file /var/lib/casterbrake/state.json" in text
    assert "ExecReload=/bin/kill -HUP $MAINPID" in text
    assert "StartLimitBurst=" in text and "RestartPreventExitStatus=2" in text


def test_install_service_installs_the_hardware_template_and_the_udev_rule(tmp_path):
    """`make install-service` puts the hardware config template (backend can, calibration
    required) in /etc/casterbrake, never the simulator's, and the udev rule; the template
    parses up to the calibration it requires."""
    from control.config import ConfigError
    out = subprocess.run(["make", "-n", "install-service", f"DESTDIR={tmp_path}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60).stdout
    assert "systemd/robot.toml" in out and "firmware_py/configs/robot.toml" not in out
    assert "99-casterbrake.rules" in out
    template = tmp_path / "robot.toml"
    template.write_text((ROOT / "systemd" / "robot.toml").read_text())
    with pytest.raises(ConfigError) as info:
        from firmware_py.config import load_firmware_config
        load_firmware_config(str(template))
    assert "calibration" in str(info.value) and "no such file" in str(info.value)
    rules = (ROOT / "systemd" / "99-casterbrake.rules").read_text()
    assert 'SUBSYSTEM=="counter"' in rules and 'SUBSYSTEM=="pwm"' in rules


def test_the_summary_is_never_written_through_a_link(tmp_path):
    from tools.cli import main
    victim = tmp_path / "victim"
    victim.write_text("precious\n")
    summary = tmp_path / "summary.json"
    summary.symlink_to(victim)
    config = tmp_path / "robot.toml"
    config.write_text('[firmware]\nscenario = "path"\n[sim]\nrealtime = false\n'
                      '[telemetry]\nenabled = false\n')
    assert main(["run", "--config", str(config), "--duration", "0.2", "--no-realtime",
                 "--quiet", "--summary", str(summary)]) == 0
    assert victim.read_text() == "precious\n"
    assert not summary.is_symlink() and json.loads(summary.read_text())["state"] == "STOPPED"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["robot.toml", "summary.json",
                                                          "victim"]
