"""``casterbrake reset``: a person clears a FAULT.

It sends SIGHUP to the running firmware (``casterbrake run``, the service). The firmware
takes the reset only while it is in FAULT: it sets the devices up again, runs the
self-test, and only if that passes leaves FAULT (and clears its state file); at any other
time the reset is logged and ignored. On the robot (``[safety] software_reset = false``, the
hardware backends' default) the signal only arms the reset: the person completes it by
pressing and releasing the I/O node's reset button within 30 s. ``systemctl reload
casterbrake`` does the same (the unit's ``ExecReload``). Who may: whoever may signal the
service's process — root, or through polkit whoever may reload the unit. It is meant for
the person at the robot, who has seen why it faulted (``systemctl status casterbrake``
shows the reason).

The process is found by the robot's lock file (``[firmware] lock_file``; the hardware
backends' default ``/run/casterbrake/robot.lock``), which names the holder and its PID, or
given with ``--pid``. Either way it must be a ``casterbrake run`` process.
"""

from __future__ import annotations

import os
import re
import signal
from pathlib import Path

from control.config import ConfigError
from hal.registry import HARDWARE_LOCK_FILE


def add_arguments(p) -> None:
    p.add_argument("--lock", default=HARDWARE_LOCK_FILE,
                   help=f"the robot's lock file, naming the firmware's PID "
                        f"(default {HARDWARE_LOCK_FILE})")
    p.add_argument("--pid", type=int, default=None, help="the firmware's PID (instead)")


def _pid_from_lock(path: str) -> int:
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        try:
            text = os.read(fd, 256).decode("utf-8", "replace")
        finally:
            os.close(fd)
    except OSError as exc:
        raise ConfigError("--lock", path, f"cannot read it ({exc.strerror}): is the firmware "
                                          "running? (or give --pid)", source="reset") from None
    m = re.search(r"\bcasterbrake run pid (\d+)\b", text)
    if m is None:
        raise ConfigError("--lock", path, f"does not name a running `casterbrake run` "
                                          f"({text.strip()!r})", source="reset")
    return int(m.group(1))


def _is_firmware(pid: int) -> bool:
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return False
    words = [w.decode("utf-8", "replace") for w in cmdline]
    text = " ".join(words)
    return "run" in words and ("casterbrake" in text or "tools.cli" in text)


def main(args) -> int:
    pid = args.pid if args.pid is not None else _pid_from_lock(args.lock)
    if pid <= 1 or not _is_firmware(pid):
        raise ConfigError("--pid" if args.pid is not None else "--lock", pid,
                          "is not a running `casterbrake run` process", source="reset")
    try:
        os.kill(pid, signal.SIGHUP)
    except ProcessLookupError:
        raise ConfigError("--pid", pid, "no such process (it ended)", source="reset") from None
    except PermissionError:
        raise ConfigError("--pid", pid, "not allowed to signal it: run as root, or use "
                                        "`systemctl reload casterbrake`",
                          source="reset") from None
    print(f"reset sent to casterbrake run (pid {pid}): it is taken only in FAULT, and leaves "
          "FAULT only if the self-test passes; on the robot it only arms the reset: press and "
          "release the reset button within 30 s; see `systemctl status casterbrake`")
    return 0
