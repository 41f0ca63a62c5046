"""The HAL's typed error tree.

Every device failure the firmware must react to is one of these, so the loop can map it
to a fault reason without parsing messages::

    HalError
    ├── LifecycleError         a call in the wrong lifecycle state (a programming error)
    ├── DeviceTimeout          no sample/answer within the deadline
    ├── StaleSample            a sample arrived but is older than allowed or repeats
    ├── CorruptData            a frame or sample failed its checks (CRC, range, NaN)
    │   └── Inconsistent       fresh, well-formed data the robot's other sensors outvote
    ├── BusError               the transport is down or degraded (bus-off, EIO, ENOBUFS)
    ├── DeviceFault            the device reports a fault of its own (amplifier fault bit)
    └── DeadlineMissed         the loop woke too late (one long stall) or overran too often

Each error carries the ``device`` role name so a report says which device failed.

A bad setting is not a device failure: configuration errors are
:class:`control.config.ConfigError` (a ``ValueError``), never a ``HalError``, so the loop's
fault handling cannot mistake one for a device fault.
"""

from __future__ import annotations


class HalError(Exception):
    """Base of every HAL error. ``device`` names the role (``"encoders"``, ``"ft_sensor"`` …)."""

    def __init__(self, device: str, message: str) -> None:
        self.device = device
        super().__init__(f"{device}: {message}")




class LifecycleError(HalError):
    """A method was called in a lifecycle state that does not allow it."""


class DeviceTimeout(HalError):
    """No sample or answer arrived in time."""


class StaleSample(HalError):
    """The newest sample is too old, or is the same sample again."""


class CorruptData(HalError):
    """Data failed validation: checksum, range, non-finite value."""


class Inconsistent(CorruptData):
    """A sensor's fresh, well-formed, in-range data disagrees with the robot's other
    sensors, which agree with each other (``device``: the one they outvote)."""


class BusError(HalError):
    """The transport failed: bus-off, device unplugged, transmit queue full."""


class DeviceFault(HalError):
    """The device itself reports a fault."""


class DeadlineMissed(HalError):
    """The injected clock's promise was broken: a cycle started too long after the previous
    one, or too many in a row ran late (``device`` is ``"clock"``)."""
