"""The Zenoh side of ``casterbrake bridge`` and ``casterbrake fleet``: key names, the
session's configuration from the command line, the telemetry batch format.

Keys (``<id>`` the robot id, ``[telemetry] robot_id``):

* ``casterbrake/<id>/state`` — JSON, on every change of state or mode and once a second;
* ``casterbrake/<id>/telemetry`` — batches of cycle records (:func:`encode_rows`);
* ``casterbrake/<id>/events`` — JSON: transitions, warnings (as on the MCAP ``/events``);
* ``casterbrake/<id>/status`` — a queryable: the latest status as JSON (what
  ``casterbrake fleet`` shows).

By default the session is Zenoh's own default (peer mode, multicast scouting on the local
network): robots and laptops on one network find each other. ``--zenoh-connect`` /
``--zenoh-listen`` name endpoints (``tcp/10.0.0.5:7447``), ``--no-multicast`` turns
scouting off (the tests: loopback only), ``--zenoh-config FILE`` takes a whole JSON5
config.
"""

from __future__ import annotations

import json
import struct
from typing import Any

PREFIX = "casterbrake"


def key(robot_id: str, leaf: str) -> str:
    return f"{PREFIX}/{robot_id}/{leaf}"


def add_arguments(p) -> None:
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT",
                   help="a Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT",
                   help="a Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")
    p.add_argument("--no-multicast", action="store_true",
                   help="no multicast scouting: only the endpoints given")
    p.add_argument("--zenoh-config", default=None, metavar="FILE",
                   help="a Zenoh JSON5 config file (the options above apply on top)")


def _endpoint(value: str, flag: str) -> str:
    from control.config import ConfigError
    proto, _, rest = value.partition("/")
    if proto not in ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws") or not rest:
        raise ConfigError(flag, value, "must be a Zenoh endpoint such as tcp/127.0.0.1:7447",
                          source="zenoh")
    return value


def session_config(args, listen_by_default: bool = True) -> Any:
    """A ``zenoh.Config`` from the command line (see the module's doc). Without
    ``listen_by_default`` (``casterbrake fleet``, a client) the session listens on nothing
    unless told to: Zenoh's own default is every interface."""
    import zenoh

    from control.config import ConfigError, read_text_file
    if args.zenoh_config:
        try:
            config = zenoh.Config.from_json5(read_text_file(args.zenoh_config,
                                                            "--zenoh-config"))
        except (OSError, ValueError) as exc:
            raise ConfigError("--zenoh-config", args.zenoh_config, str(exc),
                              source="zenoh") from None
        except Exception as exc:  # noqa: BLE001 - zenoh's own parse error
            raise ConfigError("--zenoh-config", args.zenoh_config, f"not a Zenoh config "
                              f"({exc})", source="zenoh") from None
    else:
        config = zenoh.Config()
    connect = [_endpoint(e, "--zenoh-connect") for e in args.zenoh_connect]
    listen = [_endpoint(e, "--zenoh-listen") for e in args.zenoh_listen]
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(connect))
    if listen or (not listen_by_default and not args.zenoh_config):
        config.insert_json5("listen/endpoints", json.dumps(listen))
    if args.no_multicast:
        config.insert_json5("scouting/multicast/enabled", "false")
    return config


# ------------------------------------------------------------------ telemetry batches
MAGIC = b"CBT1"
_HEAD = struct.Struct("<4sI")
_COUNT = struct.Struct("<I")


def encode_rows(columns: list[str], units: list[str], epoch_offset_ns: int, rows: bytes,
                count: int) -> bytes:
    """A batch: ``CBT1``, a u32-prefixed JSON header (columns, units, epoch offset), a u32
    row count, the rows (little-endian float64): self-describing, a few % over the rows."""
    head = json.dumps({"columns": columns, "units": units,
                       "epoch_offset_ns": epoch_offset_ns}).encode()
    return _HEAD.pack(MAGIC, len(head)) + head + _COUNT.pack(count) + rows


def decode_rows(payload: bytes) -> tuple[dict[str, Any], Any]:
    """(header, rows as a float64 array (count, columns)) of a telemetry batch."""
    import numpy as np
    if len(payload) < _HEAD.size or payload[:4] != MAGIC:
        raise ValueError("not a casterbrake telemetry batch")
    _, n = _HEAD.unpack_from(payload)
    head = json.loads(payload[_HEAD.size:_HEAD.size + n])
    (count,) = _COUNT.unpack_from(payload, _HEAD.size + n)
    body = payload[_HEAD.size + n + 4:]
    width = len(head["columns"])
    if len(body) != 8 * width * count:
        raise ValueError(f"telemetry batch of {len(body)} bytes for {count} rows of {width}")
    return head, np.frombuffer(body, dtype="<f8").reshape(count, width)
