"""Reading validated values out of TOML tables, with errors that name the field.

Used for every configuration table (backend options, scenarios, firmware config): each
accessor checks type and range and raises :class:`~hal.errors.ConfigurationError` with the
dotted field name and the value; :meth:`Table.done` rejects keys nobody asked for, so a
misspelt key is an error rather than a silently ignored setting.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

from .errors import ConfigurationError

_REQUIRED = object()


class Table:
    """A view of one TOML table under a dotted ``prefix`` (e.g. ``"sim.faults"``)."""

    def __init__(self, data: Any, prefix: str, device: str = "config") -> None:
        if not isinstance(data, Mapping):
            raise ConfigurationError(device, prefix, data, "must be a table")
        self.data = data
        self.prefix = prefix
        self.device = device
        self._used: set[str] = set()

    def name(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, value: object, reason: str) -> ConfigurationError:
        return ConfigurationError(self.device, self.name(key), value, reason)

    def has(self, key: str) -> bool:
        return key in self.data

    def _get(self, key: str, default: Any) -> Any:
        self._used.add(key)
        if key in self.data:
            return self.data[key]
        if default is _REQUIRED:
            raise self.error(key, None, "missing")
        return default

    def number(self, key: str, default: Any = _REQUIRED, *, low: float | None = None,
               high: float | None = None, positive: bool = False) -> float:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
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

    def integer(self, key: str, default: Any = _REQUIRED, *, low: int | None = None,
                high: int | None = None) -> int:
        value = self._get(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, value, "must be an integer")
        if low is not None and value < low:
            raise self.error(key, value, f"must be ≥ {low}")
        if high is not None and value > high:
            raise self.error(key, value, f"must be ≤ {high}")
        return value

    def boolean(self, key: str, default: Any = _REQUIRED) -> bool:
        value = self._get(key, default)
        if not isinstance(value, bool):
            raise self.error(key, value, "must be true or false")
        return value

    def string(self, key: str, default: Any = _REQUIRED, choices: Iterable[str] | None = None
               ) -> str:
        value = self._get(key, default)
        if not isinstance(value, str):
            raise self.error(key, value, "must be a string")
        if choices is not None and value not in choices:
            raise self.error(key, value, f"must be one of {', '.join(sorted(choices))}")
        return value

    def vector(self, key: str, length: int, default: Any = _REQUIRED) -> tuple[float, ...]:
        value = self._get(key, default)
        if (not isinstance(value, (list, tuple)) or len(value) != length
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
            raise self.error(key, value, f"must be a list of {length} numbers")
        out = tuple(float(v) for v in value)
        if not all(math.isfinite(v) for v in out):
            raise self.error(key, value, "must be finite")
        return out

    def per_item(self, key: str, count: int, default: float, **limits) -> tuple[float, ...]:
        """A number for every item (``key = 0.5``) or one each (``key = [0.4, 0.6]``);
        ``limits`` as for :meth:`number`, checked on each."""
        value = self._get(key, default)
        if isinstance(value, (list, tuple)):
            if len(value) != count:
                raise self.error(key, value, f"must be a number or a list of {count} numbers")
            return tuple(Table({f"{key}[{k}]": v}, self.prefix, self.device)
                         .number(f"{key}[{k}]", **limits) for k, v in enumerate(value))
        return (Table({key: value}, self.prefix, self.device).number(key, **limits),) * count

    def windows(self, key: str) -> tuple[tuple[float, float], ...]:
        """A list of ``[start_s, end_s]`` time windows (default: none)."""
        value = self._get(key, [])
        if not isinstance(value, (list, tuple)):
            raise self.error(key, value, "must be a list of [start_s, end_s] pairs")
        out = []
        for k, w in enumerate(value):
            if (not isinstance(w, (list, tuple)) or len(w) != 2
                    or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in w)
                    or not all(math.isfinite(v) for v in w) or not w[0] < w[1]):
                raise self.error(f"{key}[{k}]", w, "must be [start_s, end_s] with start < end")
            out.append((float(w[0]), float(w[1])))
        return tuple(out)

    def table(self, key: str, default: Any = _REQUIRED) -> "Table":
        value = self._get(key, default)
        return Table(value, self.name(key), self.device)

    def tables(self, key: str) -> list["Table"]:
        """An array of tables (``[[key]]`` in TOML); default empty."""
        value = self._get(key, [])
        if not isinstance(value, (list, tuple)):
            raise self.error(key, value, "must be an array of tables")
        return [Table(v, f"{self.name(key)}[{k}]", self.device) for k, v in enumerate(value)]

    def done(self) -> None:
        """Raise for the first key that no accessor read (a typo or an unsupported option)."""
        for key in self.data:
            if key not in self._used:
                raise self.error(key, self.data[key], "unknown key")
