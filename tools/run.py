"""``casterbrake run``: the firmware in real time — what the systemd service runs.

With no ``--config`` it uses the shipped paper-robot config on the simulated backend (the
path scenario's world and person, stepped in real time), so it shows the real loop working
on any machine. A live status line (state, speed, timing) goes to a terminal; under systemd
the same text goes out as ``STATUS=``. SIGTERM (or SIGINT, or ``--duration``) stops it
cleanly: ``STOPPING=1``, the brakes ramp to the safe hold, devices deactivate. SIGHUP is
a person's reset (``casterbrake reset``, ``systemctl reload casterbrake``): taken only in
FAULT. Exit 0 after a clean stop, 2 on bad input, 3 when the run ended in FAULT or the
self-test failed.
"""

from __future__ import annotations

import dataclasses
import logging
import signal
import sys
import threading

from control.config import ConfigError, check_output_file, check_output_folder
from firmware_py import jsonsafe, realtime
from firmware_py.atomic_file import replace_file
from firmware_py.config import load_firmware_config
from firmware_py.firmware import EventLogger, Firmware
from firmware_py.instance_lock import open_robot
from firmware_py.notify import Notifier, WatchdogPinger
from hal.registry import available_backends


def add_arguments(p) -> None:
    p.add_argument("--config", default=None,
                   help="firmware config TOML (default: the shipped paper robot on the sim)")
    p.add_argument("--backend", default=None,
                   help=f"backend name: {', '.join(available_backends())} (overrides the "
                        "config's [scenario] backend)")
    p.add_argument("--duration", type=float, default=None,
                   help="stop cleanly after this many seconds (default: run until SIGTERM)")
    p.add_argument("--telemetry", default=None, help="telemetry log folder (overrides config)")
    p.add_argument("--robot-id", default=None,
                   help="the robot's id in the log and on the fleet network (overrides "
                        "[telemetry] robot_id)")
    p.add_argument("--live-socket", default=None,
                   help="serve the live stream for `casterbrake bridge` on this AF_UNIX "
                        "socket (overrides [telemetry] live_socket; '' turns it off)")
    p.add_argument("--no-realtime", action="store_true",
                   help="skip SCHED_FIFO, mlockall and the other real-time steps")
    p.add_argument("--summary", default=None, help="write the run's summary JSON here")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.add_argument("--state-file", default=None,
                   help="the restart interlock's file (overrides [firmware] state_file): a "
                        "FAULT persisted there holds after a restart until a reset")


MAX_DURATION_S = 366 * 86400.0          # a year


def build(args):
    if args.duration is not None and not 0 < args.duration <= MAX_DURATION_S:
        raise ConfigError("--duration", args.duration, f"must be > 0 and ≤ {MAX_DURATION_S:g} "
                                                       "seconds (leave it out to run until "
                                                       "stopped)", source="run")
    if args.summary:
        check_output_file(args.summary, "--summary", source="run")
    if args.telemetry:
        check_output_folder(args.telemetry, "--telemetry", source="run")
    if args.backend:
        # re-read the document with the backend set, so its options come from the table
        # the backend's spec names ([sim] or [hardware])
        from firmware_py.config import SHIPPED_CONFIGS, parse_firmware, read_document
        document, source = read_document(args.config or "robot", SHIPPED_CONFIGS, "configs",
                                         "--config")
        document.setdefault("scenario", {})["backend"] = args.backend
        config = parse_firmware(document, source)
    else:
        config = load_firmware_config(args.config)
    if args.telemetry:
        config = dataclasses.replace(
            config, telemetry=dataclasses.replace(config.telemetry, folder=args.telemetry))
    if args.robot_id is not None or args.live_socket is not None:
        from firmware_py.config import check_robot_id
        tc = config.telemetry
        if args.robot_id is not None:
            check_robot_id(args.robot_id, "--robot-id", "run")
            tc = dataclasses.replace(tc, robot_id=args.robot_id)
        if args.live_socket is not None:
            if len(args.live_socket.encode()) > 100:
                raise ConfigError("--live-socket", args.live_socket, "an AF_UNIX path must "
                                  "be under 100 bytes", source="run")
            tc = dataclasses.replace(tc, live_socket=args.live_socket)
        config = dataclasses.replace(config, telemetry=tc)
    if args.state_file:
        config = dataclasses.replace(config, state_file=args.state_file)
    if config.scenario.backend_options.get("wall_clock") == "virtual":
        # a wall clock that moves only when slept on never sleeps: at SCHED_FIFO the loop
        # would take its CPU whole. It is for tests of the real-time path, in one process.
        raise ConfigError("sim.wall_clock", "virtual", "is for in-process tests: casterbrake "
                          "run keeps the host's time (leave it out, or \"monotonic\")",
                          source="run")
    io = open_robot(config, "casterbrake run")
    return config, io


# exit codes (docs/firmware.md): what the service manager and a person read from them
EXIT_STOPPED = 0        # a stop request (SIGTERM, SIGINT, --duration) ended a clean run
EXIT_BAD_INPUT = 2      # a bad config, calibration file or argument (tools.cli)
EXIT_FAULT = 3          # the run ended in FAULT, or the self-test failed


class Signals:
    """The process's signal handlers, installed before anything else (a SIGHUP's default
    action would kill the process while it starts). Before the firmware exists a stop is
    remembered and a reset ignored (there is no FAULT to clear); after, they go to it."""

    def __init__(self) -> None:
        self.firmware: Firmware | None = None
        self.stop = False
        self.notifier: Notifier | None = None
        self.ignored_resets = 0

    def install(self) -> None:
        from . import entry  # what came before (tools/entry.py)
        self.stop = self.stop or entry.STOP[0]
        self.ignored_resets += entry.HANGUPS[0]
        signal.signal(signal.SIGTERM, self._on_stop)
        signal.signal(signal.SIGINT, self._on_stop)
        signal.signal(signal.SIGHUP, self._on_reset)

    def attach(self, firmware: Firmware, notifier: Notifier) -> None:
        self.notifier = notifier
        self.firmware = firmware
        if self.stop:
            firmware.request_stop()

    def _on_stop(self, signum, frame) -> None:
        self.stop = True
        if self.firmware is not None:
            self.firmware.request_stop()
        if self.notifier is not None:
            self.notifier.send("STOPPING=1")

    def _on_reset(self, signum, frame) -> None:
        if self.firmware is not None:
            self.firmware.request_reset()       # taken in FAULT only; logged otherwise
        else:
            self.ignored_resets += 1


def main(args) -> int:
    signals = Signals()
    signals.install()                  # first: before the config, the devices, the loop
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    config, io = build(args)
    firmware = Firmware(config, io)
    notifier = Notifier()
    log = logging.getLogger("casterbrake.run")
    signals.attach(firmware, notifier)
    if signals.ignored_resets:
        log.warning("%d reset(s) while starting ignored: there was no FAULT to clear",
                    signals.ignored_resets)

    if not args.no_realtime:
        for step, ok, detail in realtime.apply(config.realtime):
            (log.info if ok else log.warning)("realtime %s: %s", step, detail)
    events = EventLogger(firmware)
    events.start()
    # READY=1 either way: the service is up, and in FAULT it holds the brakes and waits for
    # a person's reset (a start that never became ready would be killed and restarted)
    if not firmware.selftest():
        notifier.send("READY=1", "STATUS=" + (f"FAULT (selftest): {firmware.fault_reason}"
                                              if firmware.fault_reason
                                              else "stopped during the selftest"))
    else:
        notifier.send("READY=1", "STATUS=" + firmware.status())
    # the watchdog is pinged in every state while the loop advances: a FAULT holds the
    # brakes in a live loop (a dead loop is what systemd must restart, and the restart comes
    # up in FAULT again: the interlock)
    pinger = WatchdogPinger(
        notifier, heartbeat=lambda: firmware.cycles, healthy=lambda: True,
        status=firmware.status)
    pinger.start()
    status_stop = threading.Event()
    status_thread = None
    if not args.quiet and sys.stderr.isatty():
        def show():
            realtime.demote_current_thread()
            while not status_stop.wait(0.5):
                sys.stderr.write("\r\033[K" + firmware.status())
                sys.stderr.flush()
        status_thread = threading.Thread(target=show, name="status", daemon=True)
        status_thread.start()
    try:
        try:
            final = firmware.run(args.duration)
        except Exception as exc:  # noqa: BLE001 - the brakes are held (Firmware.run): exit 3
            log.error("the loop ended by %s: %s (the brakes were told to hold)",
                      type(exc).__name__, exc)
            final = firmware.state
    finally:
        status_stop.set()
        if status_thread:
            status_thread.join(1.0)
            sys.stderr.write("\n")
        pinger.stop()
        notifier.send("STOPPING=1", "STATUS=" + firmware.status())
        events.stop()
        realtime.undo_gc()
        io.shutdown()
    summary = firmware.summary()
    text = jsonsafe.dumps(summary)
    if args.summary:
        try:
            replace_file(args.summary, (text + "\n").encode(), durable=False)
        except OSError as exc:           # the run is over: say so, keep its exit code
            log.error("cannot write the summary to %s: %s", args.summary, exc)
    lat, comp = summary["lateness_us"], summary["compute_us"]
    print(f"{final.name}: {summary['cycles']} cycles, overruns {summary['overruns']}, "
          f"lateness p50/p99/max {lat['p50']:.0f}/{lat['p99']:.0f}/{lat['max']:.0f} us, "
          f"compute p50/p99/max {comp['p50']:.0f}/{comp['p99']:.0f}/{comp['max']:.0f} us"
          + (f", fault: {summary['fault']}" if summary["fault"] else ""))
    if summary["telemetry"]:
        t = summary["telemetry"]
        folder = firmware.writer.folder if firmware.writer else config.telemetry.folder
        print(f"telemetry: {t['written']} records in {folder} "
              f"(dropped {t['dropped_in_loop']} in the loop, {t['lost_on_disk']} on disk errors)")
    for role, counters in summary["devices"].items():
        if counters:
            print(f"{role}: " + ", ".join(f"{k}={v}" for k, v in counters.items()))
    # FAULT at the end (the stop ramped from a FAULT, or the self-test failed): exit 3
    ended_in_fault = firmware.fault_reason is not None
    return EXIT_FAULT if ended_in_fault else EXIT_STOPPED
