"""Errors raised by the pure control core.

The control core never raises inside the per-cycle functions (they return flags instead);
these errors are for construction-time validation of parameters and tables.
"""

from __future__ import annotations


class ParameterError(ValueError):
    """A robot parameter, table or option is invalid.

    ``field`` is the dotted name of the offending entry (e.g. ``robot.wheel_radius_m``),
    ``value`` the value that was given, ``reason`` what is wrong with it.
    """

    def __init__(self, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} = {value!r}: {reason}")
