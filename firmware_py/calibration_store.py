"""The calibration file on disk: read with clear errors, written atomically.

:func:`save` writes a temporary file next to the target, flushes and fsyncs it, renames it
over the target (atomic on POSIX) and fsyncs the folder, so a crash, a full disk or an
aborted calibration leaves either the old file or the new one, never a mix. The format and
its checks are :mod:`control.calibration_file`.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from control.calibration_file import Calibration, format_calibration, parse_calibration
from control.config import ConfigError, check_output_file, read_text_file

from .atomic_file import replace_file


def load(path: str | Path) -> Calibration:
    """Read and check a calibration file; errors name the file and the field."""
    path = Path(path)
    if not os.path.lexists(path):
        raise ConfigError("calibration.file", str(path),
                          "no such file: calibrate the robot first "
                          "(`casterbrake calibrate ft-bias|pivot-zero|brake-curve`)",
                          source="calibration")
    text = read_text_file(path, "calibration.file", source="calibration")
    try:
        return parse_calibration(text)
    except ConfigError as exc:
        raise ConfigError(exc.field, exc.value,
                          f"{exc.reason} (in {path})", source="calibration") from None


def check_robot(cal: Calibration, robot_id: str, caster_count: int, path: str | Path) -> None:
    """Refuse a calibration made on another robot (or for another caster count)."""
    if cal.robot_id != robot_id:
        raise ConfigError("calibration.robot_id", cal.robot_id,
                          f"the file {path} is for robot {cal.robot_id!r}, this is "
                          f"{robot_id!r}: calibrate this robot or point "
                          "[calibration] file at its own file", source="calibration")
    if cal.caster_count != caster_count:
        raise ConfigError("calibration.caster_count", cal.caster_count,
                          f"the file {path} has {cal.caster_count} casters, the robot "
                          f"{caster_count}", source="calibration")


def check_writable(path: str | Path) -> None:
    """Before a step makes the person work: can the file be written where it is asked?"""
    path = Path(path)
    check_output_file(path, "file", source="calibration") if path.parent.is_dir() else None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError("file", str(path), f"cannot create its folder: {exc.strerror}",
                          source="calibration") from None
    target = path if path.exists() else path.parent
    if not os.access(target, os.W_OK) or (path.exists() and not os.access(path.parent, os.W_OK)):
        raise ConfigError("file", str(path),
                          "not writable here (the file or its folder)", source="calibration")


def save(path: str | Path, cal: Calibration) -> None:
    path = Path(path)
    text = format_calibration(cal)
    path.parent.mkdir(parents=True, exist_ok=True)
    replace_file(path, text.encode("utf-8"))      # whole or not at all, never via a link


def existing(path: str | Path, robot_id: str, caster_count: int,
             replace: bool = False) -> Calibration | None:
    """The calibration a step builds on: the file's, or None if there is none (or with
    ``replace``). One that is corrupt or belongs to another robot is an error unless
    ``replace``: its other sections cannot be kept, and it is not ours to drop."""
    path = Path(path)
    if replace or not path.exists():
        return None
    try:
        base = load(path)
        check_robot(base, robot_id, caster_count, path)
    except ConfigError as exc:
        raise ConfigError(exc.field, exc.value,
                          f"{exc.reason}; the existing file was left as it is "
                          "(pass --replace to start a new one)", source=exc.source) from None
    return base


def revised(base: Calibration | None, robot_id: str, caster_count: int, now_iso: str,
            **sections) -> Calibration:
    """``base`` with ``sections`` (fields of :class:`Calibration`) replaced, or a new one."""
    if base is None:
        base = Calibration(robot_id=robot_id, caster_count=caster_count, created=now_iso,
                           updated=now_iso)
    return dataclasses.replace(base, updated=now_iso, migrated_from=None, **sections)


def updated(path: str | Path, robot_id: str, caster_count: int, now_iso: str,
            replace: bool = False, **sections) -> Calibration:
    """The file's calibration (see :func:`existing`) with ``sections`` replaced."""
    return revised(existing(path, robot_id, caster_count, replace), robot_id, caster_count,
                   now_iso, **sections)
