"""Robot geometry and physical parameters: one validated, immutable object.

Frames and symbols follow ``derivations.md`` (conventions section):

* robot frame Σr: origin ``o`` midway between the caster pivots, ``x`` forward, ``z`` up;
* caster i: pivot at ``c_i`` (any number ≥ 2, any positions), wheel radius ``r``,
  trailing offset ``s > 0`` (contact point at ``c_i − s·h_i``);
* rigid, unbraked wheel at ``w`` rolling along ``x`` (paper: ``w = (B, 0)``);
* representative point ``P = w + R·e_x``.

Everything is SI. The object is built from a TOML table (the ``[robot]`` table of a robot
file); a bad value raises :class:`~control.errors.ParameterError` naming the field.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

from .errors import ParameterError

_TABLE = "robot"

# Minimum distance between two pivots, and between a pivot and the rigid wheel, below
# which the layout is treated as degenerate (m). A millimetre is far below any real caster.
_MIN_SEPARATION_M = 1e-3


@dataclass(frozen=True, slots=True)
class RobotParameters:
    """Geometry, brake and mass properties of one robot (SI units, immutable).

    ``caster_pivots_m`` holds one ``(x, y)`` pivot position per braked caster in Σr.
    ``assumed`` names the fields whose values are assumptions rather than measurements.
    """

    wheel_radius_m: float
    caster_offset_m: float
    caster_pivots_m: tuple[tuple[float, float], ...]
    rigid_wheel_m: tuple[float, float]
    representative_distance_m: float
    brake_max_torque_nm: float
    brake_residual_torque_nm: float
    brake_rated_current_a: float
    mass_kg: float
    inertia_kgm2: float
    damping_n_s_per_m: float
    damping_n_m_s_per_rad: float
    # an enabling grip switch in the handle (two complementary contacts, read by the I/O
    # node): the hands-on signal that is not the force sensor. Every robot file says
    # whether it has one (issue #23): without it a drifting or stuck F/T sensor can hold the
    # brakes released, and only the F/T force tells a hand from no hand (docs/hal.md)
    grip_switch: bool = True
    # a reset button on the I/O node (a momentary contact, acted on at its release: ISO
    # 13849-1's manual reset): on the robot a FAULT is cleared only through it (issue #23)
    reset_button: bool = True
    # a 6-axis IMU on the I/O node, at ``imu_position_m`` in the body frame: motion sensing
    # diverse from the encoders (issue #23's cross-checks). Every robot file says whether it
    # has one: without it frozen or scaled encoder counts that stay self-consistent are
    # seen by nothing (docs/hal.md, "The IMU")
    imu: bool = True
    imu_position_m: tuple[float, float] = (0.0, 0.0)
    name: str = "unnamed"
    assumed: tuple[str, ...] = field(default=())

    # ----------------------------------------------------------------- derived values
    @property
    def caster_count(self) -> int:
        """Number of braked casters N."""
        return len(self.caster_pivots_m)

    @property
    def inverse_inertia_weight(self) -> tuple[float, float]:
        """Diagonal of W = M⁻¹ = diag(1/m, 1/J), the default allocation weight (eq. 8–9)."""
        return (1.0 / self.mass_kg, 1.0 / self.inertia_kgm2)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_table(cls, table: Mapping[str, Any], prefix: str = _TABLE) -> RobotParameters:
        """Validate a TOML table and build the parameters.

        Unknown keys, missing keys, wrong types, non-finite numbers and physically
        impossible values raise :class:`ParameterError` with ``prefix.key`` and the value.
        """
        if not isinstance(table, Mapping):
            raise ParameterError(prefix, table, "must be a table")
        known = {f.name for f in fields(cls)}
        for key in table:
            if key not in known:
                raise ParameterError(f"{prefix}.{key}", table[key], "unknown key")
        optional = {"name", "assumed", "imu_position_m"}
        for key in sorted(known - optional):
            if key not in table:
                raise ParameterError(f"{prefix}.{key}", None, "missing")

        def number(key: str, *, positive: bool = True, allow_zero: bool = False) -> float:
            value = table[key]
            name = f"{prefix}.{key}"
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(name, value, "must be a number")
            value = float(value)
            if not math.isfinite(value):
                raise ParameterError(name, value, "must be finite")
            if positive and (value < 0.0 or (value == 0.0 and not allow_zero)):
                raise ParameterError(name, value,
                                     "must be > 0" if not allow_zero else "must be ≥ 0")
            return value

        def point(key: str, value: object) -> tuple[float, float]:
            if (
                not isinstance(value, (list, tuple))
                or len(value) != 2
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)
            ):
                raise ParameterError(key, value, "must be a pair of numbers [x, y] in metres")
            x, y = float(value[0]), float(value[1])
            if not (math.isfinite(x) and math.isfinite(y)):
                raise ParameterError(key, value, "must be finite")
            return (x, y)

        pivots_raw = table["caster_pivots_m"]
        if not isinstance(pivots_raw, (list, tuple)) or len(pivots_raw) < 2:
            raise ParameterError(
                f"{prefix}.caster_pivots_m", pivots_raw, "must list at least 2 pivot positions"
            )
        pivots = tuple(
            point(f"{prefix}.caster_pivots_m[{i}]", p) for i, p in enumerate(pivots_raw)
        )
        for i in range(len(pivots)):
            for j in range(i):
                if math.dist(pivots[i], pivots[j]) < _MIN_SEPARATION_M:
                    raise ParameterError(
                        f"{prefix}.caster_pivots_m[{i}]",
                        list(pivots[i]),
                        f"coincides with caster_pivots_m[{j}] = {list(pivots[j])}",
                    )
        # Two casters whose pivots are closer than 2s sweep overlapping circles: they would
        # collide, and their contact points could coincide (forward kinematics degenerate).
        offset = table["caster_offset_m"]
        if (isinstance(offset, (int, float)) and not isinstance(offset, bool)
                and math.isfinite(offset) and offset > 0):
            for i in range(len(pivots)):
                for j in range(i):
                    if math.dist(pivots[i], pivots[j]) <= 2.0 * offset:
                        raise ParameterError(
                            f"{prefix}.caster_pivots_m[{i}]", list(pivots[i]),
                            f"is within 2·caster_offset_m = {2.0 * offset} of "
                            f"caster_pivots_m[{j}] = {list(pivots[j])}: the casters would collide",
                        )
        rigid = point(f"{prefix}.rigid_wheel_m", table["rigid_wheel_m"])
        for i, p in enumerate(pivots):
            if math.dist(p, rigid) < _MIN_SEPARATION_M:
                raise ParameterError(
                    f"{prefix}.rigid_wheel_m", list(rigid), f"coincides with caster_pivots_m[{i}]"
                )

        grip, button = table["grip_switch"], table["reset_button"]
        imu = table["imu"]
        for key, value in (("grip_switch", grip), ("reset_button", button), ("imu", imu)):
            if not isinstance(value, bool):
                raise ParameterError(f"{prefix}.{key}", value, "must be true or false")
        # where the IMU sits matters (its acceleration is that of its own point): a robot
        # with one must say where
        if imu and "imu_position_m" not in table:
            raise ParameterError(f"{prefix}.imu_position_m", None,
                                 "missing (the robot has an IMU: where, in the body frame)")
        imu_at = point(f"{prefix}.imu_position_m", table.get("imu_position_m", [0.0, 0.0]))
        name = table.get("name", "unnamed")
        if not isinstance(name, str) or not name:
            raise ParameterError(f"{prefix}.name", name, "must be a non-empty string")
        assumed_raw = table.get("assumed", [])
        if not isinstance(assumed_raw, (list, tuple)) or not all(
            isinstance(a, str) for a in assumed_raw
        ):
            raise ParameterError(f"{prefix}.assumed", assumed_raw, "must be a list of field names")
        for a in assumed_raw:
            if a not in known - {"name", "assumed"}:
                raise ParameterError(f"{prefix}.assumed", a, "is not a parameter name")

        params = cls(
            wheel_radius_m=number("wheel_radius_m"),
            caster_offset_m=number("caster_offset_m"),
            caster_pivots_m=pivots,
            rigid_wheel_m=rigid,
            representative_distance_m=number("representative_distance_m", allow_zero=True),
            brake_max_torque_nm=number("brake_max_torque_nm"),
            brake_residual_torque_nm=number("brake_residual_torque_nm", allow_zero=True),
            brake_rated_current_a=number("brake_rated_current_a"),
            mass_kg=number("mass_kg"),
            inertia_kgm2=number("inertia_kgm2"),
            damping_n_s_per_m=number("damping_n_s_per_m", allow_zero=True),
            damping_n_m_s_per_rad=number("damping_n_m_s_per_rad", allow_zero=True),
            grip_switch=grip,
            reset_button=button,
            imu=imu,
            imu_position_m=imu_at,
            name=name,
            assumed=tuple(assumed_raw),
        )
        if params.brake_residual_torque_nm >= params.brake_max_torque_nm:
            raise ParameterError(
                f"{prefix}.brake_residual_torque_nm",
                params.brake_residual_torque_nm,
                f"must be below brake_max_torque_nm = {params.brake_max_torque_nm}",
            )
        return params

    def to_table(self) -> dict[str, Any]:
        """The TOML ``[robot]`` table that :meth:`from_table` turns back into ``self``."""
        table: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "caster_pivots_m":
                value = [list(p) for p in value]
            elif isinstance(value, tuple):
                value = list(value)
            table[f.name] = value
        return table


def load_parameters(path: str | Path) -> RobotParameters:
    """Read the ``[robot]`` table of a TOML file.

    A missing file, a TOML syntax error or a missing ``[robot]`` table raises
    :class:`ParameterError` naming the file.
    """
    from .config import parse_toml, read_text_file
    path = Path(path)
    text = read_text_file(path, str(path), source="robot file")
    document = parse_toml(text, str(path), str(path), source="robot file")
    if _TABLE not in document:
        raise ParameterError(f"{path}:[{_TABLE}]", None, "missing table")
    return RobotParameters.from_table(document[_TABLE])


def paper_robot() -> RobotParameters:
    """The paper's robot, shipped as the default parameter set (``robots/paper_robot.toml``)."""
    text = resources.files("control").joinpath("robots/paper_robot.toml").read_text("utf-8")
    return RobotParameters.from_table(tomllib.loads(text)[_TABLE])
