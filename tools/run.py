"""``casterbrake run``: the firmware in real time — what the systemd service runs.

With no ``--config`` it uses the shipped paper-robot config on the simulated backend (the
path scenario's world and person, stepped in real time), so it shows the real loop working
on any machine. A live status line (state, speed, timing) goes to a terminal; under systemd
the same text goes out as ``STATUS=``. SIGTERM (or SIGINT, or ``--duration``) stops it
cleanly: ``STOPPING=1``, the brakes ramp to the safe hold, devices deactivate, exit 0.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import signal
import sys
import threading
from pathlib import Path

from control.config import ConfigError
from firmware_py import realtime
from firmware_py.config import load_firmware_config
from firmware_py.firmware import EventLogger, Firmware, State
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
    p.add_argument("--no-realtime", action="store_true",
                   help="skip SCHED_FIFO, mlockall and the other real-time steps")
    p.add_argument("--summary", default=None, help="write the run's summary JSON here")
    p.add_argument("--quiet", action="store_true", help="no live status line")


def build(args):
    if args.duration is not None and not args.duration > 0:
        raise ConfigError("--duration", args.duration, "must be > 0 seconds", source="run")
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
    io = open_robot(config, "casterbrake run")
    return config, io


def main(args) -> int:
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    config, io = build(args)
    firmware = Firmware(config, io)
    notifier = Notifier()
    log = logging.getLogger("casterbrake.run")

    def on_signal(signum, frame):
        firmware.request_stop()
        notifier.send("STOPPING=1")

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGHUP, lambda s, f: firmware.request_reset())

    if not args.no_realtime:
        for step, ok, detail in realtime.apply(config.realtime):
            (log.info if ok else log.warning)("realtime %s: %s", step, detail)
    events = EventLogger(firmware)
    events.start()
    if not firmware.selftest():
        notifier.send("STATUS=" + (f"selftest failed: {firmware.fault_reason}"
                                   if firmware.fault_reason else "stopped during the selftest"))
    else:
        notifier.send("READY=1", "STATUS=" + firmware.status())
    pinger = WatchdogPinger(
        notifier, heartbeat=lambda: firmware.cycles,
        healthy=lambda: firmware.state in (State.RUNNING, State.READY),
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
        final = firmware.run(args.duration)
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
    text = json.dumps(summary, indent=2)
    if args.summary:
        Path(args.summary).write_text(text + "\n")
    lat, comp = summary["lateness_us"], summary["compute_us"]
    print(f"{final.name}: {summary['cycles']} cycles, overruns {summary['overruns']}, "
          f"lateness p50/p99/max {lat['p50']:.0f}/{lat['p99']:.0f}/{lat['max']:.0f} us, "
          f"compute p50/p99/max {comp['p50']:.0f}/{comp['p99']:.0f}/{comp['max']:.0f} us"
          + (f", fault: {summary['fault']}" if summary["fault"] else ""))
    if summary["telemetry"]:
        t = summary["telemetry"]
        print(f"telemetry: {t['written']} records in {config.telemetry.folder} "
              f"(dropped {t['dropped_in_loop']} in the loop, {t['lost_on_disk']} on disk errors)")
    for role, counters in summary["devices"].items():
        if counters:
            print(f"{role}: " + ", ".join(f"{k}={v}" for k, v in counters.items()))
    return 0
