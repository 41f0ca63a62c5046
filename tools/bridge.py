"""``casterbrake bridge``: the firmware's live stream, served to Foxglove and to the fleet.

It reads the stream the firmware offers on its AF_UNIX socket (firmware_py/live.py; the
real-time unit itself has no network access) and serves it

* with the Foxglove SDK's WebSocket server (``--host``/``--port``, default 127.0.0.1:8765):
  the same channels as the run's MCAP log (firmware_py/log_channels.py: ``/cycle``,
  ``/tf``, ``/pose``, ``/state``, ``/events``), made by the same code, so the Foxglove
  panels of a recorded run work live;
* on Zenoh (tools/zenoh_net.py): ``casterbrake/<id>/state``, ``/telemetry``, ``/events``
  and the queryable ``casterbrake/<id>/status`` that ``casterbrake fleet`` asks.

It is a separate process in a separate unit: it can die, stall or be absent and the loop
never knows (the firmware drops what a slow reader cannot take). It connects again every
``--retry`` seconds while the firmware is absent or restarting; meanwhile the status says
``OFFLINE``.
"""

from __future__ import annotations

import json
import logging
import math
import signal
import socket
import threading
import time
from collections.abc import Callable
from typing import Any

from control.config import ConfigError
from firmware_py import live
from firmware_py.firmware import MODE_NAMES, STATE_NAMES
from firmware_py.run_log import RunLog

from . import zenoh_net

log = logging.getLogger("casterbrake.bridge")
RECV_BYTES = 1 << 20
STALE_S = 3.0             # connected and silent this long: the status says STALE
MISMATCH_RETRY_S = 5.0    # a stream of another robot: looked at again this often
EPOCH_LIMIT_NS = 1 << 63


def add_arguments(p) -> None:
    p.add_argument("--config", default=None,
                   help="the firmware's config: its [telemetry] live_socket and robot_id")
    p.add_argument("--socket", default=None, help="the firmware's live socket (overrides)")
    p.add_argument("--robot-id", default=None, help="the robot's id (overrides the config)")
    p.add_argument("--host", default="127.0.0.1",
                   help="the Foxglove WebSocket server's address (0.0.0.0: every interface)")
    p.add_argument("--port", type=int, default=8765, help="its port (0: any free port)")
    p.add_argument("--no-foxglove", action="store_true", help="no WebSocket server")
    p.add_argument("--no-zenoh", action="store_true", help="no Zenoh session")
    p.add_argument("--retry", type=float, default=0.5,
                   help="seconds between connection attempts while the firmware is absent")
    p.add_argument("--duration", type=float, default=None,
                   help="stop after this many seconds (default: until SIGTERM)")
    p.add_argument("--ready-file", default=None,
                   help="write the bound WebSocket port and the robot id here once serving")
    zenoh_net.add_arguments(p)


class FoxgloveSink:
    """The bridge's Foxglove channels, written to as :class:`RunLog` writes an MCAP file
    (the same five methods), so the live view has exactly the recorded channels."""

    def __init__(self, context: Any) -> None:
        import foxglove
        self._foxglove = foxglove
        self.context = context
        self.schemas: dict[int, Any] = {}
        self.channels: list[Any] = []
        self.position = 0
        self.logged = 0

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = len(self.schemas) + 1
        self.schemas[schema_id] = self._foxglove.Schema(name=name, encoding=encoding, data=data)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        channel = self._foxglove.Channel(topic, schema=self.schemas[schema_id],
                                         message_encoding=message_encoding,
                                         context=self.context, metadata=metadata or {})
        self.channels.append(channel)
        return len(self.channels) - 1

    def add_message(self, channel_id: int, log_time_ns: int, data, prefix: bytes = b"",
                    publish_time_ns: int | None = None) -> None:
        self.channels[channel_id].log(prefix + bytes(data), log_time=log_time_ns)
        self.logged += 1

    def add_batch(self, channel_id: int, log_times_ns, rows, row_bytes: int,
                  prefix: bytes = b"") -> None:
        channel = self.channels[channel_id]
        for k, t in enumerate(log_times_ns):
            channel.log(prefix + bytes(rows[k * row_bytes:(k + 1) * row_bytes]),
                        log_time=int(t))
        self.logged += len(log_times_ns)

    def add_metadata(self, name: str, entries: dict[str, str]) -> None:
        pass

    def finish(self) -> None:
        for channel in self.channels:
            channel.close()
        self.channels.clear()


class Bridge:
    """The stream at ``socket_path`` served to Foxglove and Zenoh (see the module's doc).
    ``clock`` (monotonic, s): the stream's freshness (STALE after ``STALE_S`` without
    cycle records) and the state key's once-a-second are measured on it, so a test can
    drive them by hand."""

    def __init__(self, socket_path: str, robot_id: str | None, *, foxglove_server: bool,
                 host: str, port: int, zenoh_config: Any | None, retry_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.socket_path = socket_path
        self.clock = clock
        self.robot_id = robot_id
        self.retry_s = retry_s
        self.host, self.port = host, port
        self.want_foxglove = foxglove_server
        self.zenoh_config = zenoh_config
        self._stop = threading.Event()
        self.server: Any = None
        self.context: Any = None
        self.session: Any = None
        self.publishers: dict[str, Any] = {}
        self.queryable: Any = None
        self.hello: dict[str, Any] | None = None
        self.run_log: RunLog | None = None
        self.sink: FoxgloveSink | None = None
        self.status: dict[str, Any] = self._offline("not connected yet")
        self.last_state: tuple[Any, ...] | None = None
        self.last_state_put = 0.0
        self.connections = 0
        self.packets = 0
        self.rows = 0
        self.bad_packets = 0
        self.last_event: str | None = None
        self.last_packet = -1e300
        self.last_rows = -1e300
        self.zid = ""
        self._i_t = 0

    # ------------------------------------------------------------------ setup
    def start(self) -> None:
        if self.want_foxglove:
            import foxglove
            self.context = foxglove.Context()
            self.server = foxglove.start_server(name=f"casterbrake {self.robot_id or ''}".strip(),
                                                host=self.host, port=self.port,
                                                context=self.context)
            self.port = self.server.port
        if self.zenoh_config is not None:
            import zenoh
            self.session = zenoh.open(self.zenoh_config)
            self.zid = str(self.session.zid())
            if self.robot_id:
                self._declare(self.robot_id)

    def _declare(self, robot_id: str) -> None:
        if self.session is None or self.queryable is not None:
            return
        for leaf in ("state", "telemetry", "events"):
            self.publishers[leaf] = self.session.declare_publisher(zenoh_net.key(robot_id, leaf))
        self.queryable = self.session.declare_queryable(zenoh_net.key(robot_id, "status"),
                                                        self._on_query)

    def _on_query(self, query: Any) -> None:
        try:
            # the robot's own key, not the query's (a wildcard): replies under one key are
            # consolidated into one
            query.reply(zenoh_net.key(self.robot_id or "unknown", "status"),
                        json.dumps(self.fleet_status()).encode())
        except Exception:  # noqa: BLE001 - a query must never kill the bridge
            log.exception("status query")

    def fleet_status(self) -> dict[str, Any]:
        status = dict(self.status)
        # fresh means cycle records: a status alone can be an old one sent again, and a
        # frozen loop sends no rows
        silent = self.clock() - self.last_rows
        if status.get("state") != "OFFLINE" and silent > STALE_S:
            # connected, but no cycles: what the firmware said last is not what it does now
            status["state"] = "STALE"
            status["why"] = (f"no cycle records from the firmware for {silent:.0f} s (last "
                             f"state {self.status.get('state')})")
        status["age_s"] = round(silent, 1) if self.last_rows > 0 else None
        status["zid"] = self.zid
        status["robot_id"] = self.robot_id or status.get("robot_id", "")
        status["last_event"] = self.last_event or status.get("last_event")
        status["bridge"] = {"connections": self.connections, "packets": self.packets,
                            "rows": self.rows, "bad_packets": self.bad_packets,
                            "foxglove_port": self.port if self.server else None}
        return status

    def _offline(self, why: str) -> dict[str, Any]:
        return {"robot_id": self.robot_id or "", "state": "OFFLINE", "mode": "", "fault": None,
                "speed_m_s": None, "uptime_s": None, "loop_p99_us": None, "why": why,
                "received": time.time()}

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> None:
        if self.sink is not None:
            self.sink.finish()
        if self.server is not None:
            self.server.stop()
        if self.session is not None:
            self.session.close()

    # -------------------------------------------------------------------- run
    def run(self, duration_s: float | None = None) -> None:
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET | socket.SOCK_CLOEXEC)
            try:
                sock.connect(self.socket_path)
            except OSError as exc:
                sock.close()
                self.status = self._offline(f"no firmware stream at {self.socket_path} "
                                            f"({exc.strerror or exc})")
                self._put_state()
                self._stop.wait(self.retry_s)
                continue
            self.connections += 1
            log.info("connected to %s", self.socket_path)
            try:
                self._serve(sock, end)
            finally:
                sock.close()
            self.status = self._offline("the firmware's stream ended")
            self._put_state()

    def _serve(self, sock: socket.socket, end: float | None) -> None:
        sock.settimeout(0.2)
        width = 0
        while not self._stop.is_set() and (end is None or time.monotonic() < end):
            try:
                packet = sock.recv(RECV_BYTES)
            except TimeoutError:
                self._put_state()             # (a silent stream turns STALE on Zenoh too)
                continue
            except OSError:
                return
            if not packet:
                return                                  # the firmware closed (or is gone)
            self.packets += 1
            self.last_packet = self.clock()
            try:
                kind, content = live.parse_packet(packet, width)
                if kind == live.HELLO:
                    if not self._hello(content):
                        return
                    width = len(content["columns"])
                elif self.run_log is None:
                    raise ValueError("a packet before the hello")
                elif kind == live.ROWS:
                    self._rows(*content)
                elif kind == live.EVENT:
                    self._event(content)
                elif kind == live.STATUS:
                    if not isinstance(content, dict):
                        raise ValueError("status: not an object")
                    content["received"] = time.time()
                    self.status = content
                    self._put_state()
            except Exception as exc:  # noqa: BLE001 - no packet ends the bridge
                self.bad_packets += 1
                if self.bad_packets <= 10 or self.bad_packets % 1000 == 0:
                    log.warning("bad packet from the firmware (%d so far): %s: %s",
                                self.bad_packets, type(exc).__name__, exc)

    def _hello(self, hello: dict[str, Any]) -> bool:
        from firmware_py.config import ROBOT_ID
        robot_id = hello.get("robot_id")
        if not isinstance(robot_id, str) or not ROBOT_ID.fullmatch(robot_id):
            raise ValueError(f"hello: robot_id {robot_id!r} is not a robot id (1–64 of "
                             "A–Z a–z 0–9 - _)")
        epoch = hello.get("epoch_offset_ns")
        if not isinstance(epoch, int) or not 0 <= epoch < EPOCH_LIMIT_NS:
            raise ValueError(f"hello: epoch_offset_ns {epoch!r} out of range")
        columns, units = hello.get("columns"), hello.get("units")
        if (not isinstance(columns, list) or not columns or "t_s" not in columns
                or not all(isinstance(c, str) for c in columns)
                or not isinstance(units, list) or len(units) != len(columns)
                or not all(isinstance(u, str) for u in units)):
            raise ValueError("hello: no valid columns and units")
        if self.robot_id and robot_id != self.robot_id:
            log.error("the stream at %s is robot %r, not %r: not served (again in %g s)",
                      self.socket_path, robot_id, self.robot_id, MISMATCH_RETRY_S)
            self.status = self._offline(f"the stream is robot {robot_id!r}")
            self._stop.wait(MISMATCH_RETRY_S)
            return False
        self.robot_id = robot_id
        self._declare(robot_id)
        previous = self.hello
        self.hello = hello
        if (self.run_log is not None and previous is not None
                and previous["columns"] == hello["columns"]
                and previous["units"] == hello["units"]):
            # the firmware restarted with the same record: the same channels go on, so a
            # Foxglove client subscribed to them keeps its panels
            self.run_log.restart(int(hello["epoch_offset_ns"]))
            return True
        if self.sink is not None:
            self.sink.finish()
        self._i_t = hello["columns"].index("t_s")
        self.run_log = RunLog(hello["columns"], hello["units"], robot_id=robot_id,
                              epoch_offset_ns=int(hello["epoch_offset_ns"]),
                              state_names=STATE_NAMES, mode_names=MODE_NAMES)
        if self.context is not None:
            self.sink = FoxgloveSink(self.context)
            self.run_log.attach(self.sink)
        return True

    def _rows(self, count: int, rows: bytes) -> None:
        assert self.run_log is not None and self.hello is not None
        import numpy as np
        t = np.frombuffer(rows, dtype="<f8").reshape(count, -1)[:, self._i_t]
        t_ns = t * 1e9 + self.run_log.epoch_offset_ns
        if not (np.isfinite(t).all() and (t_ns >= 0).all() and (t_ns < EPOCH_LIMIT_NS).all()):
            raise ValueError("rows with a time that is not finite or out of range")
        self.rows += count
        self.last_rows = self.clock()
        if self.sink is not None:
            self.run_log.add_rows(memoryview(rows), count)
        pub = self.publishers.get("telemetry")
        if pub is not None:
            pub.put(zenoh_net.encode_rows(self.hello["columns"], self.hello["units"],
                                          int(self.hello["epoch_offset_ns"]), rows, count))

    def _event(self, event: dict[str, Any]) -> None:
        assert self.run_log is not None
        t_s, level, text = float(event["t_s"]), int(event["level"]), str(event["text"])[:4096]
        t_ns = t_s * 1e9 + self.run_log.epoch_offset_ns
        if not (math.isfinite(t_s) and 0 <= t_ns < EPOCH_LIMIT_NS and 0 <= level <= 5):
            raise ValueError(f"event: time {t_s!r} or level {level!r} out of range")
        transition = event.get("transition")
        if transition:
            if self.sink is not None:
                self.run_log.add_transition(t_s, *map(str, transition))
        elif self.sink is not None:
            self.run_log.add_event(t_s, level, text)
        self.last_event = text
        pub = self.publishers.get("events")
        if pub is not None:
            pub.put(json.dumps({"t_s": t_s, "level": level, "text": text,
                                "time_ns": self.run_log.time_ns(t_s)}).encode())

    def _put_state(self) -> None:
        pub = self.publishers.get("state")
        if pub is None:
            return
        s = self.fleet_status()
        key = (s.get("state"), s.get("mode"), s.get("fault"))
        now = self.clock()
        if key != self.last_state or now - self.last_state_put >= 1.0:
            self.last_state, self.last_state_put = key, now
            pub.put(json.dumps(s).encode())


def main(args) -> int:
    from firmware_py.config import load_telemetry_config, robot_id
    if args.port is not None and not 0 <= args.port <= 65535:
        raise ConfigError("--port", args.port, "must be 0…65535", source="bridge")
    if not 0.01 <= args.retry <= 60:
        raise ConfigError("--retry", args.retry, "must be 0.01…60 s", source="bridge")
    if args.duration is not None and not 0 < args.duration <= 366 * 86400:
        raise ConfigError("--duration", args.duration, "must be > 0 s", source="bridge")
    path = args.socket
    rid = args.robot_id
    if path is None or rid is None:
        tc = load_telemetry_config(args.config)
        path = path or tc.live_socket
        rid = rid or (robot_id(tc.robot_id) if args.config else None)
    if not path:
        raise ConfigError("--socket", None, "no live socket: give --socket, or a --config "
                          "whose [telemetry] live_socket is set", source="bridge")
    if rid:
        from firmware_py.config import check_robot_id
        check_robot_id(rid, "--robot-id", "bridge")
    zconf = None if args.no_zenoh else zenoh_net.session_config(args)
    bridge = Bridge(path, rid, foxglove_server=not args.no_foxglove, host=args.host,
                    port=args.port, zenoh_config=zconf, retry_s=args.retry)
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: bridge.stop())
    bridge.start()
    try:
        log.info("bridge for %s: Foxglove ws://%s:%s, Zenoh %s", path, args.host, bridge.port,
                 "off" if zconf is None else "on")
        if args.ready_file:
            from firmware_py.atomic_file import replace_file
            replace_file(args.ready_file, json.dumps(
                {"port": bridge.port, "robot_id": rid, "socket": path}).encode())
        bridge.run(args.duration)
    finally:
        bridge.close()
    print(json.dumps({"connections": bridge.connections, "packets": bridge.packets,
                      "rows": bridge.rows, "bad_packets": bridge.bad_packets}))
    return 0
