"""The service: systemd notify protocol against a socket the test owns, SIGTERM handling,
watchdog cadence and what a stalled loop does to it; the unit file's hardening."""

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

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def notify_socket(tmp_path):
    path = tmp_path / "notify.sock"
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(str(path))
    sock.settimeout(0.2)
    yield path, sock
    sock.close()


def _messages(sock, seconds):
    """Every notify message for ``seconds``: (arrival time, text)."""
    return _wait_for(sock, lambda m: False, seconds)[1]


def test_service_notifies_ready_watchdog_status_and_stopping(notify_socket, tmp_path):
    path, sock = notify_socket
    env = dict(os.environ, NOTIFY_SOCKET=str(path), WATCHDOG_USEC="200000")
    summary = tmp_path / "summary.json"
    # the shipped config, with the widest cycle-gap limit: this is about the notifications,
    # and a machine busy with the rest of the suite may stall the real-time loop
    shipped = (ROOT / "firmware_py" / "configs" / "robot.toml").read_text()
    config = tmp_path / "robot.toml"
    config.write_text(shipped.replace("max_cycle_gap_s = 0.05", "max_cycle_gap_s = 0.1"))
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "run", "--no-realtime", "--quiet",
         "--config", str(config),
         "--telemetry", str(tmp_path / "log"), "--summary", str(summary)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        got = _messages(sock, 3.0)
        proc.send_signal(signal.SIGTERM)
        got += _messages(sock, 1.5)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    texts = [m for _, m in got]
    assert any("READY=1" in m for m in texts)
    pings = [t for t, m in got if "WATCHDOG=1" in m]
    assert len(pings) >= 10
    gaps = [b - a for a, b in zip(pings, pings[1:], strict=False)]
    assert max(gaps) <= 0.1 + 0.05               # at least every half of WATCHDOG_USEC
    assert any(m.startswith("STATUS=RUNNING") or "\nSTATUS=RUNNING" in m for m in texts)
    assert any("STOPPING=1" in m for m in texts)
    result = json.loads(summary.read_text())
    assert result["state"] == "STOPPED"
    assert [t[2] for t in result["transitions"]][-1] == "STOPPED"
    assert "stopping: ramping the brakes" in err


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


def test_stalled_loop_stops_the_watchdog_pings(notify_socket):
    path, sock = notify_socket
    notifier = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "100000"})
    beats = {"n": 0}
    pinger = WatchdogPinger(notifier, heartbeat=lambda: beats["n"], healthy=lambda: True,
                            status=lambda: "RUNNING")
    pinger.start()
    try:
        end = time.monotonic() + 0.6
        while time.monotonic() < end:          # a live loop: the counter moves
            beats["n"] += 1
            time.sleep(0.005)
        time.sleep(0.06)                        # the loop stalls: the counter stops; one
        alive = pinger.pings                    # interval may still report the last beats
        time.sleep(0.6)
        stalled = pinger.pings - alive
    finally:
        pinger.stop()
    assert alive >= 8 and stalled == 0
    messages = _messages(sock, 0.3)
    assert sum("WATCHDOG=1" in m for _, m in messages) >= 1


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


def _wait_for(sock, pred, seconds):
    """Notify messages until one satisfies ``pred`` (returned with all seen), or timeout."""
    seen = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            data = sock.recv(4096).decode()
        except TimeoutError:
            continue
        seen.append((time.monotonic(), data))
        if pred(data):
            return True, seen
    return False, seen


def test_the_service_latches_a_fault_pings_through_it_and_a_person_resets_it(
        notify_socket, tmp_path):
    """The process end to end: a SIGHUP while starting neither kills it nor is stored up;
    a FAULT holds (STATUS says so, the watchdog pings go on); `casterbrake reset` clears it
    through the self-test; SIGTERM ends it with exit 0. The state file is clear again."""
    from firmware_py.fault_store import FaultStore
    path, sock = notify_socket
    env = dict(os.environ, NOTIFY_SOCKET=str(path), WATCHDOG_USEC="400000")
    lock, state, summary = tmp_path / "robot.lock", tmp_path / "state.json", tmp_path / "s.json"
    config = tmp_path / "robot.toml"
    config.write_text(f'[firmware]\nscenario = "path"\nlock_file = "{lock}"\n'
                      f'[sim]\nrealtime = true\n[sim.encoders]\nmax_age_s = 0.02\n'
                      f'[sim.ft]\nmax_age_s = 0.02\n[sim.faults]\nft_nan = [[1.0, 1.2]]\n'
                      f'[safety]\nmax_cycle_gap_s = 0.1\n[telemetry]\nenabled = false\n')
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "run", "--no-realtime", "--quiet",
         "--config", str(config), "--state-file", str(state), "--summary", str(summary)],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # while it starts: as soon as it catches SIGHUP (its first code, before the config
        # and the devices; the interpreter's own ~80 ms come before, and systemd sends a
        # reload only after READY=1): no FAULT to clear
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not _catches_sighup(proc.pid):
            time.sleep(0.002)
        proc.send_signal(signal.SIGHUP)
        ok, seen = _wait_for(sock, lambda m: "STATUS=FAULT" in m, 20.0)
        assert ok, (seen, proc.poll())
        assert FaultStore(state).load() is not None
        _, during = _wait_for(sock, lambda m: False, 1.2)      # the FAULT holds, pinged
        assert sum("WATCHDOG=1" in m for _, m in during) >= 3
        assert all("STATUS=RUNNING" not in m for _, m in during)
        reset = subprocess.run([sys.executable, "-m", "tools.cli", "reset", "--lock",
                                str(lock)], cwd=ROOT, capture_output=True, text=True,
                               timeout=20)
        assert reset.returncode == 0, reset.stderr
        ok, seen = _wait_for(sock, lambda m: "STATUS=RUNNING" in m, 5.0)
        assert ok, seen
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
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
