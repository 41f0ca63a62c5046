"""The ``casterbrake`` command's first code: the signal handlers go in before anything
else is imported (the command's own imports take about 0.2 s, and SIGHUP's default action
would kill the process meanwhile). Until ``casterbrake run`` installs its own
(:class:`tools.run.Signals`), a stop is remembered and a reset counted (there is no FAULT
to clear yet)."""

from __future__ import annotations

import signal
import sys

STOP = [False]
HANGUPS = [0]


def _stop(signum: int, frame: object) -> None:
    # a tool that is not `run` (calibrate, sim, …) ends: its own clean-up runs (the brakes
    # to the hold in the firmware's emergency path, temp files removed); `run` replaces
    # this handler with its own stop request
    STOP[0] = True
    raise SystemExit(128 + signum)


def _hangup(signum: int, frame: object) -> None:
    HANGUPS[0] += 1


def install() -> None:
    signal.signal(signal.SIGHUP, _hangup)
    signal.signal(signal.SIGTERM, _stop)


def main() -> int:
    install()
    from tools.cli import main as cli_main
    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
