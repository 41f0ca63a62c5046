"""The FAULT that outlives the process: the restart interlock.

Before the robot runs the firmware *arms* its state file (``armed``); a clean stop clears
it (``ok``). When the firmware enters FAULT it writes the reason and the time to the file
(``[firmware] state_file``, or ``casterbrake run --state-file``; the unit's is
``/var/lib/casterbrake/state.json``) before the cycle goes on; when a reset's self-test
passes it arms it again. A process that starts while the file holds a FAULT, or is still
armed — after a crash, a watchdog kill, a power loss, or a FAULT whose write failed (a full
disk) — comes up in FAULT with the brakes held and the reason, until a person resets it; a
robot whose file cannot be armed does not run. A file that cannot be read or parsed counts
as a FAULT too: the interlock fails to brake, never open.

Writes are atomic (a ``mkstemp`` file in the same folder, fsync'd, then ``os.replace``; the
temp file is removed on every error path); reads refuse a symlink (``O_NOFOLLOW``) or
anything but a regular file of at most 64 KiB.
"""

from __future__ import annotations

import json
import os
import stat
import time
from pathlib import Path

from .atomic_file import replace_file

MAX_BYTES = 65536


class FaultStore:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def load(self) -> tuple[str, str] | None:
        """(reason, UTC time) of the FAULT the file holds, or None if it holds none (no
        file, or a cleared one). An unreadable or damaged file is a FAULT of its own."""
        try:
            fd = os.open(self.path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK)
        except FileNotFoundError:
            return None
        except OSError as exc:
            return (f"the state file {self.path} cannot be read ({exc.strerror}): the last "
                    "state is unknown", _now())
        try:
            info = os.fstat(fd)
            if not stat.S_ISREG(info.st_mode) or info.st_size > MAX_BYTES:
                return (f"the state file {self.path} is not a regular file of at most "
                        f"{MAX_BYTES} bytes: the last state is unknown", _now())
            data = os.read(fd, MAX_BYTES + 1)
        except OSError as exc:
            return (f"the state file {self.path} cannot be read ({exc.strerror}): the last "
                    "state is unknown", _now())
        finally:
            os.close(fd)
        try:
            doc = json.loads(data.decode("utf-8"))
            state = doc["state"]
            if state == "ok":
                return None
            if state == "armed":
                return ("the previous run ended without a clean stop (a crash, a kill, a "
                        "power loss, or its FAULT could not be written)",
                        str(doc.get("time_utc", "?")))
            if state != "FAULT":
                raise ValueError(f"state {state!r}")
            return (str(doc["reason"]), str(doc["time_utc"]))
        except Exception as exc:  # noqa: BLE001 - whatever is wrong with it is a FAULT
            return (f"the state file {self.path} is damaged ({type(exc).__name__}): the "
                    "last state is unknown", _now())

    def save_fault(self, reason: str) -> None:
        self._write({"state": "FAULT", "reason": reason, "time_utc": _now()})

    def arm(self) -> None:
        """The robot is about to run: until a clean stop clears it, the file says a run is
        under way, so a process that dies without one leaves the next start in FAULT."""
        self._write({"state": "armed", "time_utc": _now()})

    def clear(self) -> None:
        self._write({"state": "ok", "time_utc": _now()})

    def _write(self, doc: dict[str, str]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        replace_file(self.path, json.dumps(doc).encode() + b"\n")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
