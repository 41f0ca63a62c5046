"""Errors raised by the pure control core.

The control core never raises inside the per-cycle functions (they return flags instead);
its errors are for construction-time validation of parameters and tables, and they are the
one configuration error of the whole project, :class:`control.config.ConfigError`.
``ParameterError`` is its name here, kept for the code and the users that know it.
"""

from __future__ import annotations

from .config import ConfigError

#: A robot parameter, table or option is invalid: the same class as
#: :class:`~control.config.ConfigError` (``field``, ``value``, ``reason``, ``source``).
ParameterError = ConfigError

__all__ = ["ConfigError", "ParameterError"]
