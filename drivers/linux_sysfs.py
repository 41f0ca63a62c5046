"""Linux kernel interfaces in sysfs: quadrature counters (Counter ABI) and PWM outputs.

* Counter (``/sys/bus/counter/devices/counterX/countY/``): ``function`` set to
  ``quadrature x4``, ``ceiling`` (the wrap), ``enable``; ``count`` is read each cycle. The
  ti-eQEP count is one unsigned 32-bit value: wrap handling is the caller's (the HAL's
  encoder bank does it for every backend).
* PWM (``/sys/class/pwm/pwmchipN/``): ``export`` the channel, then ``pwmX/period`` and
  ``duty_cycle`` in ns (duty ≤ period, or the write fails) and ``enable``. The brake
  amplifier's current setpoint is a duty fraction.

Files are opened once and read or written at offset 0 each cycle (``os.pread``/``os.pwrite``).
The root folder is configurable so tests run against a fake tree. Every failure is a
:class:`SysfsError` with a ``kind`` (``missing``, ``permission``, ``corrupt``, ``io``) and the
path.
"""

from __future__ import annotations

import math
import os
from pathlib import Path


class SysfsError(Exception):
    def __init__(self, kind: str, path: Path | str, message: str) -> None:
        self.kind = kind
        self.path = str(path)
        super().__init__(f"{path}: {message}")


def _open(path: Path, flags: int) -> int:
    try:
        return os.open(path, flags)
    except FileNotFoundError:
        raise SysfsError("missing", path,
                         "no such file (driver not loaded, wrong index?)") from None
    except PermissionError:
        raise SysfsError("permission", path, "permission denied (udev rule or group?)") from None
    except OSError as exc:
        raise SysfsError("io", path, exc.strerror or str(exc)) from None


def _write_text(path: Path, text: str) -> None:
    fd = _open(path, os.O_WRONLY)
    try:
        os.write(fd, text.encode())
    except OSError as exc:
        raise SysfsError("io", path, f"writing {text!r}: {exc.strerror}") from None
    finally:
        os.close(fd)


def _read_text(path: Path) -> str:
    fd = _open(path, os.O_RDONLY)
    try:
        return os.read(fd, 4096).decode().strip()
    except OSError as exc:
        raise SysfsError("io", path, f"reading: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise SysfsError("corrupt", path, "not text") from None
    finally:
        os.close(fd)


class SysfsCounter:
    def __init__(self, device: str = "counter0", count: int = 0,
                 root: str | Path = "/sys/bus/counter/devices") -> None:
        self.folder = Path(root) / device / f"count{count}"
        self._fd: int | None = None

    def setup(self, function: str = "quadrature x4", ceiling: int = 0xFFFFFFFF) -> None:
        available = _read_text(self.folder / "function_available").splitlines()
        if function not in available:
            raise SysfsError("corrupt", self.folder / "function_available",
                             f"{function!r} not offered (offers {available})")
        _write_text(self.folder / "function", function)
        _write_text(self.folder / "ceiling", str(ceiling))
        _write_text(self.folder / "enable", "1")
        self._fd = _open(self.folder / "count", os.O_RDONLY)

    def read(self) -> int:
        if self._fd is None:
            self._fd = _open(self.folder / "count", os.O_RDONLY)
        try:
            raw = os.pread(self._fd, 32, 0)
        except OSError as exc:
            raise SysfsError("io", self.folder / "count", exc.strerror or str(exc)) from None
        try:
            return int(raw)
        except ValueError:
            raise SysfsError("corrupt", self.folder / "count", f"not a count: {raw!r}") from None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class SysfsGpioInput:
    """One GPIO line's level through the sysfs GPIO class (``/sys/class/gpio/gpioN/value``,
    the line exported and set to input by the board's setup, as the counters' are)."""

    def __init__(self, line: int, root: str | Path = "/sys/class/gpio") -> None:
        self.path = Path(root) / f"gpio{line}" / "value"
        self._fd: int | None = None

    def read(self) -> bool:
        if self._fd is None:
            self._fd = _open(self.path, os.O_RDONLY)
        try:
            raw = os.pread(self._fd, 8, 0).strip()
        except OSError as exc:
            raise SysfsError("io", self.path, exc.strerror or str(exc)) from None
        if raw not in (b"0", b"1"):
            raise SysfsError("corrupt", self.path, f"not a GPIO level: {raw!r}")
        return raw == b"1"

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class SysfsIioChannel:
    """One channel of a Linux IIO device in SI: ``in_<channel>_raw`` times its scale
    (``in_<channel>_scale``, or the type's shared ``in_<type>_scale``: rad/s per count for
    ``anglvel``, m/s² for ``accel``, as the IIO ABI defines them), read once at open."""

    def __init__(self, device_dir: str | Path, channel: str) -> None:
        d = Path(device_dir)
        self.path = d / f"in_{channel}_raw"
        kind = channel.split("_")[0]
        scale_path = d / f"in_{channel}_scale"
        if not scale_path.exists():
            scale_path = d / f"in_{kind}_scale"
        self.scale_path = scale_path
        offset_path = d / f"in_{channel}_offset"
        if not offset_path.exists():
            offset_path = d / f"in_{kind}_offset"
        self.offset_path = offset_path
        self._fd: int | None = None
        self.scale = math.nan
        self.offset = 0.0

    @staticmethod
    def _number(path: Path) -> float:
        fd = _open(path, os.O_RDONLY)
        try:
            text = os.pread(fd, 32, 0).strip()
        except OSError as exc:
            raise SysfsError("io", path, exc.strerror or str(exc)) from None
        finally:
            os.close(fd)
        try:
            value = float(text)
        except ValueError:
            raise SysfsError("corrupt", path, f"not a number: {text!r}") from None
        if not math.isfinite(value):
            raise SysfsError("corrupt", path, f"not a number: {text!r}")
        return value

    def open(self) -> None:
        """Read the scale (and the offset, where the driver has one) and open the raw
        value: the IIO ABI's value is (raw + offset) × scale. (Opened again at a reset's
        setup: the file opened before is closed first.)"""
        self.close()
        scale = self._number(self.scale_path)
        if not scale > 0.0:
            raise SysfsError("corrupt", self.scale_path, f"not a scale: {scale!r}")
        self.scale = scale
        self.offset = self._number(self.offset_path) if self.offset_path.exists() else 0.0
        self._fd = _open(self.path, os.O_RDONLY)

    def read(self) -> float:
        if self._fd is None:
            self.open()
        assert self._fd is not None
        try:
            raw = os.pread(self._fd, 24, 0).strip()
        except OSError as exc:
            raise SysfsError("io", self.path, exc.strerror or str(exc)) from None
        try:
            return (int(raw) + self.offset) * self.scale
        except ValueError:
            raise SysfsError("corrupt", self.path, f"not an IIO raw value: {raw!r}") from None

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class SysfsPwm:
    def __init__(self, chip: int = 0, channel: int = 0, period_ns: int = 50_000,
                 root: str | Path = "/sys/class/pwm") -> None:
        if not (isinstance(period_ns, int) and period_ns > 0):
            raise SysfsError("corrupt", "period_ns",
                             f"must be a positive integer, not {period_ns!r}")
        self.chip = Path(root) / f"pwmchip{chip}"
        self.channel = channel
        self.folder = self.chip / f"pwm{channel}"
        self.period_ns = period_ns
        self._duty_fd: int | None = None

    def setup(self) -> None:
        text = _read_text(self.chip / "npwm")
        try:
            npwm = int(text)
        except ValueError:
            raise SysfsError("corrupt", self.chip / "npwm",
                             f"not a channel count: {text!r}") from None
        if self.channel >= npwm:
            raise SysfsError("missing", self.chip, f"channel {self.channel} of {npwm}")
        if not self.folder.exists():
            _write_text(self.chip / "export", str(self.channel))
        _write_text(self.folder / "duty_cycle", "0")        # duty ≤ period at every step
        _write_text(self.folder / "period", str(self.period_ns))
        _write_text(self.folder / "polarity", "normal")
        _write_text(self.folder / "enable", "1")
        self._duty_fd = _open(self.folder / "duty_cycle", os.O_WRONLY)

    def set_fraction(self, fraction: float) -> int:
        """Duty as a fraction of the period (clamped to [0, 1]); returns the ns written."""
        if self._duty_fd is None:
            raise SysfsError("io", self.folder, "setup() not called")
        if not fraction > 0.0:                 # also NaN: off
            fraction = 0.0
        duty = int(min(fraction, 1.0) * self.period_ns)
        try:
            os.pwrite(self._duty_fd, str(duty).encode(), 0)
        except OSError as exc:
            raise SysfsError("io", self.folder / "duty_cycle", exc.strerror or str(exc)) from None
        return duty

    def disable(self) -> None:
        if self._duty_fd is not None:
            os.close(self._duty_fd)
            self._duty_fd = None
        _write_text(self.folder / "enable", "0")
