"""A subscriber process for bench_live.py: counts the cycle records it receives through the
bridge, over Foxglove's WebSocket (``ws HOST PORT SECONDS``) or Zenoh (``zenoh ENDPOINT
ROBOT SECONDS``), and prints JSON: the count and the first/last record's t_s (the
benchmark compares them with the firmware's log to count what was lost)."""

from __future__ import annotations

import json
import struct
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]


def ws(host: str, port: int, seconds: float) -> dict:
    from foxglove_ws_client import FoxgloveClient
    client = FoxgloveClient(host, port)
    times = []
    end = time.monotonic() + seconds
    client.sock.settimeout(1.0)
    subscribed = None
    while time.monotonic() < end:
        cycle = [c for c in client.channels.values() if c["topic"] == "/cycle"]
        if cycle and cycle[0]["id"] != subscribed:         # (re)advertised: subscribe
            subscribed = cycle[0]["id"]
            client.subscribe(1, int(subscribed))
        try:
            kind, data = client.receive()
        except TimeoutError:
            continue
        if kind == "binary" and data[0] == 1:
            times.append(struct.unpack_from("<d", data, 13 + 4)[0])
    client.close()
    return {"count": len(times), "first_t_s": times[0] if times else None,
            "last_t_s": times[-1] if times else None,
            "out_of_order": sum(1 for a, b in zip(times, times[1:], strict=False) if b <= a)}


def zenoh_sub(endpoint: str, robot: str, seconds: float) -> dict:
    import zenoh

    from tools.zenoh_net import decode_rows, key
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    times: list[float] = []
    batches = [0]

    def on_sample(sample):
        head, rows = decode_rows(sample.payload.to_bytes())
        times.extend(rows[:, head["columns"].index("t_s")].tolist())
        batches[0] += 1
    sub = session.declare_subscriber(key(robot, "telemetry"), on_sample)
    time.sleep(seconds)
    sub.undeclare()
    session.close()
    return {"count": len(times), "batches": batches[0],
            "first_t_s": times[0] if times else None, "last_t_s": times[-1] if times else None,
            "out_of_order": sum(1 for a, b in zip(times, times[1:], strict=False) if b <= a)}


if __name__ == "__main__":
    if sys.argv[1] == "ws":
        result = ws(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]))
    else:
        result = zenoh_sub(sys.argv[2], sys.argv[3], float(sys.argv[4]))
    print(json.dumps(result))
