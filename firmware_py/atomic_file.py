"""Files written whole or not at all, never through a link: a ``mkstemp`` file in the
target's folder (O_EXCL, a random name), written, fsync'd if asked, renamed over the target
(``os.replace`` replaces a link itself, never its target), the folder fsync'd; the temp file
removed on every error path, and the stop signals held meanwhile. The state file, the
calibration file and the run summary use it."""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
from pathlib import Path

_STOP_SIGNALS = {signal.SIGTERM, signal.SIGINT, signal.SIGHUP}


def replace_file(path: str | Path, data: bytes, mode: int = 0o644, durable: bool = True) -> None:
    # the stop signals wait until the file is in place or gone: a handler that raises
    # (SIGTERM ends a tool) between the temp file's making and its removal would leave it
    old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        _replace(Path(path), data, mode, durable)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)


def _replace(path: Path, data: bytes, mode: int, durable: bool) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    if durable:
        with contextlib.suppress(OSError):
            dfd = os.open(path.parent, os.O_RDONLY | os.O_DIRECTORY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
