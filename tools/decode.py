"""``casterbrake decode REC``: a CAN bus recording to MCAP, through the I/O node's DBC.

``REC`` is a recording made out of process (docs/telemetry.md#recording-the-bus): a
candump log (``candump -L -e can0,0~0,#FFFFFFFF > rec.log``: every frame, error frames with
their class bits), or a BLF / ASC file (python-can's readers). The MCAP (``--out``, default
``REC.mcap``) has

* ``/can/<MESSAGE>`` — each DBC message's decoded signals (JSON, the schema from the DBC:
  units and comments), with ``e2e_ok`` (the frame's CRC-8 checked as the driver does) and
  the raw ``data``;
* ``/can/frames`` — every frame, known or not: id, flags, dlc, data (hex);
* ``/can/errors`` — ``foxglove.Log``: every error frame, its class bits and controller
  state spelled out (bus-off, error passive, restarted, …);
* metadata ``casterbrake.decode``: the recording, the DBC's version, the counts.

The candump log is parsed here, not by python-can, so an error frame keeps its CAN id's
class bits and data bytes exactly as the kernel gave them.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from control.config import ConfigError, check_output_file
from drivers import io_node_protocol as proto
from firmware_py import log_channels as lc
from firmware_py.mcap_writer import McapWriter

CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF

# include/uapi/linux/can/error.h
ERROR_CLASSES = {0x001: "TX timeout", 0x002: "lost arbitration", 0x004: "controller problem",
                 0x008: "protocol violation", 0x010: "transceiver status", 0x020: "no ACK",
                 0x040: "bus-off", 0x080: "bus error", 0x100: "controller restarted",
                 0x200: "error counters"}
CONTROLLER_STATES = {0x01: "RX overflow", 0x02: "TX overflow", 0x04: "RX warning",
                     0x08: "TX warning", 0x10: "RX error passive", 0x20: "TX error passive",
                     0x40: "back to error active"}


@dataclass(frozen=True)
class Frame:
    timestamp_ns: int
    can_id: int              # without the flags
    extended: bool
    remote: bool
    error: bool
    data: bytes
    channel: str
    error_bits: int = 0      # for an error frame: the class bits of its CAN id


_CANDUMP = re.compile(r"^\((\d+\.\d+)\)\s+(\S+)\s+([0-9A-Fa-f]{3}|[0-9A-Fa-f]{8})"
                      r"(##[0-9A-Fa-f]|#R\d?|#)([0-9A-Fa-f]*)\s*$")


def read_candump(path: Path) -> Iterator[Frame]:
    """Frames of a ``candump -L`` log. A line that is not a frame raises ValueError naming
    the line."""
    with open(path, encoding="ascii", errors="replace") as f:
        for number, line in enumerate(f, 1):
            if not line.strip():
                continue
            m = _CANDUMP.match(line.strip())
            if not m or len(m.group(5)) % 2:
                raise ValueError(f"{path}:{number}: not a candump -L line: {line.strip()[:80]!r}")
            stamp, channel, ident, sep, data = m.groups()
            raw_id = int(ident, 16)
            extended = len(ident) == 8
            error = extended and bool(raw_id & CAN_ERR_FLAG)
            seconds, fraction = stamp.split(".")
            stamp_ns = int(seconds) * 1_000_000_000 + int(fraction.ljust(9, "0")[:9])
            yield Frame(stamp_ns, raw_id & (CAN_EFF_MASK if extended else 0x7FF),
                        extended and not error, sep.startswith("#R"), error,
                        bytes.fromhex(data), channel,
                        error_bits=(raw_id & CAN_EFF_MASK) if error else 0)


def read_python_can(path: Path) -> Iterator[Frame]:
    """Frames of a BLF or ASC file, through python-can's readers (an error frame keeps
    only what the format keeps: python-can's ``is_error_frame``, its id and data)."""
    import can
    for msg in can.LogReader(str(path)):
        yield Frame(int(round(float(msg.timestamp) * 1e9)), int(msg.arbitration_id),
                    bool(msg.is_extended_id), bool(msg.is_remote_frame),
                    bool(msg.is_error_frame), bytes(msg.data),
                    str(msg.channel if msg.channel is not None else ""),
                    error_bits=int(msg.arbitration_id) & 0x3FF if msg.is_error_frame else 0)


def describe_error(frame: Frame) -> tuple[int, str]:
    """(foxglove log level, text) of an error frame."""
    bits = frame.error_bits
    parts = [name for bit, name in ERROR_CLASSES.items() if bits & bit]
    d = frame.data
    if bits & 0x004 and len(d) > 1:
        parts += [f"controller: {name}" for bit, name in CONTROLLER_STATES.items()
                  if d[1] & bit]
    if bits & 0x200 and len(d) > 7:
        parts.append(f"tx errors {d[6]}, rx errors {d[7]}")
    if not parts:
        parts.append("error frame (no class bits)")
    level = lc.ERROR if bits & (0x040 | 0x001) or (len(d) > 1 and d[1] & 0x30) else lc.WARNING
    return level, f"{frame.channel}: " + ", ".join(parts) + f" (id 0x{bits:03X}, data {d.hex()})"


def _message_schema(message) -> dict:
    props: dict = {"e2e_ok": {"type": ["boolean", "null"],
                              "description": "the frame's CRC-8/SAE-J1850 (E2E profile 1 "
                                             "style) checked; null if it carries none"},
                   "data": {"type": "string", "description": "the frame's bytes, hex"},
                   "channel": {"type": "string"}}
    for s in message.signals:
        text = " ".join(x for x in (f"[{s.unit}]" if s.unit else "",
                                    str(s.comment or "")) if x)
        props[s.name] = {"type": "number", "description": text}
    return {"title": f"casterbrake.can.{message.name}", "type": "object",
            "description": str(message.comment or ""), "properties": props}


_FRAME_SCHEMA = {"title": "casterbrake.can.Frame", "type": "object", "properties": {
    "id": {"type": "integer"}, "extended": {"type": "boolean"}, "remote": {"type": "boolean"},
    "error": {"type": "boolean"}, "dlc": {"type": "integer"}, "data": {"type": "string"},
    "channel": {"type": "string"}}}


def load_dbc(dbc: Path) -> Any:
    """The CAN database, or a ConfigError naming ``--dbc``."""
    import cantools
    try:
        db: Any = cantools.database.load_file(str(dbc))
    except Exception as exc:  # noqa: BLE001 - cantools' parse errors are of many types
        raise ConfigError("--dbc", str(dbc), f"not a DBC file ({type(exc).__name__}: "
                          f"{exc})", source="decode") from None
    if not hasattr(db, "messages"):
        raise ConfigError("--dbc", str(dbc), "not a CAN database", source="decode")
    return db


def decode(rec: Path, out: Path, dbc: Path, kind: str, db: Any = None) -> dict:
    db = db if db is not None else load_dbc(dbc)
    frames = read_candump(rec) if kind == "candump" else read_python_can(rec)
    counts = {"frames": 0, "decoded": 0, "unknown": 0, "errors": 0, "crc_failures": 0,
              "undecodable": 0}
    crc_ids = {m.frame_id for m in db.messages if any(s.name == "e2e_crc" for s in m.signals)}
    with open(out, "xb") as f:
        w = McapWriter(f)
        w.start()
        json_schema = {}

        def channel(topic: str, schema: dict) -> int:
            sid = w.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
            return w.register_channel(topic, "json", sid)
        raw_channel = channel("/can/frames", _FRAME_SCHEMA)
        error_channel = channel("/can/errors", lc.LOG)
        by_id = {}
        for m in db.messages:
            json_schema[m.frame_id] = _message_schema(m)
            by_id[m.frame_id] = (m, channel(f"/can/{m.name}", json_schema[m.frame_id]))
        for frame in frames:
            counts["frames"] += 1
            t_ns = frame.timestamp_ns
            w.add_message(raw_channel, t_ns, json.dumps({
                "id": frame.error_bits if frame.error else frame.can_id,
                "extended": frame.extended, "remote": frame.remote, "error": frame.error,
                "dlc": len(frame.data), "data": frame.data.hex(),
                "channel": frame.channel}).encode())
            if frame.error:
                counts["errors"] += 1
                level, text = describe_error(frame)
                w.add_message(error_channel, t_ns, lc.log(t_ns, level, text, "can"))
                continue
            known = by_id.get(frame.can_id) if not frame.extended and not frame.remote else None
            if known is None:
                counts["unknown"] += 1
                continue
            message, ch = known
            try:
                signals = message.decode(frame.data, decode_choices=False, scaling=True)
            except Exception:  # noqa: BLE001 - cantools' errors for a short or bad frame
                counts["undecodable"] += 1
                continue
            e2e = (proto.e2e_ok(frame.can_id, frame.data) if frame.can_id in crc_ids
                   and len(frame.data) == 8 else None)
            if e2e is False:
                counts["crc_failures"] += 1
            record: dict[str, Any] = {k: float(v) for k, v in dict(signals).items()}
            record.update(e2e_ok=e2e, data=frame.data.hex(), channel=frame.channel)
            w.add_message(ch, t_ns, json.dumps(record).encode())
            counts["decoded"] += 1
        w.add_metadata("casterbrake.decode", {
            "recording": str(rec), "format": kind, "dbc": str(dbc),
            "dbc_version": str(db.version or ""), **{k: str(v) for k, v in counts.items()}})
        w.finish()
    return counts


def add_arguments(p) -> None:
    p.add_argument("recording", help="a candump -L log (.log), a BLF (.blf) or ASC (.asc) file")
    p.add_argument("--out", default=None, help="the MCAP file (default: RECORDING.mcap)")
    p.add_argument("--dbc", default=str(proto.DBC_PATH), help="the DBC (default: the I/O node's)")
    p.add_argument("--format", choices=("auto", "candump", "blf", "asc"), default="auto",
                   help="the recording's format (default: by its suffix)")


def main(args) -> int:
    rec = Path(args.recording)
    if not rec.is_file():
        raise ConfigError("recording", str(rec), "is not a file", source="decode")
    kind = args.format
    if kind == "auto":
        kind = {".log": "candump", ".blf": "blf", ".asc": "asc"}.get(rec.suffix.lower(), "")
        if not kind:
            raise ConfigError("recording", str(rec), "has no known suffix (.log, .blf, .asc): "
                              "give --format", source="decode")
    out = Path(args.out) if args.out else rec.with_suffix(rec.suffix + ".mcap")
    check_output_file(str(out), "--out", source="decode")
    if out.exists():
        raise ConfigError("--out", str(out), "exists: not overwritten", source="decode")
    db = load_dbc(Path(args.dbc))
    try:
        counts = decode(rec, out, Path(args.dbc), kind, db)
    except ValueError as exc:
        out.unlink(missing_ok=True)
        raise ConfigError("recording", str(rec), str(exc), source="decode") from None
    except Exception as exc:  # noqa: BLE001 - a reader's or cantools' own error
        out.unlink(missing_ok=True)
        raise ConfigError("recording", str(rec), f"cannot be decoded ({type(exc).__name__}: "
                          f"{exc})", source="decode") from None
    print(f"{rec} -> {out}: " + ", ".join(f"{v} {k}" for k, v in counts.items()))
    return 0
