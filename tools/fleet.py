"""``casterbrake fleet``: every robot on the Zenoh network, as a table.

Asks ``casterbrake/*/status`` (each robot's bridge answers, tools/bridge.py) and shows id,
state, FAULT reason, speed, uptime, loop lateness p99 and the last event: once
(``--once``, also ``--json``), or refreshed every ``--interval`` seconds until Ctrl-C.
A robot whose firmware is absent shows OFFLINE (its bridge answers for it); one whose
bridge is gone is not listed.
"""

from __future__ import annotations

import json
import sys
import time
from typing import Any

from control.config import ConfigError

from . import zenoh_net


def add_arguments(p) -> None:
    p.add_argument("--once", action="store_true", help="ask once, print, exit")
    p.add_argument("--json", action="store_true", help="print the statuses as JSON (a list)")
    p.add_argument("--timeout", type=float, default=2.0,
                   help="seconds to wait for the robots' answers")
    p.add_argument("--interval", type=float, default=1.0, help="refresh period, seconds")
    p.add_argument("--expect", type=int, default=0,
                   help="with --once: ask again (up to --timeout in all) until this many "
                        "robots answered")
    zenoh_net.add_arguments(p)


def query(session: Any, timeout_s: float) -> list[dict[str, Any]]:
    import zenoh
    robots: dict[str, dict[str, Any]] = {}
    # every reply as it comes (no consolidation: one slow robot must not hold the others)
    replies = session.get(f"{zenoh_net.PREFIX}/*/status", timeout=timeout_s,
                          consolidation=zenoh.ConsolidationMode.NONE)
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            status = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(status, dict):
            rid = str(status.get("robot_id") or str(reply.ok.key_expr).split("/")[1])
            status["robot_id"] = rid
            # one row per bridge (its Zenoh session), not per id: two robots with one id
            # (an SD image copied with its hostname) must not hide one another
            robots[f"{rid}\0{status.get('zid', '')}"] = status
    out = [robots[k] for k in sorted(robots)]
    counts: dict[str, int] = {}
    for r in out:
        counts[r["robot_id"]] = counts.get(r["robot_id"], 0) + 1
    for r in out:
        r["duplicate_id"] = counts[r["robot_id"]] > 1
    return out


def _cell(value: Any, fmt: str = "{}") -> str:
    return "-" if value is None or value == "" else fmt.format(value)


def table(robots: list[dict[str, Any]]) -> str:
    head = (f"{'robot':16s} {'state':9s} {'speed':>8s} {'uptime':>9s} {'loop p99':>9s} "
            f"{'age':>5s}  {'fault / last event'}")
    lines = [head, "-" * len(head)]
    for r in robots:
        note = r.get("fault") or r.get("why") or r.get("last_event") or ""
        if r.get("duplicate_id"):
            note = f"DUPLICATE ID (bridge {str(r.get('zid', ''))[:8]}) " + str(note)
        lines.append(f"{str(r.get('robot_id', '?'))[:16]:16s} {str(r.get('state', '?')):9s} "
                     f"{_cell(r.get('speed_m_s'), '{:+.2f}m/s'):>8s} "
                     f"{_cell(r.get('uptime_s'), '{:.0f}s'):>9s} "
                     f"{_cell(r.get('loop_p99_us'), '{:.0f}us'):>9s} "
                     f"{_cell(r.get('age_s'), '{:.0f}s'):>5s}  {str(note)[:60]}")
    if not robots:
        lines.append("(no robot answered)")
    return "\n".join(lines)


def main(args) -> int:
    for name, value, low, high in (("--timeout", args.timeout, 0.05, 60.0),
                                   ("--interval", args.interval, 0.1, 3600.0)):
        if not low <= value <= high:
            raise ConfigError(name, value, f"must be {low:g}…{high:g} s", source="fleet")
    if not 0 <= args.expect <= 10000:
        raise ConfigError("--expect", args.expect, "must be 0…10000", source="fleet")
    import zenoh
    session = zenoh.open(zenoh_net.session_config(args, listen_by_default=False))
    try:
        if args.once:
            # Zenoh learns the other sessions in its first moments: a first answer can be
            # partial. Ask until --expect robots answered, or the set stopped growing for
            # half a second, or --timeout.
            end = time.monotonic() + args.timeout
            seen: dict[str, dict[str, Any]] = {}
            stable_since = time.monotonic()
            while True:
                found = query(session, min(0.5, max(0.05, end - time.monotonic())))
                keys = {f"{r.get('robot_id')}\0{r.get('zid', '')}": r for r in found}
                grew = any(k not in seen for k in keys)
                seen.update(keys)
                now = time.monotonic()
                if grew:
                    stable_since = now
                if (now >= end or (args.expect and len(seen) >= args.expect)
                        or (not args.expect and seen and now - stable_since >= 0.5)):
                    break
                time.sleep(0.05)
            robots = [seen[k] for k in sorted(seen)]
            ids = [r["robot_id"] for r in robots]
            for r in robots:
                r["duplicate_id"] = ids.count(r["robot_id"]) > 1
            print(json.dumps(robots) if args.json else table(robots))
            return 0
        while True:
            robots = query(session, args.timeout)
            if args.json:
                print(json.dumps(robots), flush=True)
            else:
                sys.stdout.write("\033[H\033[J" + time.strftime("%H:%M:%S ") +
                                 f"{len(robots)} robot(s)\n" + table(robots) + "\n")
                sys.stdout.flush()
            time.sleep(args.interval)
    except KeyboardInterrupt:
        return 0
    finally:
        session.close()
