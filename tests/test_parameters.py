"""Robot parameters: the shipped paper robot, TOML loading and validation by field name."""

from __future__ import annotations

import dataclasses
import math

import pytest

from control import ParameterError, RobotParameters, load_parameters, paper_robot


def test_paper_robot_defaults():
    p = paper_robot()
    assert p.caster_count == 2
    assert p.brake_max_torque_nm == 2.0              # ZKG-20YN, from the paper
    assert p.representative_distance_m == 0.3        # R, from the paper
    # θ1 = 90°, θ2 = 270° about the midpoint of the pivots
    (x1, y1), (x2, y2) = p.caster_pivots_m
    assert x1 == x2 == 0.0 and y1 == -y2 > 0
    # everything the paper does not give is marked as an assumption
    for name in ("wheel_radius_m", "caster_offset_m", "caster_pivots_m", "rigid_wheel_m",
                 "mass_kg", "inertia_kgm2", "damping_n_s_per_m", "damping_n_m_s_per_rad",
                 "brake_residual_torque_nm", "brake_rated_current_a"):
        assert name in p.assumed
    assert "brake_max_torque_nm" not in p.assumed
    assert p.inverse_inertia_weight == (1 / p.mass_kg, 1 / p.inertia_kgm2)


def test_immutable():
    p = paper_robot()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.mass_kg = 1.0  # type: ignore[misc]


def test_round_trip_through_table_and_file(tmp_path):
    p = paper_robot()
    assert RobotParameters.from_table(p.to_table()) == p
    t = p.to_table()
    t["caster_pivots_m"] = [[0.0, 0.25], [0.0, -0.25], [-0.4, 0.0]]
    lines = ["[robot]"]
    for k, v in t.items():
        text = str(v).lower() if isinstance(v, bool) else repr(v).replace("'", '"')
        lines.append(f"{k} = {text}")
    path = tmp_path / "three.toml"
    path.write_text("\n".join(lines))
    q = load_parameters(path)
    assert q.caster_count == 3 and q.caster_pivots_m[2] == (-0.4, 0.0)


def _bad(**changes):
    t = paper_robot().to_table()
    t.update(changes)
    return t


@pytest.mark.parametrize("changes, field", [
    ({"wheel_radius_m": 0.0}, "robot.wheel_radius_m"),
    ({"wheel_radius_m": -0.05}, "robot.wheel_radius_m"),
    ({"wheel_radius_m": math.nan}, "robot.wheel_radius_m"),
    ({"wheel_radius_m": "5 cm"}, "robot.wheel_radius_m"),
    ({"caster_offset_m": math.inf}, "robot.caster_offset_m"),
    ({"grip_switch": 1}, "robot.grip_switch"),              # true or false, said outright
    ({"mass_kg": True}, "robot.mass_kg"),
    ({"inertia_kgm2": -1.0}, "robot.inertia_kgm2"),
    ({"damping_n_s_per_m": -0.1}, "robot.damping_n_s_per_m"),
    ({"caster_pivots_m": [[0.0, 0.2]]}, "robot.caster_pivots_m"),
    ({"caster_pivots_m": [[0.0, 0.2], [0.0, 0.2]]}, "robot.caster_pivots_m[1]"),
    ({"caster_pivots_m": [[0.0, 0.2], [0.0, math.nan]]}, "robot.caster_pivots_m[1]"),
    ({"caster_pivots_m": [[0.0, 0.2], [0.0]]}, "robot.caster_pivots_m[1]"),
    ({"rigid_wheel_m": [0.0, 0.2]}, "robot.rigid_wheel_m"),
    ({"caster_pivots_m": [[0.0, 0.03], [0.0, -0.02]]}, "robot.caster_pivots_m[1]"),   # < 2s
    ({"brake_residual_torque_nm": 2.5}, "robot.brake_residual_torque_nm"),
    ({"brake_max_torque_nm": 0.0}, "robot.brake_max_torque_nm"),
    ({"wheel_radius": 0.05}, "robot.wheel_radius"),                       # unknown key
    ({"assumed": ["mass"]}, "robot.assumed"),
    ({"name": ""}, "robot.name"),
])
def test_invalid_values_name_field_and_value(changes, field):
    with pytest.raises(ParameterError) as info:
        RobotParameters.from_table(_bad(**changes))
    assert info.value.field == field
    assert field in str(info.value)


def test_missing_key_is_named():
    t = paper_robot().to_table()
    del t["mass_kg"]
    with pytest.raises(ParameterError, match=r"robot\.mass_kg.*missing"):
        RobotParameters.from_table(t)


def test_file_errors_name_the_file(tmp_path):
    with pytest.raises(ParameterError, match="No such file"):
        load_parameters(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[robot\nmass_kg = 3")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_parameters(bad)
    empty = tmp_path / "empty.toml"
    empty.write_text("[other]\nx = 1\n")
    with pytest.raises(ParameterError, match=r"\[robot\].*missing table"):
        load_parameters(empty)
