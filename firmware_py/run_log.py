"""A run's log as MCAP messages: telemetry rows and events in, the channels of
:mod:`firmware_py.log_channels` out. The firmware's telemetry writer (live, off the real-time
thread) and ``casterbrake sim`` (after a run, from its in-memory record) both write through
it, so both files are the same format with the same channels.

Times: a row's ``t_s`` is the injected clock's (monotonic on the robot, simulated time in
the simulator). A message's log time is that plus the run's ``epoch_offset_ns`` (the wall
clock minus the injected clock, taken once at the start), so Foxglove shows the run at the
time of day it happened and the cycle-to-cycle spacing is the loop's own.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import BinaryIO

from . import log_channels as lc
from .mcap_writer import McapWriter


class RunLog:
    """Turns rows (little-endian float64, ``columns`` wide) and events into messages on one
    :class:`McapWriter` at a time (:meth:`open` a file, :meth:`close` it; the telemetry
    writer opens the next segment when one is full)."""

    def __init__(self, columns: Sequence[str], units: Sequence[str], *, robot_id: str,
                 epoch_offset_ns: int, state_names: Mapping[int, str],
                 mode_names: Mapping[int, str], pose_rate_hz: float = 50.0,
                 state_rate_hz: float = 10.0, metadata: Mapping[str, str] | None = None,
                 chunk_bytes: int = 1 << 20) -> None:
        self.columns = list(columns)
        self.units = list(units)
        self.width = len(self.columns)
        self.row_bytes = 8 * self.width
        self.robot_id = robot_id
        self.epoch_offset_ns = epoch_offset_ns
        self.state_names = dict(state_names)
        self.mode_names = dict(mode_names)
        self.pose_period_s = 1.0 / pose_rate_hz
        self.state_period_s = 1.0 / state_rate_hz
        self.metadata = dict(metadata or {})
        self.chunk_bytes = chunk_bytes
        col = {c: i for i, c in enumerate(self.columns)}
        try:
            self._i_t = col["t_s"]
            self._i_state = col["state"]
            self._i_mode = col["mode"]
            self._i_pose = (col["x_m"], col["y_m"], col["heading_rad"])
            self._i_speed = col["vx_m_s"]
        except KeyError as exc:
            raise ValueError(f"telemetry has no column {exc}: the log needs t_s, state, "
                             "mode, x_m, y_m, heading_rad and vx_m_s") from None
        self.definitions = lc.channel_definitions(self.columns, self.units)
        self.mcap: McapWriter | None = None
        self._channel: dict[str, int] = {}
        self._last_pose_s = -1e300
        self._last_state_s = -1e300
        self._last_state: tuple[int, int] | None = None
        self.fault: str | None = None          # the reason of the FAULT in force, from events
        self.rows = 0
        self.messages = 0

    # ------------------------------------------------------------------- files
    def open(self, stream: BinaryIO) -> McapWriter:
        """Start an MCAP file on ``stream``: its schemas, channels and the run's metadata."""
        w = McapWriter(stream, chunk_bytes=self.chunk_bytes)
        w.start()
        self.attach(w)
        return w

    def attach(self, w) -> None:
        """Write to ``w``: an :class:`McapWriter`, or anything with its
        ``register_schema``, ``register_channel``, ``add_message``, ``add_batch``,
        ``add_metadata`` and ``finish`` (the bridge's Foxglove channels)."""
        self._channel = {}
        for topic, name, encoding, data, message_encoding, meta in self.definitions:
            schema = w.register_schema(name, encoding, data)
            self._channel[topic] = w.register_channel(topic, message_encoding, schema, meta)
        w.add_metadata("casterbrake.run", {
            "robot_id": self.robot_id, "epoch_offset_ns": str(self.epoch_offset_ns),
            "columns": json.dumps(self.columns), "units": json.dumps(self.units),
            **self.metadata})
        self.mcap = w
        # a new file starts with the pose and the state, whatever came before
        self._last_pose_s = self._last_state_s = -1e300

    def restart(self, epoch_offset_ns: int) -> None:
        """The same channels for a new run (the bridge, after the firmware restarted)."""
        self.epoch_offset_ns = epoch_offset_ns
        self._last_pose_s = self._last_state_s = -1e300
        self._last_state = None
        self.fault = None

    def close(self, summary: Mapping[str, str] | None = None) -> None:
        if self.mcap is None:
            return
        if summary:
            self.mcap.add_metadata("casterbrake.summary", summary)
        self.mcap.finish()
        self.mcap = None

    # ---------------------------------------------------------------- messages
    def time_ns(self, t_s: float) -> int:
        return self.epoch_offset_ns + int(round(t_s * 1e9))

    def add_rows(self, rows: memoryview | bytes, count: int) -> None:
        """``count`` rows, back to back (a view of the telemetry ring): every one on
        ``/cycle`` in one batch; the pose where its period is due; the state where it
        changes or its period is due. Array operations, not a Python step per row: this
        runs on the writer thread, which shares the interpreter with the loop."""
        import numpy as np

        w = self.mcap
        if w is None or count <= 0:
            return
        size = self.row_bytes
        data = np.frombuffer(rows, dtype="<f8", count=count * self.width).reshape(
            count, self.width)
        t = data[:, self._i_t]
        times = self.epoch_offset_ns + np.round(t * 1e9).astype(np.int64)
        w.add_batch(self._channel[lc.CYCLE_TOPIC], times, rows[:count * size], size,
                    lc.CDR_LE)
        ix, iy, ih = self._i_pose
        while True:
            k = int(np.searchsorted(t, self._last_pose_s + self.pose_period_s))
            if k >= count:
                break
            self._last_pose_s = float(t[k])
            t_ns = int(times[k])
            x, y, h = float(data[k, ix]), float(data[k, iy]), float(data[k, ih])
            w.add_message(self._channel[lc.TF_TOPIC], t_ns, lc.frame_transform(t_ns, x, y, h))
            w.add_message(self._channel[lc.POSE_TOPIC], t_ns, lc.pose_in_frame(t_ns, x, y, h))
            self.messages += 2
        states = data[:, self._i_state]
        modes = data[:, self._i_mode]
        k = 0
        while k < count:
            last = self._last_state
            if last is None:
                change = k
            else:
                differs = np.flatnonzero((states[k:] != last[0]) | (modes[k:] != last[1]))
                change = k + int(differs[0]) if differs.size else count
            due = int(np.searchsorted(t, self._last_state_s + self.state_period_s))
            j = min(change, max(due, k))
            if j >= count:
                break
            codes = (int(states[j]), int(modes[j]))
            self._last_state = codes
            self._last_state_s = float(t[j])
            t_ns = int(times[j])
            w.add_message(self._channel[lc.STATE_TOPIC], t_ns, self.state_message(
                t_ns, codes, float(data[j, self._i_speed])))
            self.messages += 1
            k = j + 1
        self.rows += count
        self.messages += count

    def state_message(self, t_ns: int, codes: tuple[int, int], speed: float) -> bytes:
        name = self.state_names.get(codes[0], str(codes[0]))
        return lc.state(t_ns, self.robot_id, name, self.mode_names.get(codes[1], str(codes[1])),
                        self.fault if name == "FAULT" else None, speed)

    def add_event(self, t_s: float, level: int, text: str) -> None:
        if self.mcap is None:
            return
        t_ns = self.time_ns(t_s)
        self.mcap.add_message(self._channel[lc.EVENTS_TOPIC], t_ns, lc.log(t_ns, level, text))
        self.messages += 1

    def add_transition(self, t_s: float, old: str, new: str, reason: str) -> None:
        """A state transition: an event (WARNING into FAULT, INFO otherwise); a FAULT's
        reason goes on the state channel until the FAULT ends."""
        if new == "FAULT":
            self.fault = reason
        elif old == "FAULT":
            self.fault = None
        self.add_event(t_s, lc.WARNING if new == "FAULT" else lc.INFO,
                       f"{old} -> {new}: {reason}")


def write_mcap(path: str, log: RunLog, data, transitions: Sequence[Sequence] = (),
               summary: Mapping[str, str] | None = None) -> None:
    """A whole run at once (``casterbrake sim``): ``data`` a (rows, columns) float array,
    ``transitions`` the firmware's (t, old, new, reason) list, interleaved with the rows by
    time so every message lands in time order."""
    import numpy as np

    rows = np.ascontiguousarray(data, dtype="<f8")
    raw = memoryview(rows.tobytes())
    t = rows[:, log._i_t] if len(rows) else np.zeros(0)
    with open(path, "xb") as f:
        log.open(f)
        start = 0
        for event in sorted(transitions, key=lambda e: e[0]):
            end = int(np.searchsorted(t, event[0], side="left"))
            if end > start:
                log.add_rows(raw[start * log.row_bytes:end * log.row_bytes], end - start)
                start = end
            log.add_transition(float(event[0]), str(event[1]), str(event[2]), str(event[3]))
        if len(rows) > start:
            log.add_rows(raw[start * log.row_bytes:], len(rows) - start)
        log.close(summary)


def read_cycles(path: str):
    """(columns, units, data (rows, columns) float64, run metadata) of the ``/cycle``
    channel of one MCAP file, with the ``mcap`` library (the ``tools`` extra). A file cut
    short (a run that lost power) reads up to its last whole record. Anything that is not
    such a log raises ValueError naming the file and what is wrong."""
    import numpy as np
    try:
        from mcap.stream_reader import StreamReader
    except ImportError as exc:
        raise ImportError("reading MCAP logs needs the mcap package: pip install "
                          "'casterbrake[tools]'") from exc
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Message, Metadata

    columns: list[str] | None = None
    units: list[str] = []
    cycle_channels: set[int] = set()
    parts: list[bytes] = []
    meta: dict[str, str] = {}
    truncated = None
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False, validate_crcs=True).records:
                if isinstance(record, Channel) and record.topic == lc.CYCLE_TOPIC:
                    names = json.loads(record.metadata.get("columns", "null"))
                    if (not isinstance(names, list) or not names
                            or not all(isinstance(c, str) for c in names)):
                        raise ValueError(f"channel {lc.CYCLE_TOPIC}: no list of column names")
                    if columns is not None and names != columns:
                        raise ValueError(f"two {lc.CYCLE_TOPIC} channels with other columns")
                    columns = names
                    found = json.loads(record.metadata.get("units", "[]"))
                    units = found if isinstance(found, list) else []
                    cycle_channels.add(record.id)
                elif isinstance(record, Message) and record.channel_id in cycle_channels:
                    assert columns is not None
                    if (record.data[:4] != lc.CDR_LE
                            or len(record.data) != 4 + 8 * len(columns)):
                        raise ValueError(f"a {lc.CYCLE_TOPIC} message of {len(record.data)} "
                                         f"bytes (expected {4 + 8 * len(columns)})")
                    parts.append(record.data[4:])
                elif isinstance(record, Metadata) and record.name == "casterbrake.run":
                    meta = dict(record.metadata)
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None
        except (EOFError, RecursionError, EndOfFile) as exc:
            truncated = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        except Exception as exc:  # noqa: BLE001 - the mcap library's errors, struct's
            if not parts:
                raise ValueError(f"{path}: not a readable MCAP log ({type(exc).__name__}: "
                                 f"{exc})") from None
            truncated = f"{type(exc).__name__}: {exc}"
    if columns is None:
        raise ValueError(f"{path}: no {lc.CYCLE_TOPIC} channel (not a casterbrake log)")
    if truncated:
        meta["truncated"] = truncated
    data = np.frombuffer(b"".join(parts), dtype="<f8").reshape(-1, len(columns))
    return columns, units, data, meta
