"""Backend registry: a config string picks the backend that provides the device roles.

As in python-can's interface table, backends are named here and imported only when chosen,
so a machine without CAN support can still run the simulator. Every backend module exposes
``create(params, options) -> RobotIO``; ``sim`` is chosen exactly like the hardware backends
added later.
"""

from __future__ import annotations

import importlib
from typing import Any, Mapping

from control import RobotParameters

from .errors import ConfigurationError
from .interfaces import RobotIO

# name → "module:function"
BACKENDS: dict[str, str] = {
    "sim": "hal.sim.backend:create",
    "can-sim": "hal.sim.backend:create_can_sim",
    "can": "hal.hardware:create",
    "sysfs": "hal.sysfs_devices:create",
}


def available_backends() -> list[str]:
    return sorted(BACKENDS)


def create_io(backend: str, params: RobotParameters, options: Mapping[str, Any] | None = None
              ) -> RobotIO:
    """Build the device roles of ``backend`` for a robot; ``options`` is the backend's table.

    An unknown name raises :class:`ConfigurationError` listing the known ones.
    """
    try:
        target = BACKENDS[backend]
    except (KeyError, TypeError):
        raise ConfigurationError("hal", "backend", backend,
                                 f"unknown backend; known: {', '.join(available_backends())}"
                                 ) from None
    module_name, _, function = target.partition(":")
    factory = getattr(importlib.import_module(module_name), function)
    io = factory(params, dict(options or {}))
    if not isinstance(io, RobotIO):
        raise TypeError(f"backend {backend!r} returned {type(io).__name__}, not RobotIO")
    return io
