"""JSON the commands print or write: always valid JSON. Python's ``json`` writes NaN and
Infinity, which are not JSON; here a non-finite number becomes ``null`` (a clearance with
no obstacle, an undefined ratio), and ``allow_nan=False`` proves none is left."""

from __future__ import annotations

import math
from typing import Any


def finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def dumps(value: Any, indent: int | None = 2) -> str:
    import json
    return json.dumps(finite(value), indent=indent, allow_nan=False, default=_default)


def _default(value: Any) -> Any:
    try:                                        # numpy scalars and arrays
        return finite(value.tolist())
    except AttributeError:
        raise TypeError(f"not JSON: {type(value).__name__}") from None
