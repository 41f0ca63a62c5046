"""The casterbrake command: its subcommands and its error messages."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tools.cli import main


def test_params_shows_the_paper_robot_with_assumptions(capsys):
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    assert "paper-robot" in out
    assert "* wheel_radius_m" in out and "  brake_max_torque_nm" in out


def test_params_json_round_trips(capsys, tmp_path):
    assert main(["params", "--json"]) == 0
    table = json.loads(capsys.readouterr().out)
    assert table["brake_max_torque_nm"] == 2.0
    assert len(table["caster_pivots_m"]) == 2


def test_params_bad_file_names_field(capsys, tmp_path):
    from importlib import resources
    text = resources.files("control").joinpath("robots/paper_robot.toml").read_text()
    bad = tmp_path / "robot.toml"
    bad.write_text(text.replace("wheel_radius_m = 0.05", "wheel_radius_m = -1"))
    assert main(["params", str(bad)]) == 2
    assert "robot.wheel_radius_m = -1.0: must be > 0" in capsys.readouterr().err


def test_allocate_reports_torques_and_person_share(capsys):
    assert main(["allocate", "--pivot-deg", "0", "0", "--rate", "5", "5",
                 "--force", "-20", "--moment", "0", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["motion_type"] == 1
    assert report["brake_torque_nm"] == [-0.5, -0.5]
    assert report["flags"] == ["feasible"]
    assert report["person_supplies"] == {"force_n": 0.0, "moment_nm": 0.0}


def test_allocate_wrong_count_is_a_clear_error(capsys):
    assert main(["allocate", "--pivot-deg", "0", "--rate", "5", "5",
                 "--force", "1", "--moment", "0"]) == 2
    assert "--pivot-deg" in capsys.readouterr().err


def test_console_script_is_installed():
    out = subprocess.run([sys.executable, "-m", "tools.cli", "--version"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.startswith("casterbrake ")


def test_unknown_subcommand_exits_2():
    with pytest.raises(SystemExit) as info:
        main(["fly"])
    assert info.value.code == 2


def test_run_refuses_the_virtual_wall_clock_which_never_sleeps(tmp_path, capsys):
    """``[sim] wall_clock = "virtual"`` is for in-process tests of the real-time path: a
    loop on it never sleeps (at SCHED_FIFO it would take its CPU whole)."""
    config = tmp_path / "virtual.toml"
    config.write_text('[firmware]\nscenario = "path"\n[sim]\nwall_clock = "virtual"\n')
    assert main(["run", "--config", str(config), "--duration", "0.05", "--no-realtime",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "sim.wall_clock" in err and "virtual" in err and "Traceback" not in err
