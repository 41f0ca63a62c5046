"""Backend registry: a config string picks the backend that provides the device roles.

Each backend is a :class:`BackendSpec` record: its name, its factory and the validator of
its options (both ``"module:function"``, imported only when used, as in python-can's
interface table, so a machine without CAN support can still run the simulator), the
configuration table its options come from, and what it means for the rest of the system —
whether it drives real brakes, needs the robot's calibration, and which lock file keeps a
second program off the robot. Code above the HAL asks the spec (:func:`backend_spec`)
instead of comparing backend names.

Every factory is ``create(params, options) -> RobotIO``; every validator is
``parse(params, options)``, which checks the whole options table (raising
:class:`~control.config.ConfigError` naming the field) without opening any device.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from control import RobotParameters
from control.config import ConfigError

from .interfaces import RobotIO

#: The lock file of a robot's real devices (the systemd unit's ``RuntimeDirectory``): see
#: ``firmware_py/instance_lock.py``.
HARDWARE_LOCK_FILE = "/run/casterbrake/robot.lock"

#: The backend of a scenario that names none.
DEFAULT_BACKEND = "sim"


def _load(target: str) -> Callable[..., Any]:
    module_name, _, function = target.partition(":")
    factory: Callable[..., Any] = getattr(importlib.import_module(module_name), function)
    return factory


@dataclass(frozen=True)
class BackendSpec:
    """What the system needs to know about one backend.

    ``options_table`` is the configuration table (``sim`` or ``hardware``) whose contents
    are the backend's ``options``; ``drives_hardware`` is true when the brakes are real (the
    world is not simulated); ``needs_calibration`` makes ``[calibration] file`` required by
    default; ``default_lock_file`` is the lock taken before opening the devices (None:
    every process has its own robot).
    """

    name: str
    factory: str
    options_table: str
    validator: str
    drives_hardware: bool
    needs_calibration: bool
    default_lock_file: str | None
    description: str = ""

    def validate(self, params: RobotParameters, options: Mapping[str, Any]) -> Any:
        """Check ``options`` for a robot with ``params`` without opening a device; returns
        the backend's parsed options. A bad value raises ``ConfigError`` naming it."""
        return _load(self.validator)(params, dict(options))

    def create(self, params: RobotParameters, options: Mapping[str, Any] | None = None
               ) -> RobotIO:
        """The backend's device roles (not configured yet)."""
        io = _load(self.factory)(params, dict(options or {}))
        if not isinstance(io, RobotIO):
            raise TypeError(f"backend {self.name!r} returned {type(io).__name__}, not RobotIO")
        return io


BACKENDS: dict[str, BackendSpec] = {spec.name: spec for spec in (
    BackendSpec("sim", "hal.sim.backend:create", "sim", "hal.sim.backend:parse_options",
                drives_hardware=False, needs_calibration=False, default_lock_file=None,
                description="the simulated robot, in-process"),
    BackendSpec("can-sim", "hal.sim.backend:create_can_sim", "sim",
                "hal.sim.backend:parse_can_sim_options",
                drives_hardware=False, needs_calibration=False, default_lock_file=None,
                description="the simulated robot behind a simulated CAN I/O node and a "
                            "simulated serial F/T sensor, through the real drivers"),
    BackendSpec("can", "hal.hardware:create", "hardware", "hal.hardware:parse_options",
                drives_hardware=True, needs_calibration=True,
                default_lock_file=HARDWARE_LOCK_FILE,
                description="the robot: CAN I/O node and serial F/T sensor"),
    BackendSpec("sysfs", "hal.sysfs_devices:create", "hardware",
                "hal.sysfs_devices:parse_options",
                drives_hardware=True, needs_calibration=True,
                default_lock_file=HARDWARE_LOCK_FILE,
                description="the robot: Linux counters and PWM, serial F/T sensor"),
)}


def available_backends() -> list[str]:
    """The backend names, sorted."""
    return sorted(BACKENDS)


def options_tables() -> tuple[str, ...]:
    """The configuration tables that hold some backend's options (``hardware``, ``sim``)."""
    return tuple(sorted({spec.options_table for spec in BACKENDS.values()}))


def backend_spec(backend: str, field: str = "backend") -> BackendSpec:
    """The spec of ``backend``. An unknown name raises :class:`ConfigError` for ``field``
    listing the known ones."""
    try:
        return BACKENDS[backend]
    except (KeyError, TypeError):
        raise ConfigError(field, backend,
                          f"unknown backend; known: {', '.join(available_backends())}",
                          source="hal") from None


def create_io(backend: str, params: RobotParameters, options: Mapping[str, Any] | None = None
              ) -> RobotIO:
    """Build the device roles of ``backend`` for a robot; ``options`` is the backend's table.

    An unknown name raises :class:`ConfigError` listing the known ones.
    """
    return backend_spec(backend).create(params, options)
