"""`casterbrake plot` draws the sim figures from a firmware telemetry log."""

from __future__ import annotations

from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware
from hal.registry import create_io
from tools.cli import main as cli_main


def test_plot_a_firmware_log(tmp_path, capsys):
    config = parse_firmware({"firmware": {"scenario": "path"}, "sim": {"realtime": False},
                             "telemetry": {"enabled": True, "folder": str(tmp_path / "log")}})
    sc = config.scenario
    fw = Firmware(config, create_io(sc.backend, sc.params, sc.backend_options))
    fw.run(duration_s=3.0)
    assert cli_main(["plot", str(tmp_path / "log"), "--out", str(tmp_path / "fig")]) == 0
    for name in ("fig11_path.png", "feasible_set.png"):
        data = (tmp_path / "fig" / name).read_bytes()
        assert data[:4] == b"\x89PNG" and len(data) > 20_000
    assert "records" in capsys.readouterr().out


def test_plot_rejects_what_is_not_a_log(tmp_path, capsys):
    assert cli_main(["plot", str(tmp_path)]) == 2
    assert "not a telemetry log" in capsys.readouterr().err
