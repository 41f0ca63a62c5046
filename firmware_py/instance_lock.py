"""One program at a time drives a robot's brakes: the firmware service and `casterbrake
calibrate` both take an exclusive ``flock`` on the robot's lock file before they open its
devices (the CAN bus would take setpoints from both, and the node would obey whichever came
last). The lock goes with the process, so a crash cannot leave it held.

The path is ``[firmware] lock_file``; by default ``/run/casterbrake/robot.lock`` on the
hardware backends (the unit's ``RuntimeDirectory=casterbrake``) and none on the simulated
ones, where every process has its own robot.
"""

from __future__ import annotations

import errno
import fcntl
import os
import stat
from pathlib import Path
from typing import Any

from control.config import ConfigError
from hal.errors import HalError
from hal.interfaces import RobotIO
from hal.registry import HARDWARE_LOCK_FILE, create_io

DEFAULT_HARDWARE_LOCK = HARDWARE_LOCK_FILE     # the hardware backends' (hal/registry.py)


RECORD = 80          # bytes of the holder record at the start of the lock file


class RobotBusy(HalError):
    """Another process holds the robot."""


class InstanceLock:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fd: int | None = None

    def acquire(self, who: str) -> InstanceLock:
        writable = True
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC | os.O_NOFOLLOW
                             | os.O_NONBLOCK, 0o644)
            except PermissionError:
                # made by another user (root's calibrate, the service's dynamic user):
                # flock needs only a read descriptor
                fd = os.open(self.path, os.O_RDONLY | os.O_CLOEXEC | os.O_NOFOLLOW
                             | os.O_NONBLOCK)
                writable = False
        except OSError as exc:
            raise ConfigError("firmware.lock_file", str(self.path),
                              f"cannot open it: {exc.strerror}", source="lock") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = ""
            try:
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip()
            except OSError:
                pass
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
                raise RobotBusy("robot", f"another program drives this robot"
                                         f"{' (' + holder + ')' if holder else ''}: stop it "
                                         "first (systemctl stop casterbrake)") from None
            raise
        if writable and stat.S_ISREG(os.fstat(fd).st_mode):
            # who holds it, for the next one's error message and `casterbrake reset`: one
            # fixed-width record written in place, never truncating (a file planted there
            # keeps its length; only a regular file is written at all)
            os.pwrite(fd, f"{who} pid {os.getpid()}".encode()[:RECORD - 1].ljust(RECORD - 1)
                      + b"\n", 0)
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> InstanceLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def open_robot(config: Any, who: str) -> RobotIO:
    """The config's backend, after taking the robot's lock (if it has one): the lock is
    released when the backend shuts down. ``who`` names the holder in the refusal."""
    sc = config.scenario
    lock = InstanceLock(config.lock_file).acquire(who) if config.lock_file else None
    try:
        io = create_io(sc.backend, sc.params, sc.backend_options)
    except BaseException:
        if lock is not None:
            lock.release()
        raise
    if lock is not None:
        io.closers.append(lock.release)
    return io
