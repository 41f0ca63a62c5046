"""The calibration file: versioned, checksummed TOML, as pure functions (text in, values
out, and back). Writing it to disk atomically is the caller's job
(:mod:`firmware_py.calibration_store`).

Layout (version 2)::

    [calibration]   version, robot_id, caster_count, created, updated (ISO 8601 UTC)
    [ft_bias]       date, values (fx fy fz N, tx ty tz N·m: subtracted from readings), std,
                    sensor_serial, sensor_firmware (the sensor it was measured on, as the
                    sensor reported them; absent for a sensor that does not say)
    [pivot_zero]    date, counts (pivot count at φ = 0, per caster), spread_deg
    [encoders]      date, passed, wheel_direction, wheel_counts_per_rev, pivot_direction
    [[brake]]       one per brake: date, residual_torque_nm, gain_nm_per_a, hysteresis_nm,
                    current_a / torque_nm (monotone table), rising_nm / falling_nm (measured)
    [brake_lag]     date, lag_s (each brake's torque lag behind a current step, s), fit_rms_m
    [integrity]     checksum = "sha256:<hex of every byte before the [integrity] line>"

Any section may be missing (not calibrated yet). Older versions are migrated by pure
functions in :data:`MIGRATIONS`, one version step each; version 1 was the draft layout
with the controller config's keys and one brake curve shared by both brakes.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from .brakes import BrakeCurve
from .calibration import BRAKE_LAG_RANGE_S
from .config import parse_toml, toml_value
from .errors import ParameterError

VERSION = 2
INTEGRITY_HEADER = "[integrity]\n"
# the whole tail after the checksummed body: nothing else may follow it (a table added after
# the checksum would be parsed but not covered)
_TAIL = re.compile(r'\[integrity\]\nchecksum = "sha256:[0-9a-f]{64}"\n?\Z')


@dataclass(frozen=True)
class BrakeCalibration:
    date: str
    residual_torque_nm: float
    gain_nm_per_a: float
    hysteresis_nm: float
    current_a: tuple[float, ...]
    torque_nm: tuple[float, ...]
    rising_nm: tuple[float, ...] = ()
    falling_nm: tuple[float, ...] = ()

    def curve(self) -> BrakeCurve:
        return BrakeCurve(self.current_a, self.torque_nm)


@dataclass(frozen=True)
class Calibration:
    robot_id: str
    caster_count: int
    created: str
    updated: str
    ft_bias: tuple[float, ...] | None = None
    ft_bias_std: tuple[float, ...] = ()
    ft_bias_date: str = ""
    ft_sensor_serial: str = ""          # the sensor the bias was measured on ("" unknown)
    ft_sensor_firmware: str = ""
    pivot_zero_counts: tuple[int, ...] | None = None
    pivot_zero_spread_deg: tuple[float, ...] = ()
    pivot_zero_date: str = ""
    encoders: dict[str, Any] | None = None
    brakes: tuple[BrakeCalibration, ...] | None = None
    brake_lag_s: tuple[float, ...] | None = None     # per brake, the first-order time constant
    brake_lag_date: str = ""
    brake_lag_fit_rms_m: tuple[float, ...] = ()
    migrated_from: int | None = field(default=None, compare=False)

    def missing(self) -> list[str]:
        """Sections the firmware needs that this file does not have yet."""
        return [name for name, value in (("ft_bias", self.ft_bias),
                                         ("pivot_zero", self.pivot_zero_counts),
                                         ("brake", self.brakes)) if value is None]


# --------------------------------------------------------------------------- checksum


def checksum(body: str) -> str:
    return "sha256:" + hashlib.sha256(body.encode("utf-8")).hexdigest()


def _split(text: str) -> tuple[str, str]:
    k = text.rfind("\n" + INTEGRITY_HEADER)
    if k < 0:
        raise ParameterError("calibration.integrity", None,
                             "missing: the file is truncated or not a calibration file")
    body, tail = text[:k + 1], text[k + 1:]
    if not _TAIL.match(tail):
        raise ParameterError("calibration.integrity", tail[:80],
                             "must be the file's last table, holding only the checksum: "
                             "anything after it is not covered (edited or damaged)")
    return body, tail


# --------------------------------------------------------------------------- migrations


def _v1_to_v2(doc: dict[str, Any]) -> dict[str, Any]:
    """Version 1 (draft): ``[calibration] robot, date``; ``[ft] bias``; ``[pivots]
    zero_counts``; one ``[brake_curve] current_a, torque_nm`` for every brake."""
    for key in ("calibration", "ft", "pivots", "brake_curve"):
        if key in doc and not isinstance(doc[key], dict):
            raise ParameterError(key, doc[key], "must be a table (version 1 file)")
    head = doc.get("calibration", {})
    date = head.get("date", "")
    zero = doc.get("pivots", {}).get("zero_counts")
    out: dict[str, Any] = {"calibration": {
        "version": 2, "robot_id": head.get("robot"), "created": date, "updated": date,
        "caster_count": len(zero) if isinstance(zero, list) else head.get("caster_count")}}
    if "ft" in doc:
        out["ft_bias"] = {"date": date, "values": doc["ft"].get("bias")}
    if zero is not None:
        out["pivot_zero"] = {"date": date, "counts": zero}
    curve = doc.get("brake_curve")
    if curve is not None:
        c, t = curve.get("current_a"), curve.get("torque_nm")
        ok = (isinstance(c, list) and isinstance(t, list) and len(c) >= 2 and len(t) == len(c)
              and all(isinstance(v, (int, float)) for v in c + t))
        gain = (t[-1] - t[0]) / (c[-1] - c[0]) if ok and c[-1] != c[0] else None
        entry = {"date": date, "residual_torque_nm": t[0] if ok else None,
                 "gain_nm_per_a": gain, "hysteresis_nm": 0.0, "current_a": c, "torque_nm": t}
        n = out["calibration"]["caster_count"]
        out["brake"] = [dict(entry) for _ in range(n if isinstance(n, int) and n > 0 else 1)]
    return out


MIGRATIONS: dict[int, Callable[[dict[str, Any]], dict[str, Any]]] = {1: _v1_to_v2}


def migrate(doc: dict[str, Any]) -> tuple[dict[str, Any], int]:
    """Bring a parsed document to :data:`VERSION`; returns it and the version it had."""
    head = doc.get("calibration")
    if not isinstance(head, dict):
        raise ParameterError("calibration", head, "missing table: not a calibration file")
    version = head.get("version")
    if isinstance(version, bool) or not isinstance(version, int) or version < 1:
        raise ParameterError("calibration.version", version, "must be an integer ≥ 1")
    if version > VERSION:
        raise ParameterError("calibration.version", version,
                             f"is newer than this firmware reads ({VERSION}): update casterbrake")
    original = version
    while version < VERSION:
        doc = MIGRATIONS[version](doc)
        version += 1
    return doc, original


# --------------------------------------------------------------------------- parse


def _checked_list(section: str, key: str, value: Any, length: int | None,
                  integer: bool) -> list[Any]:
    """``value`` itself if it is a list of finite numbers (integers with ``integer``), of
    ``length`` items unless None; else a ParameterError naming ``section.key``."""
    kind = "integers" if integer else "numbers"
    if (not isinstance(value, list) or (length is not None and len(value) != length)
            or any(isinstance(v, bool) or not isinstance(v, int if integer else (int, float))
                   for v in value)
            or not all(math.isfinite(v) for v in value)):
        want = f"a list of {length} {kind}" if length is not None else f"a list of {kind}"
        raise ParameterError(f"{section}.{key}", value, f"must be {want}")
    return value


def _numbers(section: str, key: str, value: Any, length: int | None = None) -> tuple[float, ...]:
    return tuple(float(v) for v in _checked_list(section, key, value, length, integer=False))


def _integers(section: str, key: str, value: Any, length: int) -> tuple[int, ...]:
    return tuple(int(v) for v in _checked_list(section, key, value, length, integer=True))


def _maybe_numbers(section: str, key: str, value: Any) -> tuple[float, ...]:
    """Measured values where a missing point is ``nan``."""
    if (not isinstance(value, list)
            or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
        raise ParameterError(f"{section}.{key}", value, "must be a list of numbers (nan: none)")
    return tuple(float(v) for v in value)


def _section(doc: dict[str, Any], key: str) -> dict[str, Any]:
    value = doc[key]
    if not isinstance(value, dict):
        raise ParameterError(key, value, "must be a table")
    return value


def _date(section: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ParameterError(f"{section}.date", value, "must be a date string")
    return value


def _number(section: str, key: str, value: Any, low: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f"{section}.{key}", value, "must be a finite number")
    if low is not None and value < low:
        raise ParameterError(f"{section}.{key}", value, f"must be ≥ {low}")
    return float(value)


def _string(section: str, key: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ParameterError(f"{section}.{key}", value, "must be a non-empty string")
    return value


def from_document(doc: dict[str, Any]) -> Calibration:
    """Validate a current-version document (every field named in errors)."""
    doc, original = migrate(doc)
    head = doc["calibration"]
    n = head.get("caster_count")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ParameterError("calibration.caster_count", n, "must be an integer ≥ 1")
    robot_id = _string("calibration", "robot_id", head.get("robot_id"))
    created = _string("calibration", "created", head.get("created"))
    updated = _string("calibration", "updated", head.get("updated"))
    # the sections, as the Calibration defaults until found in the file
    ft_bias: tuple[float, ...] | None = None
    ft_bias_std: tuple[float, ...] = ()
    ft_bias_date = ""
    ft_serial = ft_firmware = ""
    pivot_zero_counts: tuple[int, ...] | None = None
    pivot_zero_spread_deg: tuple[float, ...] = ()
    pivot_zero_date = ""
    encoders: dict[str, Any] | None = None
    brakes: tuple[BrakeCalibration, ...] | None = None
    brake_lag_s: tuple[float, ...] | None = None
    brake_lag_date = ""
    brake_lag_fit_rms_m: tuple[float, ...] = ()
    known = {"calibration", "ft_bias", "pivot_zero", "encoders", "brake", "brake_lag"}
    for key in doc:
        if key not in known:
            raise ParameterError(key, doc[key],
                                 f"unknown table (known: {', '.join(sorted(known))})")
    if "ft_bias" in doc:
        s = _section(doc, "ft_bias")
        ft_bias = _numbers("ft_bias", "values", s.get("values"), 6)
        ft_bias_std = _numbers("ft_bias", "std", s.get("std", []), None)
        if len(ft_bias_std) not in (0, 6):
            raise ParameterError("ft_bias.std", list(ft_bias_std), "must be 6 numbers (or none)")
        ft_bias_date = _date("ft_bias", s.get("date", ""))
        if "sensor_serial" in s or "sensor_firmware" in s:
            ft_serial = _string("ft_bias", "sensor_serial", s.get("sensor_serial"))
            ft_firmware = _string("ft_bias", "sensor_firmware", s.get("sensor_firmware"))
    if "pivot_zero" in doc:
        s = _section(doc, "pivot_zero")
        pivot_zero_counts = _integers("pivot_zero", "counts", s.get("counts"), n)
        pivot_zero_spread_deg = _numbers("pivot_zero", "spread_deg", s.get("spread_deg", []),
                                         None)
        pivot_zero_date = _date("pivot_zero", s.get("date", ""))
    if "encoders" in doc:
        s = _section(doc, "encoders")
        if not isinstance(s.get("passed"), bool):
            raise ParameterError("encoders.passed", s.get("passed"), "must be true or false")
        enc: dict[str, Any] = {"date": _date("encoders", s.get("date", "")),
                               "passed": s["passed"]}
        for key in ("wheel_direction", "pivot_direction"):
            enc[key] = _integers("encoders", key, s.get(key), n)
            if any(v not in (-1, 0, 1) for v in enc[key]):
                raise ParameterError(f"encoders.{key}", list(enc[key]),
                                     "must be 1, -1 (backwards) or 0 (unchecked) each")
        enc["wheel_counts_per_rev"] = _numbers("encoders", "wheel_counts_per_rev",
                                               s.get("wheel_counts_per_rev"), n)
        if any(v < 0 for v in enc["wheel_counts_per_rev"]):
            raise ParameterError("encoders.wheel_counts_per_rev",
                                 list(enc["wheel_counts_per_rev"]), "must be ≥ 0")
        encoders = enc
    if "brake" in doc:
        entries = doc["brake"]
        if (not isinstance(entries, list) or len(entries) != n
                or not all(isinstance(e, dict) for e in entries)):
            raise ParameterError("brake", entries, f"must be {n} [[brake]] tables, one per brake")
        found = []
        for k, s in enumerate(entries):
            name = f"brake[{k}]"
            b = BrakeCalibration(
                date=_date(name, s.get("date", "")),
                residual_torque_nm=_number(name, "residual_torque_nm",
                                           s.get("residual_torque_nm"), 0.0),
                gain_nm_per_a=_number(name, "gain_nm_per_a", s.get("gain_nm_per_a"), 0.0),
                hysteresis_nm=_number(name, "hysteresis_nm", s.get("hysteresis_nm"), 0.0),
                current_a=_numbers(name, "current_a", s.get("current_a")),
                torque_nm=_numbers(name, "torque_nm", s.get("torque_nm")),
                rising_nm=_maybe_numbers(name, "rising_nm", s.get("rising_nm", [])),
                falling_nm=_maybe_numbers(name, "falling_nm", s.get("falling_nm", [])))
            try:
                b.curve()
            except ParameterError as exc:
                raise ParameterError(f"{name}.{exc.field.split('.', 1)[-1]}", exc.value,
                                     exc.reason) from None
            found.append(b)
        brakes = tuple(found)
    if "brake_lag" in doc:
        s = _section(doc, "brake_lag")
        brake_lag_s = _numbers("brake_lag", "lag_s", s.get("lag_s"), n)
        low, high = BRAKE_LAG_RANGE_S
        if any(not low <= v <= high for v in brake_lag_s):
            raise ParameterError("brake_lag.lag_s", list(brake_lag_s),
                                 f"must be {low:g}–{high:g} s each (what a calibration may "
                                 "measure: control.calibration.BRAKE_LAG_RANGE_S)")
        brake_lag_fit_rms_m = _numbers("brake_lag", "fit_rms_m", s.get("fit_rms_m", []), None)
        brake_lag_date = _date("brake_lag", s.get("date", ""))
    return Calibration(robot_id=robot_id, caster_count=n, created=created, updated=updated,
                       ft_bias=ft_bias, ft_bias_std=ft_bias_std, ft_bias_date=ft_bias_date,
                       ft_sensor_serial=ft_serial, ft_sensor_firmware=ft_firmware,
                       pivot_zero_counts=pivot_zero_counts,
                       pivot_zero_spread_deg=pivot_zero_spread_deg,
                       pivot_zero_date=pivot_zero_date, encoders=encoders, brakes=brakes,
                       brake_lag_s=brake_lag_s, brake_lag_date=brake_lag_date,
                       brake_lag_fit_rms_m=brake_lag_fit_rms_m,
                       migrated_from=original if original != VERSION else None)


def parse_calibration(text: str) -> Calibration:
    """Check the checksum, parse, migrate and validate. Errors (:class:`ParameterError`)
    name the field: ``calibration.checksum`` for an edited or damaged file."""
    body, tail = _split(text)
    doc = parse_toml(text, "calibration", "the calibration file", source="calibration")
    stored = doc.get("integrity", {}).get("checksum")
    if stored != checksum(body):
        raise ParameterError("calibration.checksum", stored,
                             "does not match the contents: the file was edited or damaged "
                             "(recalibrate, or restore the previous file)")
    doc.pop("integrity", None)
    return from_document(doc)


# --------------------------------------------------------------------------- format


def _table(name: str, items: list[tuple[str, Any]], array: bool = False) -> str:
    head = f"[[{name}]]" if array else f"[{name}]"
    return head + "\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in items) + "\n"


def format_calibration(cal: Calibration) -> str:
    """The file's text, checksum included (round-trips through :func:`parse_calibration`)."""
    out = ["# casterbrake calibration, written by `casterbrake calibrate`. Do not edit: the\n"
           "# checksum below covers every byte above it; the firmware refuses a changed file.\n\n"]
    out.append(_table("calibration", [("version", VERSION), ("robot_id", cal.robot_id),
                                      ("caster_count", cal.caster_count),
                                      ("created", cal.created), ("updated", cal.updated)]))
    if cal.ft_bias is not None:
        sensor = ([("sensor_serial", cal.ft_sensor_serial),
                   ("sensor_firmware", cal.ft_sensor_firmware)] if cal.ft_sensor_serial else [])
        out.append(_table("ft_bias", [("date", cal.ft_bias_date), ("values", list(cal.ft_bias)),
                                      ("std", list(cal.ft_bias_std))] + sensor))
    if cal.pivot_zero_counts is not None:
        out.append(_table("pivot_zero", [("date", cal.pivot_zero_date),
                                         ("counts", list(cal.pivot_zero_counts)),
                                         ("spread_deg", list(cal.pivot_zero_spread_deg))]))
    if cal.encoders is not None:
        e = cal.encoders
        out.append(_table("encoders", [(k, e[k]) for k in (
            "date", "passed", "wheel_direction", "wheel_counts_per_rev", "pivot_direction")]))
    for b in cal.brakes or ():
        out.append(_table("brake", [
            ("date", b.date), ("residual_torque_nm", b.residual_torque_nm),
            ("gain_nm_per_a", b.gain_nm_per_a), ("hysteresis_nm", b.hysteresis_nm),
            ("current_a", list(b.current_a)), ("torque_nm", list(b.torque_nm)),
            ("rising_nm", list(b.rising_nm)), ("falling_nm", list(b.falling_nm))], array=True))
    if cal.brake_lag_s is not None:
        out.append(_table("brake_lag", [("date", cal.brake_lag_date),
                                        ("lag_s", list(cal.brake_lag_s)),
                                        ("fit_rms_m", list(cal.brake_lag_fit_rms_m))]))
    body = "".join(out)
    return body + INTEGRITY_HEADER + f'checksum = "{checksum(body)}"\n'
