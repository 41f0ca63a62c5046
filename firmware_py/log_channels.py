"""The channels of a casterbrake log, recorded (MCAP) and live (the bridge): one definition,
so a run's file and the live view open in Foxglove with the same panels.

=============  ==============================  =======================================
topic          schema (encoding)               what
=============  ==============================  =======================================
``/cycle``     ``casterbrake/msg/Cycle``       every cycle's record: every telemetry column,
               (ros2msg, cdr)                  float64, its unit in the schema's comment
``/tf``        ``foxglove.FrameTransform``     ``world`` → ``base_link``, the estimated pose
               (jsonschema, json)              (``pose_rate_hz``)
``/pose``      ``foxglove.PoseInFrame``        the same pose in ``world`` (a 3D panel's
               (jsonschema, json)              pose layer, the Plot panel's x/y)
``/state``     ``casterbrake.State``           state, mode, FAULT reason; on every change
               (jsonschema, json)              and at ``state_rate_hz``
``/events``    ``foxglove.Log``                state transitions, warnings, overruns
               (jsonschema, json)
=============  ==============================  =======================================

The cycle record is ROS 2's CDR of a message of float64 fields only: a 4-byte
encapsulation header (CDR, little-endian) then the fields in order, each aligned to 8 bytes
— which is exactly the telemetry ring's row. Writing a row costs no encoding at all.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence

CYCLE_TOPIC = "/cycle"
TF_TOPIC = "/tf"
POSE_TOPIC = "/pose"
STATE_TOPIC = "/state"
EVENTS_TOPIC = "/events"

CYCLE_SCHEMA = "casterbrake/msg/Cycle"
CDR_LE = b"\x00\x01\x00\x00"          # CDR encapsulation, little-endian

WORLD_FRAME = "world"
ROBOT_FRAME = "base_link"

# foxglove.LogLevel
DEBUG, INFO, WARNING, ERROR, FATAL = 1, 2, 3, 4, 5

_FIELD = re.compile(r"^(?!.*__)[a-z][a-z0-9_]*(?<!_)$")     # a ROS 2 field name


def cycle_schema(columns: Sequence[str], units: Sequence[str]) -> bytes:
    """The ros2msg definition of the cycle record: ``float64 NAME  # [UNIT]`` a line."""
    lines = ["# casterbrake: one record per control cycle (docs/telemetry.md)"]
    for name, unit in zip(columns, units, strict=True):
        if not _FIELD.match(name):
            raise ValueError(f"telemetry column {name!r}: not a ROS 2 field name")
        lines.append(f"float64 {name}" + (f"  # [{unit}]" if unit else ""))
    return ("\n".join(lines) + "\n").encode()


def _time(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_VECTOR3 = {"title": "foxglove.Vector3", "type": "object",
            "properties": {k: {"type": "number"} for k in "xyz"}, "required": list("xyz")}
_QUATERNION = {"title": "foxglove.Quaternion", "type": "object",
               "properties": {k: {"type": "number"} for k in "xyzw"}, "required": list("xyzw")}

# Foxglove's well-known schemas, as JSON Schema (the fields Foxglove's panels read)
FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform", "type": "object",
    "properties": {"timestamp": _TIME, "parent_frame_id": {"type": "string"},
                   "child_frame_id": {"type": "string"}, "translation": _VECTOR3,
                   "rotation": _QUATERNION},
    "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation",
                 "rotation"]}
POSE_IN_FRAME = {
    "title": "foxglove.PoseInFrame", "type": "object",
    "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                   "pose": {"title": "foxglove.Pose", "type": "object",
                            "properties": {"position": _VECTOR3, "orientation": _QUATERNION},
                            "required": ["position", "orientation"]}},
    "required": ["timestamp", "frame_id", "pose"]}
LOG = {
    "title": "foxglove.Log", "type": "object",
    "properties": {"timestamp": _TIME,
                   "level": {"title": "foxglove.LogLevel", "oneOf": [
                       {"title": n, "const": k} for k, n in enumerate(
                           ("UNKNOWN", "DEBUG", "INFO", "WARNING", "ERROR", "FATAL"))]},
                   "message": {"type": "string"}, "name": {"type": "string"},
                   "file": {"type": "string"}, "line": {"type": "integer", "minimum": 0}},
    "required": ["timestamp", "level", "message", "name", "file", "line"]}
STATE = {
    "title": "casterbrake.State", "type": "object",
    "description": "The firmware's state machine (docs/firmware.md)",
    "properties": {"timestamp": _TIME, "robot_id": {"type": "string"},
                   "state": {"type": "string", "enum": ["BOOT", "SELFTEST", "READY",
                                                         "RUNNING", "FAULT", "STOPPED"]},
                   "mode": {"type": "string"}, "fault": {"type": ["string", "null"]},
                   "speed_m_s": {"type": "number"}},
    "required": ["timestamp", "state", "mode"]}

# topic -> (schema name, JSON Schema): jsonschema-encoded schemas of json messages
JSON_CHANNELS = {
    TF_TOPIC: ("foxglove.FrameTransform", FRAME_TRANSFORM),
    POSE_TOPIC: ("foxglove.PoseInFrame", POSE_IN_FRAME),
    STATE_TOPIC: ("casterbrake.State", STATE),
    EVENTS_TOPIC: ("foxglove.Log", LOG),
}


def channel_definitions(columns: Sequence[str], units: Sequence[str]
                        ) -> list[tuple[str, str, str, bytes, str, dict[str, str]]]:
    """Every channel as (topic, schema name, schema encoding, schema data, message encoding,
    channel metadata), the cycle record first."""
    out = [(CYCLE_TOPIC, CYCLE_SCHEMA, "ros2msg", cycle_schema(columns, units), "cdr",
            {"columns": json.dumps(list(columns)), "units": json.dumps(list(units))})]
    for topic, (name, schema) in JSON_CHANNELS.items():
        out.append((topic, name, "jsonschema", json.dumps(schema).encode(), "json", {}))
    return out


def _dumps(message: dict) -> bytes:
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


def _finite(value: float) -> float:
    return float(value) if math.isfinite(value) else 0.0


# The pose messages go out 50 times a second from the writer thread, which shares the
# interpreter with the loop: formatted from a template (repr of a finite float is JSON),
# a few µs each instead of json.dumps's tens; test_mcap_log checks them against json.
_FRAME_TRANSFORM = ('{"timestamp":{"sec":%d,"nsec":%d},"parent_frame_id":"' + WORLD_FRAME
                    + '","child_frame_id":"' + ROBOT_FRAME + '","translation":{"x":%r,"y":%r,'
                    '"z":0.0},"rotation":{"x":0.0,"y":0.0,"z":%r,"w":%r}}')
_POSE_IN_FRAME = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"' + WORLD_FRAME
                  + '","pose":{"position":{"x":%r,"y":%r,"z":0.0},"orientation":{"x":0.0,'
                  '"y":0.0,"z":%r,"w":%r}}}')


def frame_transform(t_ns: int, x: float, y: float, heading: float) -> bytes:
    h = _finite(heading)
    return (_FRAME_TRANSFORM % (t_ns // 1_000_000_000, t_ns % 1_000_000_000, _finite(x),
                                _finite(y), math.sin(h / 2), math.cos(h / 2))).encode()


def pose_in_frame(t_ns: int, x: float, y: float, heading: float) -> bytes:
    h = _finite(heading)
    return (_POSE_IN_FRAME % (t_ns // 1_000_000_000, t_ns % 1_000_000_000, _finite(x),
                              _finite(y), math.sin(h / 2), math.cos(h / 2))).encode()


def log(t_ns: int, level: int, message: str, name: str = "casterbrake") -> bytes:
    return _dumps({"timestamp": _time(t_ns), "level": level, "message": message,
                   "name": name, "file": "", "line": 0})


def state(t_ns: int, robot_id: str, state_name: str, mode: str, fault: str | None,
          speed_m_s: float) -> bytes:
    return _dumps({"timestamp": _time(t_ns), "robot_id": robot_id, "state": state_name,
                   "mode": mode, "fault": fault, "speed_m_s": round(_finite(speed_m_s), 4)})
