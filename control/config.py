"""The one configuration error, and the one reader of configuration tables.

Every value casterbrake is configured with — robot parameters, scenario and firmware files,
backend options, calibration files, command-line values — is checked where it is read, and a
bad one raises :class:`ConfigError` naming the dotted field (``controller.path.kp_n_per_m``),
the value and what is wrong with it. A configuration error is not a device error: nothing in
the HAL's error tree (``hal.errors.HalError``) is one, so the loop's device-fault handling can
never swallow a bad setting, and the command line reports it as bad input (exit status 2).

:class:`Table` reads one TOML table: each accessor checks type and range and raises
:class:`ConfigError` with the dotted name; :meth:`Table.done` rejects keys nobody asked for,
so a misspelt key is an error rather than a silently ignored setting.

Configuration dataclasses declare each field's range and unit beside the field::

    kp_n_per_m: float = field(default=300.0, metadata=spec(low=0.0, unit="N/m"))

and :func:`from_table` reads all of them from a table, by the field's type.

This module is part of the pure ``control`` layer: it imports nothing of ours, so every
layer above can use it.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration value is invalid.

    ``field`` is the dotted name of the entry (``robot.wheel_radius_m``, ``sim.faults.ft_nan[0]``,
    ``--duration``), ``value`` the value that was given (None: none was), ``reason`` what is
    wrong with it, ``source`` where it came from (a file, a device role, a command), if known.
    The message names the field and the value: ``robot.wheel_radius_m = -1.0: must be > 0``.
    """

    def __init__(self, field: str, value: object, reason: str, source: str | None = None
                 ) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        self.source = source
        shown = f"{field}: {reason}" if value is None else f"{field} = {value!r}: {reason}"
        super().__init__(f"{source}: {shown}" if source else shown)

    def __reduce__(self) -> tuple[Any, ...]:
        # the constructor's arguments are not the message: rebuild from the fields
        return (ConfigError, (self.field, self.value, self.reason, self.source))

    def located(self, source: str | None) -> ConfigError:
        """The same error naming ``source``, unless it already names one."""
        if self.source or not source:
            return self
        return ConfigError(self.field, self.value, self.reason, source)


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: The ``default`` of an accessor that makes the key mandatory ("missing" if absent).
REQUIRED: Any = _Required()


def _is_number(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _is_integer(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


class Table:
    """A view of one TOML table under a dotted ``prefix`` (e.g. ``"sim.faults"``).

    Every accessor marks its key as read and returns the checked value, or ``default`` when
    the key is absent (a default is checked like a given value; :data:`REQUIRED`, the
    default of most accessors, makes the key mandatory). Errors are :class:`ConfigError`
    with the dotted name and ``source``.
    """

    def __init__(self, data: Any, prefix: str = "", source: str | None = "config") -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(prefix, data, "must be a table", source)
        self.data = data
        self.prefix = prefix
        self.source = source
        self._used: set[str] = set()

    # ------------------------------------------------------------------ basics
    def name(self, key: str) -> str:
        """The dotted field name of ``key`` (``prefix.key``)."""
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, value: object, reason: str) -> ConfigError:
        """The error for ``key`` (a sub-path like ``"obstacles[2]"`` is fine) to raise."""
        return ConfigError(self.name(key), value, reason, self.source)

    def has(self, key: str) -> bool:
        return key in self.data

    def mark_used(self, *keys: str) -> None:
        """Accept ``keys`` in :meth:`done` without reading them (someone else reads them)."""
        self._used.update(keys)

    def value(self, key: str, default: Any = REQUIRED) -> Any:
        """The raw value of ``key`` (unchecked), or ``default``; marks it read. For callers
        that check a shape of their own: they raise :meth:`error` for a bad one."""
        self._used.add(key)
        if key in self.data:
            return self.data[key]
        if default is REQUIRED:
            raise self.error(key, None, "missing")
        return default

    def done(self) -> None:
        """Raise for the first key that no accessor read (a typo or an unsupported option)."""
        for key in self.data:
            if key not in self._used:
                raise self.error(key, self.data[key], "unknown key")

    # ----------------------------------------------------------------- scalars
    def number(self, key: str, default: Any = REQUIRED, *, low: float | None = None,
               high: float | None = None, positive: bool = False) -> float:
        """A finite number (an integer is taken as a float), ``low ≤ value ≤ high``, and
        ``> 0`` if ``positive``."""
        value = self.value(key, default)
        if not _is_number(value):
            raise self.error(key, value, "must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, value, "must be finite")
        if positive and not value > 0.0:
            raise self.error(key, value, "must be > 0")
        if low is not None and value < low:
            raise self.error(key, value, f"must be ≥ {low}")
        if high is not None and value > high:
            raise self.error(key, value, f"must be ≤ {high}")
        return value

    def integer(self, key: str, default: Any = REQUIRED, *, low: int | None = None,
                high: int | None = None) -> int:
        """An integer (not a bool, not a float), ``low ≤ value ≤ high``."""
        value = self.value(key, default)
        if not _is_integer(value):
            raise self.error(key, value, "must be an integer")
        if low is not None and value < low:
            raise self.error(key, value, f"must be ≥ {low}")
        if high is not None and value > high:
            raise self.error(key, value, f"must be ≤ {high}")
        return int(value)

    def boolean(self, key: str, default: Any = REQUIRED) -> bool:
        value = self.value(key, default)
        if not isinstance(value, bool):
            raise self.error(key, value, "must be true or false")
        return value

    def string(self, key: str, default: Any = REQUIRED, choices: Iterable[str] | None = None
               ) -> str:
        """A string, one of ``choices`` if given."""
        value = self.value(key, default)
        if not isinstance(value, str):
            raise self.error(key, value, "must be a string")
        if choices is not None and value not in choices:
            raise self.error(key, value, f"must be one of {', '.join(sorted(choices))}")
        return value

    # ------------------------------------------------------------------- lists
    def vector(self, key: str, length: int, default: Any = REQUIRED) -> tuple[float, ...]:
        """Exactly ``length`` finite numbers, as floats."""
        value = self.value(key, default)
        if (not isinstance(value, (list, tuple)) or len(value) != length
                or not all(_is_number(v) for v in value)):
            raise self.error(key, value, f"must be a list of {length} numbers")
        out = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in out):
            raise self.error(key, value, "must be finite")
        return out

    def int_list(self, key: str, length: int | None = None, default: Any = REQUIRED, *,
                 low: int | None = None, high: int | None = None,
                 choices: Iterable[int] | None = None) -> tuple[int, ...]:
        """A list of integers: exactly ``length`` of them (any number if None), each
        ``low ≤ v ≤ high`` and one of ``choices`` if given."""
        value = self.value(key, default)
        allowed = None if choices is None else tuple(choices)
        ok = (isinstance(value, (list, tuple)) and (length is None or len(value) == length)
              and all(_is_integer(v) and (low is None or v >= low) and (high is None or v <= high)
                      and (allowed is None or v in allowed) for v in value))
        if not ok:
            what = f"a list of {length} integers" if length is not None else "a list of integers"
            if allowed is not None:
                what += f", each one of {', '.join(str(c) for c in allowed)}"
            if low is not None:
                what += f", each ≥ {low}"
            if high is not None:
                what += f", each ≤ {high}"
            raise self.error(key, value, f"must be {what}")
        return tuple(value)

    def string_list(self, key: str, length: int | None = None, default: Any = REQUIRED
                    ) -> tuple[str, ...]:
        """A list of strings: exactly ``length`` of them (any number if None)."""
        value = self.value(key, default)
        if (not isinstance(value, (list, tuple)) or (length is not None and len(value) != length)
                or not all(isinstance(v, str) for v in value)):
            count = f"{length} " if length is not None else ""
            raise self.error(key, value, f"must be a list of {count}strings")
        return tuple(value)

    def per_item(self, key: str, count: int, default: float, **limits: Any
                 ) -> tuple[float, ...]:
        """A number for every item (``key = 0.5``) or one each (``key = [0.4, 0.6]``);
        ``limits`` as for :meth:`number`, checked on each."""
        value = self.value(key, default)
        if isinstance(value, (list, tuple)):
            if len(value) != count:
                raise self.error(key, value, f"must be a number or a list of {count} numbers")
            return tuple(Table({f"{key}[{k}]": v}, self.prefix, self.source)
                         .number(f"{key}[{k}]", **limits) for k, v in enumerate(value))
        return (Table({key: value}, self.prefix, self.source).number(key, **limits),) * count

    def windows(self, key: str) -> tuple[tuple[float, float], ...]:
        """A list of ``[start_s, end_s]`` time windows, start < end (default: none)."""
        value = self.value(key, [])
        if not isinstance(value, (list, tuple)):
            raise self.error(key, value, "must be a list of [start_s, end_s] pairs")
        out = []
        for k, w in enumerate(value):
            if (not isinstance(w, (list, tuple)) or len(w) != 2 or not all(_is_number(v) for v in w)
                    or not all(math.isfinite(v) for v in w) or not w[0] < w[1]):
                raise self.error(f"{key}[{k}]", w, "must be [start_s, end_s] with start < end")
            out.append((float(w[0]), float(w[1])))
        return tuple(out)

    # ------------------------------------------------------- the robot's world
    def obstacles(self, key: str = "obstacles") -> tuple[tuple[float, float, float], ...]:
        """Circular obstacles ``[[x_m, y_m, radius_m], …]`` in the world frame, radius > 0
        (default: none). The one reader of obstacle lists (controller and simulator)."""
        value = self.value(key, [])
        if not isinstance(value, (list, tuple)):
            raise self.error(key, value, "must be a list of [x_m, y_m, radius_m]")
        out = []
        for k, o in enumerate(value):
            if (not isinstance(o, (list, tuple)) or len(o) != 3 or not all(_is_number(v) for v in o)
                    or not all(math.isfinite(v) for v in o) or not o[2] > 0):
                raise self.error(f"{key}[{k}]", o, "must be [x_m, y_m, radius_m] with radius > 0")
            out.append((float(o[0]), float(o[1]), float(o[2])))
        return tuple(out)

    def rectangle(self, key: str, default: Any = REQUIRED
                  ) -> tuple[float, float, float, float]:
        """An axis-aligned rectangle ``[x_min, x_max, y_min, y_max]`` (m) with min < max —
        the robot's footprint about its frame origin."""
        box = self.vector(key, 4, default)
        if not (box[0] < box[1] and box[2] < box[3]):
            raise self.error(key, list(box), "must be [x_min, x_max, y_min, y_max]")
        return box  # type: ignore[return-value]

    # ------------------------------------------------------------- sub-tables
    def table(self, key: str, default: Any = REQUIRED) -> Table:
        """The sub-table ``key`` (``default``, e.g. ``{}``, if absent)."""
        return Table(self.value(key, default), self.name(key), self.source)

    def tables(self, key: str) -> list[Table]:
        """An array of tables (``[[key]]`` in TOML); default empty."""
        value = self.value(key, [])
        if not isinstance(value, (list, tuple)):
            raise self.error(key, value, "must be an array of tables")
        return [Table(v, f"{self.name(key)}[{k}]", self.source) for k, v in enumerate(value)]


# ---------------------------------------------------------------- declared fields

_SPEC_KEY = "casterbrake.config"


@dataclass(frozen=True)
class FieldSpec:
    """How :func:`from_table` reads one dataclass field (see :func:`spec`)."""

    low: float | None = None
    high: float | None = None
    positive: bool = False
    unit: str | None = None
    choices: tuple[Any, ...] | None = None
    length: int | None = None
    key: str | None = None
    convert: Callable[[Any], Any] | None = None
    elsewhere: str | None = None


_PLAIN = FieldSpec()


def spec(*, low: float | None = None, high: float | None = None, positive: bool = False,
         unit: str | None = None, choices: Iterable[Any] | None = None, length: int | None = None,
         key: str | None = None, convert: Callable[[Any], Any] | None = None,
         elsewhere: str | None = None) -> dict[str, FieldSpec]:
    """Field metadata for :func:`from_table`: ``field(default=…, metadata=spec(…))``.

    ``low``/``high``/``positive`` bound a number (each item of an integer list), ``choices``
    a string or the items of an integer list, ``length`` a list; ``unit`` documents the
    table value (:func:`describe`). ``key`` is the table key when it is not the field's name,
    and ``convert`` turns the table value into the field's (``key="ft_mount_yaw_deg",
    convert=math.radians``; an absent key gives the field's default, unconverted).
    ``elsewhere`` says the value is not in this table (``"scenario.law"``): the caller of
    :func:`from_table` must pass it.
    """
    return {_SPEC_KEY: FieldSpec(low=low, high=high, positive=positive, unit=unit,
                                 choices=None if choices is None else tuple(choices),
                                 length=length, key=key, convert=convert, elsewhere=elsewhere)}


def field_spec(f: dataclasses.Field[Any]) -> FieldSpec:
    """The :class:`FieldSpec` a dataclass field declares (a plain one if none)."""
    spec_: FieldSpec = f.metadata.get(_SPEC_KEY, _PLAIN)
    return spec_


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return REQUIRED


def from_table(cls: type, table: Table, *, defaults: Mapping[str, Any] | None = None,
               done: bool = True, **values: Any) -> Any:
    """An instance of the dataclass ``cls`` read from ``table``, field by field.

    Each field is read from the key of its name (or its spec's ``key``) by its type —
    ``float``, ``int``, ``bool``, ``str``, ``X | None`` (None when absent), ``tuple[float, …]``
    (a vector), ``tuple[int, …]`` (an integer list), a nested dataclass (a sub-table) — with
    the range its :func:`spec` declares. Absent keys give the field's default, or the one in
    ``defaults`` (by field name). ``values`` (by field name) are taken as they are, not read:
    those computed from other tables. With ``done``, a key of the table that no field read
    is an error. Cross-field checks are the caller's, after this returns.
    """
    hints = typing.get_type_hints(cls)
    defaults = dict(defaults or {})
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        s = field_spec(f)
        if f.name in values:
            kwargs[f.name] = values.pop(f.name)
            continue
        if s.elsewhere is not None:
            raise TypeError(f"{cls.__name__}.{f.name} is read from {s.elsewhere}: pass it")
        default = defaults.pop(f.name) if f.name in defaults else _default(f)
        kwargs[f.name] = _read(table, s.key or f.name, hints[f.name], s, default)
    if values or defaults:
        raise TypeError(f"{cls.__name__} has no fields {sorted({*values, *defaults})}")
    if done:
        table.done()
    return cls(**kwargs)


def _read(table: Table, key: str, tp: Any, s: FieldSpec, default: Any) -> Any:
    if s.convert is not None:
        if not table.has(key):
            table.mark_used(key)
            return default
        return s.convert(_read(table, key, tp, dataclasses.replace(s, convert=None), REQUIRED))
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        if len(inner) != 1:
            raise TypeError(f"{key}: only X | None is supported, not {tp}")
        if not table.has(key):
            table.mark_used(key)
            return default
        return _read(table, key, inner[0], s, REQUIRED)
    if tp is bool:
        return table.boolean(key, default)
    if tp is int:
        return table.integer(key, default, low=s.low, high=s.high)  # type: ignore[arg-type]
    if tp is float:
        return table.number(key, default, low=s.low, high=s.high, positive=s.positive)
    if tp is str:
        return table.string(key, default, choices=s.choices)
    if origin is tuple and args:
        variadic = len(args) == 2 and args[1] is Ellipsis
        length = s.length if s.length is not None else (None if variadic else len(args))
        if args[0] is float:
            if length is None:
                raise TypeError(f"{key}: a float vector needs spec(length=…)")
            return table.vector(key, length, default)
        if args[0] is int:
            return table.int_list(key, length, default, low=s.low, high=s.high,  # type: ignore[arg-type]
                                  choices=s.choices)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_table(tp, table.table(key, {}))
    raise TypeError(f"{key}: from_table cannot read a field of type {tp}")


def describe(cls: type, prefix: str = "") -> list[str]:
    """One line per table key ``cls`` reads: ``prefix.key = default unit (range)``, nested
    dataclasses expanded — the declared fields as documentation."""
    hints = typing.get_type_hints(cls)
    lines = []
    for f in dataclasses.fields(cls):
        s = field_spec(f)
        if s.elsewhere is not None or not f.init:
            continue
        name = f"{prefix}.{s.key or f.name}" if prefix else (s.key or f.name)
        if dataclasses.is_dataclass(hints[f.name]):
            lines.extend(describe(hints[f.name], name))
            continue
        bounds = []
        if s.positive:
            bounds.append("> 0")
        if s.low is not None:
            bounds.append(f"≥ {s.low}")
        if s.high is not None:
            bounds.append(f"≤ {s.high}")
        if s.choices is not None:
            bounds.append("one of " + ", ".join(map(str, s.choices)))
        default = _default(f)
        shown = "required" if default is REQUIRED else repr(default)
        if s.convert is not None:
            shown += " (field units)"
        lines.append(f"{name} = {shown}" + (f" {s.unit}" if s.unit else "")
                     + (f" ({', '.join(bounds)})" if bounds else ""))
    return lines


# ----------------------------------------------------------------------- reading files

MAX_FILE_BYTES = 1 << 20     # a config, robot or calibration file is a few kB


def read_text_file(path: str | Path, field: str, source: str = "config",
                   max_bytes: int = MAX_FILE_BYTES) -> str:
    """The UTF-8 text of a regular file of at most ``max_bytes``, or a :class:`ConfigError`
    naming ``field`` and the path: a directory, a FIFO (opened without blocking), a device
    such as ``/dev/zero``, a symlink loop, an unreadable, oversized or non-UTF-8 file is
    refused at once, never read without end."""
    import os
    import stat
    name = str(path)
    try:
        fd = os.open(name, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as exc:
        raise ConfigError(field, name, f"cannot open it ({exc.strerror or exc})",
                          source=source) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(field, name, "is not a regular file", source=source)
        if info.st_size > max_bytes:
            raise ConfigError(field, name, f"is {info.st_size} bytes: more than the "
                                           f"{max_bytes} a file of this kind may have",
                              source=source)
        chunks = []
        total = 0
        while True:
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            total += len(chunk)
            if total > max_bytes:
                raise ConfigError(field, name, f"grew beyond {max_bytes} bytes while read",
                                  source=source)
            chunks.append(chunk)
    except OSError as exc:
        raise ConfigError(field, name, f"cannot read it ({exc.strerror or exc})",
                          source=source) from None
    finally:
        os.close(fd)
    try:
        return b"".join(chunks).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(field, name, f"is not UTF-8 text (byte {exc.start})",
                          source=source) from None


MAX_TOML_DEPTH = 32


def parse_toml(text: str, field: str, name: str, source: str = "config") -> dict[str, Any]:
    """``tomllib.loads`` with every failure a :class:`ConfigError`: bad syntax, and arrays or
    tables nested deeper than :data:`MAX_TOML_DEPTH` (which would exhaust the parser's
    recursion) — checked on the text before it is parsed."""
    import tomllib
    depth = deepest = 0
    in_string: str | None = None
    for ch in text:
        if in_string is not None:
            if ch == in_string:
                in_string = None
            continue
        if ch in "\"'":
            in_string = ch
        elif ch in "[{":
            depth += 1
            if depth > deepest:
                deepest = depth
                if deepest > MAX_TOML_DEPTH:
                    raise ConfigError(field, name, f"nests arrays or tables deeper than "
                                                   f"{MAX_TOML_DEPTH}", source=source)
        elif ch in "]}":
            depth = max(0, depth - 1)
        elif ch == "\n":
            in_string = None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(field, name, f"not valid TOML: {exc}", source=source) from None
    except RecursionError:
        raise ConfigError(field, name, "nested too deeply", source=source) from None
    # dotted keys nest tables too (a.b.c…): the whole document's depth, without recursion
    stack: list[tuple[object, int]] = [(doc, 1)]
    while stack:
        node, level = stack.pop()
        if level > MAX_TOML_DEPTH:
            raise ConfigError(field, name, f"nests tables or arrays deeper than "
                                           f"{MAX_TOML_DEPTH}", source=source)
        children = node.values() if isinstance(node, dict) else (
            node if isinstance(node, list) else ())
        stack.extend((child, level + 1) for child in children
                     if isinstance(child, (dict, list)))
    return doc


_NOT_FOR_OUTPUT = ("/proc", "/sys", "/dev")


def _special(path: Path) -> bool:
    text = str(path.resolve() if path.exists() or path.is_symlink() else path.absolute())
    return any(text == p or text.startswith(p + "/") for p in _NOT_FOR_OUTPUT)


def check_output_file(path: str | Path, field: str, source: str = "output") -> Path:
    """A file a command will write: an existing regular file it may write, or a new one in
    a folder it may write; never a directory, FIFO, device or a file under /proc, /sys or
    /dev. Checked before the work, so nothing is done for an output that cannot be had."""
    import os
    import stat
    p = Path(path)
    if _special(p):
        raise ConfigError(field, str(p), "is under /proc, /sys or /dev: not a place for output",
                          source=source)
    if os.path.lexists(p):
        try:
            info = os.stat(p)
        except OSError as exc:
            raise ConfigError(field, str(p), f"cannot use it ({exc.strerror})",
                              source=source) from None
        if not stat.S_ISREG(info.st_mode):
            raise ConfigError(field, str(p), "exists and is not a regular file",
                              source=source)
        if not os.access(p, os.W_OK):
            raise ConfigError(field, str(p), "is not writable", source=source)
        return p
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise ConfigError(field, str(p), f"its folder {parent} does not exist", source=source)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(field, str(p), f"its folder {parent} is not writable", source=source)
    return p


def check_output_folder(path: str | Path, field: str, source: str = "output") -> Path:
    """A folder a command will write into (made if missing): an existing writable folder,
    or one whose nearest existing ancestor is a writable folder; not under /proc, /sys,
    /dev."""
    import os
    p = Path(path)
    if _special(p):
        raise ConfigError(field, str(p), "is under /proc, /sys or /dev: not a place for output",
                          source=source)
    probe = p
    while not os.path.lexists(probe):
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise ConfigError(field, str(p), f"{probe} is not a folder", source=source)
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(field, str(p), f"{probe} is not writable", source=source)
    return p


def toml_value(v: Any) -> str:
    """A TOML value: booleans, integers, floats (NaN as ``nan``), basic strings and lists of
    them. The one writer of TOML values (the calibration file, generated scenarios)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return repr(v)
    if isinstance(v, str):
        # a TOML basic string: backslash, quote and every control character escaped
        out = []
        for ch in v:
            if ch in ('"', "\\"):
                out.append("\\" + ch)
            elif ord(ch) < 0x20 or ord(ch) == 0x7F:
                out.append(f"\\u{ord(ch):04x}")
            else:
                out.append(ch)
        return '"' + "".join(out) + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r}")
