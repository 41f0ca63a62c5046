"""One program at a time drives the robot: the firmware and the calibration tool share an
exclusive lock, which a crash cannot leave behind."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from firmware_py.config import parse_firmware
from firmware_py.instance_lock import DEFAULT_HARDWARE_LOCK, InstanceLock, RobotBusy
from tools.cli import main as cli_main


def test_a_second_holder_is_refused_naming_the_first(tmp_path):
    path = tmp_path / "robot.lock"
    with InstanceLock(path).acquire("casterbrake run"):
        with pytest.raises(RobotBusy, match=r"another program drives this robot \(casterbrake "
                                            r"run pid \d+\): stop it first"):
            InstanceLock(path).acquire("casterbrake calibrate brake-curve")
    InstanceLock(path).acquire("again").release()          # free once released


def test_the_lock_dies_with_its_process(tmp_path):
    path = tmp_path / "robot.lock"
    code = (f"from firmware_py.instance_lock import InstanceLock; "
            f"InstanceLock({str(path)!r}).acquire('crashing'); import os; os._exit(3)")
    done = subprocess.run([sys.executable, "-c", code], check=False,
                          cwd=os.path.dirname(os.path.dirname(__file__)))
    assert done.returncode == 3                   # it took the lock, then died holding it
    assert "crashing pid" in path.read_text()
    InstanceLock(path).acquire("after the crash").release()


def test_a_lock_file_of_another_user_still_locks(tmp_path, monkeypatch):
    """Made by root's calibrate, opened by the service's dynamic user (or the other way
    round): not writable, yet it locks — flock needs only a read descriptor."""
    path = tmp_path / "robot.lock"
    path.write_text("")
    real_open = os.open

    def no_write(p, flags, *mode):             # what a file of another user does
        if flags & os.O_RDWR:
            raise PermissionError(13, "Permission denied")
        return real_open(p, flags, *mode)
    monkeypatch.setattr(os, "open", no_write)
    with InstanceLock(path).acquire("reader"):
        with pytest.raises(RobotBusy, match="another program drives this robot: stop it"):
            InstanceLock(path).acquire("second")


def test_defaults_and_the_tools_take_it(tmp_path, capsys):
    hw = parse_firmware({"firmware": {"scenario": "path"}, "scenario": {"backend": "can"},
                         "calibration": {"required": False}})
    assert hw.lock_file == DEFAULT_HARDWARE_LOCK
    assert parse_firmware({"firmware": {"scenario": "path"}}).lock_file is None
    lock = tmp_path / "robot.lock"
    config = tmp_path / "robot.toml"
    config.write_text(f'[firmware]\nscenario = "path"\nlock_file = "{lock}"\n')
    with InstanceLock(lock).acquire("casterbrake run"):
        # (exit 3: the robot could not be had, as a failed self-test; 2 is bad input)
        assert cli_main(["calibrate", "ft-bias", "--yes", "--config", str(config),
                         "--file", str(tmp_path / "c.toml")]) == 3
        assert "another program drives this robot (casterbrake run" in capsys.readouterr().err
        assert not (tmp_path / "c.toml").exists()
        assert cli_main(["run", "--config", str(config), "--duration", "0.1",
                         "--no-realtime", "--quiet"]) == 3
    # free: the calibration runs, and releases the lock when done
    assert cli_main(["calibrate", "ft-bias", "--yes", "--config", str(config),
                     "--file", str(tmp_path / "c.toml")]) == 0
    InstanceLock(lock).acquire("after").release()


def test_the_lock_is_never_followed_through_a_link_nor_truncated(tmp_path):
    """A link planted where the lock goes is refused (O_NOFOLLOW), its target untouched; a
    lock file is written in place with a fixed-width record, never truncated."""
    import os

    from control.config import ConfigError
    target = tmp_path / "victim"
    target.write_text("precious data that must stay\n" * 10)
    link = tmp_path / "robot.lock"
    link.symlink_to(target)
    with pytest.raises(ConfigError, match="cannot open it"):
        InstanceLock(link).acquire("casterbrake run")
    assert target.read_text() == "precious data that must stay\n" * 10
    lock = tmp_path / "real.lock"
    lock.write_bytes(b"x" * 300)
    with InstanceLock(lock).acquire("casterbrake run"):
        data = lock.read_bytes()
    assert len(data) == 300 and data.startswith(f"casterbrake run pid {os.getpid()}".encode())
