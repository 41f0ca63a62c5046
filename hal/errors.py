"""The HAL's typed error tree.

Every device failure the firmware must react to is one of these, so the loop can map it
to a fault reason without parsing messages::

    HalError
    ├── ConfigurationError     bad device configuration (names the field and value)
    ├── LifecycleError         a call in the wrong lifecycle state (a programming error)
    ├── DeviceTimeout          no sample/answer within the deadline
    ├── StaleSample            a sample arrived but is older than allowed or repeats
    ├── CorruptData            a frame or sample failed its checks (CRC, range, NaN)
    ├── BusError               the transport is down or degraded (bus-off, EIO, ENOBUFS)
    └── DeviceFault            the device reports a fault of its own (amplifier fault bit)

Each error carries the ``device`` role name so a report says which device failed.
"""

from __future__ import annotations


class HalError(Exception):
    """Base of every HAL error. ``device`` names the role (``"encoders"``, ``"ft_sensor"`` …)."""

    def __init__(self, device: str, message: str) -> None:
        self.device = device
        super().__init__(f"{device}: {message}")


class ConfigurationError(HalError):
    """A device or backend configuration value is invalid."""

    def __init__(self, device: str, field: str, value: object, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        shown = f"{field}: {reason}" if value is None else f"{field} = {value!r}: {reason}"
        super().__init__(device, shown)


class LifecycleError(HalError):
    """A method was called in a lifecycle state that does not allow it."""


class DeviceTimeout(HalError):
    """No sample or answer arrived in time."""


class StaleSample(HalError):
    """The newest sample is too old, or is the same sample again."""


class CorruptData(HalError):
    """Data failed validation: checksum, range, non-finite value."""


class BusError(HalError):
    """The transport failed: bus-off, device unplugged, transmit queue full."""


class DeviceFault(HalError):
    """The device itself reports a fault."""
