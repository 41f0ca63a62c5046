"""`casterbrake calibrate` end to end on the simulated robot with randomised true parameters
(the acceptance of issue #6), bad runs that must change nothing, and the firmware refusing
a missing, corrupt or mismatched calibration."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import pytest

from control import paper_robot
from control.config import ConfigError
from firmware_py import calibration_store as store
from firmware_py.config import parse_firmware
from tools import calibrate
from tools.cli import main as cli_main

P = paper_robot()
NOMINAL_GAIN = (P.brake_max_torque_nm - P.brake_residual_torque_nm) / P.brake_rated_current_a


def _args(step, path, **kw):
    base = dict(step=step, config=None, backend=None, file=str(path), yes=True, replace=False,
                distance=1.0, levels=6, average=0.5, repeats=2, duration=6.0, max_rms=0.05,
                sim_truth_seed=None, realtime=False)
    base.update(kw)
    return argparse.Namespace(**base)


def _signed(counts):
    return (counts + 2 ** 31) % 2 ** 32 - 2 ** 31


@pytest.mark.parametrize("seed", [11, 12])
def test_commissioning_recovers_the_randomised_truth(tmp_path, seed, capsys):
    path = tmp_path / "cal.toml"
    for step in ("ft-bias", "encoders", "pivot-zero", "brake-curve"):
        assert calibrate.run_step(_args(step, path, sim_truth_seed=seed)) == 0, step
    cal = store.load(path)
    truth = calibrate.random_truth(seed, 2)
    assert cal.missing() == [] and cal.encoders["passed"]
    # F/T bias within 0.05 N (and the torques within 0.005 N·m)
    for k, (got, true) in enumerate(zip(cal.ft_bias, truth["ft"]["bias"], strict=True)):
        assert abs(got - true) < (0.05 if k < 3 else 0.005), k
    # pivot zeros within 0.5°
    pivot_truth = truth["encoders"]["pivot_zero_counts"]
    for got, true in zip(cal.pivot_zero_counts, pivot_truth, strict=True):
        assert abs(_signed(got - true)) * 360.0 / 10000 < 0.5
    # brake gains within 3 %, residual torques within 0.02 N·m
    for b, brake in enumerate(cal.brakes):
        true_gain = NOMINAL_GAIN * truth["brakes"]["gain_scale"][b]
        assert abs(brake.gain_nm_per_a / true_gain - 1.0) < 0.03
        assert abs(brake.residual_torque_nm - truth["brakes"]["residual_torque_nm"][b]) < 0.02
    out = capsys.readouterr().out
    assert "simulated truth" in out and "written" in out
    # the firmware takes the file, and a short path run tracks with it
    assert calibrate.run_step(_args("verify", path, sim_truth_seed=seed)) == 0
    assert "lateral error (estimate) RMS" in capsys.readouterr().out
    assert calibrate.run_step(_args("show", path)) == 0
    assert "checksum OK" in capsys.readouterr().out


def _good_file(tmp_path, **kw):
    """A file with what brake-curve needs first (F/T bias, pivot zeros)."""
    path = tmp_path / "cal.toml"
    for step in ("ft-bias", "pivot-zero"):
        assert calibrate.run_step(_args(step, path, **kw)) == 0
    return path, path.read_bytes()


def _fails_and_changes_nothing(args, path, before, capsys, *needles):
    """The run ends with the reason, says so, and leaves the file byte for byte."""
    assert calibrate.run_step(args) == 1
    out = capsys.readouterr().out
    for needle in needles + ("not changed",):
        assert needle in out
    assert path.read_bytes() == before


def test_touching_the_handle_during_bias_changes_nothing(tmp_path, monkeypatch, capsys):
    """A hand on the handle while the bias is measured: the grip switch closes, and the step
    fails on it (the F/T samples' scatter check, test_calibration.py, is what a robot
    without a grip switch has)."""
    path, before = _good_file(tmp_path, sim_truth_seed=3)
    monkeypatch.setitem(calibrate.SIM_PEOPLE, "ft-bias",
                        [{"until_s": 1.2, "action": "off"}, {"until_s": 60.0, "action": "touch"}])
    _fails_and_changes_nothing(_args("ft-bias", path, sim_truth_seed=3), path, before, capsys,
                               "a hand is on the handle")


def test_letting_go_in_a_push_step_ends_it_and_changes_nothing(tmp_path, monkeypatch,
                                                              capsys):
    """The person lets go of the handle halfway through the brake-curve walk (the grip
    switch opens): the step ends at once and the file is not changed."""
    path, before = _good_file(tmp_path, sim_truth_seed=3)
    people = list(calibrate.SIM_PEOPLE["brake-curve"][:-1]) + [
        {"until_s": 9.0, "action": "walk", "speed_m_s": 0.4},
        {"until_s": 120.0, "action": "off"}]
    monkeypatch.setitem(calibrate.SIM_PEOPLE, "brake-curve", people)
    _fails_and_changes_nothing(_args("brake-curve", path, sim_truth_seed=3), path, before, capsys,
                               "the grip switch opened")


def test_a_person_who_stops_pushing_changes_nothing(tmp_path, monkeypatch, capsys):
    path, before = _good_file(tmp_path, sim_truth_seed=3)
    # (a hand still on the handle, the grip closed: letting go is the next test's)
    people = list(calibrate.SIM_PEOPLE["brake-curve"][:-1]) + [
        {"until_s": 14.0, "action": "walk", "speed_m_s": 0.4},
        {"until_s": 120.0, "action": "touch"}]
    monkeypatch.setitem(calibrate.SIM_PEOPLE, "brake-curve", people)
    _fails_and_changes_nothing(_args("brake-curve", path, sim_truth_seed=3), path, before, capsys,
                               "the person stopped pushing")


def test_a_brake_that_does_not_respond_changes_nothing(tmp_path, capsys):
    config = tmp_path / "robot.toml"
    config.write_text('[firmware]\nscenario = "path"\n[sim.brakes]\ngain_scale = [1.0, 0.0]\n')
    path, before = _good_file(tmp_path, config=str(config))
    _fails_and_changes_nothing(_args("brake-curve", path, config=str(config)), path, before, capsys,
                               "brake 1 does not respond")


def test_a_crooked_push_is_refused(tmp_path, monkeypatch, capsys):
    path, before = _good_file(tmp_path, sim_truth_seed=3)
    monkeypatch.setitem(calibrate.SIM_PEOPLE, "pivot-zero", [
        {"until_s": 1.0, "action": "off"},
        {"until_s": 8.0, "action": "walk", "speed_m_s": 0.5, "distance_m": 1.2,
         "heading_deg": 25.0, "turn_rate_deg_s": 10.0},
        {"until_s": 60.0, "action": "hold"}])
    assert calibrate.run_step(_args("pivot-zero", path, sim_truth_seed=3)) == 1
    assert "not straight" in capsys.readouterr().out
    assert path.read_bytes() == before


def test_bad_arguments_and_files_are_clear_errors(tmp_path, capsys):
    assert cli_main(["calibrate", "brake-curve", "--levels", "2", "--yes",
                     "--file", str(tmp_path / "c.toml")]) == 2
    assert "--levels = 2: must be ≥ 4" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("[calibration]\nversion = 2\n")
    assert cli_main(["calibrate", "show", "--file", str(bad)]) == 2
    assert "calibration.integrity" in capsys.readouterr().err
    # a corrupt existing file is not overwritten by a new step (nothing runs)
    assert cli_main(["calibrate", "ft-bias", "--yes", "--file", str(bad)]) == 2
    assert "pass --replace to start a new one" in capsys.readouterr().err
    assert bad.read_text() == "[calibration]\nversion = 2\n"
    assert cli_main(["calibrate", "ft-bias", "--yes", "--replace", "--file", str(bad)]) == 0
    assert store.load(bad).ft_bias is not None


def _firmware_doc(path, **calibration):
    return {"firmware": {"scenario": "path"}, "telemetry": {"enabled": False},
            "calibration": {"file": str(path), **calibration}}


def _boot(file, **sim):
    """The firmware on the simulated robot with the calibration ``file``, run for 0.3 s."""
    from firmware_py.firmware import Firmware
    from hal.registry import create_io
    config = parse_firmware({**_firmware_doc(file), "sim": {"realtime": False, **sim}}, "test")
    io = create_io(config.scenario.backend, config.scenario.params,
                   config.scenario.backend_options)
    fw = Firmware(config, io, telemetry=False)
    try:
        fw.run(duration_s=0.3)
    finally:
        io.shutdown()
    return fw


def test_the_firmware_refuses_missing_corrupt_or_mismatched_calibration(tmp_path):
    path = tmp_path / "cal.toml"
    with pytest.raises(ConfigError, match="no such file"):
        parse_firmware(_firmware_doc(path))
    for step in ("ft-bias", "pivot-zero"):
        assert calibrate.run_step(_args(step, path, sim_truth_seed=4)) == 0
    # named and intact but incomplete: fine unless required, then the missing step is named
    config = parse_firmware(_firmware_doc(path))
    assert config.scenario.controller.ft_bias == store.load(path).ft_bias
    with pytest.raises(ConfigError, match="has no brake section"):
        parse_firmware(_firmware_doc(path, required=True))
    # the hardware backends require one
    with pytest.raises(ConfigError, match="backend 'can' needs the robot's calibration"):
        parse_firmware({"firmware": {"scenario": "path"}, "scenario": {"backend": "can"}})
    # corrupt
    text = path.read_text()
    path.write_text(text.replace("[ft_bias]", "[ft_bias]\n# edited"))
    with pytest.raises(ConfigError, match="checksum"):
        parse_firmware(_firmware_doc(path))
    # another robot's
    path.write_text(text)
    import tomllib
    from pathlib import Path

    import control
    robot = tomllib.loads((Path(control.__file__).parent / "robots" / "paper_robot.toml")
                          .read_text())["robot"]
    doc = _firmware_doc(path)
    doc["robot"] = {**robot, "name": "robot-7"}
    with pytest.raises(ConfigError, match="is for robot 'paper-robot', this is 'robot-7'"):
        parse_firmware(doc)


def test_the_controller_uses_each_brakes_own_curve(tmp_path):
    path, _ = _good_file(tmp_path, sim_truth_seed=6)
    assert calibrate.run_step(_args("brake-curve", path, sim_truth_seed=6)) == 0
    config = parse_firmware(_firmware_doc(path))
    from firmware_py.firmware import Firmware
    from hal.registry import create_io
    sc = config.scenario
    io = create_io(sc.backend, sc.params, {**sc.backend_options, "realtime": False})
    fw = Firmware(config, io)
    cal = store.load(path)
    for curve, brake in zip(fw.controller.curves, cal.brakes, strict=True):
        assert curve.torque_nm == brake.torque_nm
        # the current for 1 N·m differs between the two brakes as their gains do
    # each brake's current for 1 N·m is its own true one (gain ×0.85–1.15 apart)
    truth = calibrate.random_truth(6, 2)["brakes"]
    for b, curve in enumerate(fw.controller.curves):
        true_current = (1.0 - truth["residual_torque_nm"][b]) / (
            NOMINAL_GAIN * truth["gain_scale"][b])
        assert curve.current_from_torque(1.0) == pytest.approx(true_current, rel=0.02)
    c0, c1 = (c.current_from_torque(1.0) for c in fw.controller.curves)
    assert not math.isclose(c0, c1, rel_tol=0.02)
    # the allocation's brake box comes from the measured brakes
    assert fw.controller.params.brake_residual_torque_nm == max(
        b.residual_torque_nm for b in cal.brakes)
    io.shutdown()


@pytest.mark.parametrize("sim, needles", [
    ("wheel_direction = [1, -1]", ["wheel encoder 1 counts backwards"]),
    ("pivot_direction = [-1, 1]", ["pivot encoder 0 counts backwards"]),
    ("", []),
])
def test_encoders_step_finds_a_miswired_encoder(tmp_path, capsys, sim, needles):
    config = tmp_path / "robot.toml"
    config.write_text(f'[firmware]\nscenario = "path"\n[sim.encoders]\n{sim}\n')
    path = tmp_path / "cal.toml"
    rc = calibrate.run_step(_args("encoders", path, config=str(config)))
    out = capsys.readouterr().out
    for needle in needles:
        assert needle in out
    assert rc == (1 if needles else 0)
    if needles:                                       # a failed check changes nothing
        assert "not changed" in out and not path.exists()
    else:
        enc = store.load(path).encoders
        assert enc["passed"] and all(abs(c / 10000 - 1) < 0.01
                                     for c in enc["wheel_counts_per_rev"])


def test_the_firmware_refuses_a_recorded_failed_encoder_check(tmp_path):
    """(A file written elsewhere, or by hand and re-signed, that records a failed check.)"""
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("encoders", path)) == 0
    cal = store.load(path)
    import dataclasses
    store.save(path, dataclasses.replace(cal, encoders={**cal.encoders, "passed": False}))
    with pytest.raises(ConfigError, match="last encoder check .* failed"):
        parse_firmware(_firmware_doc(path))


@pytest.mark.parametrize("realtime", [False, pytest.param(True, marks=pytest.mark.realtime)])
def test_interactive_mode_prompts_and_draws_progress_on_a_terminal(tmp_path, realtime):
    """On a terminal the tool waits for Enter at each instruction and draws a live bar.
    As fast as the simulation goes, nothing here depends on the machine's speed (how many
    cycles a prompt holds the step: the next test); ``--realtime`` (a 1 kHz loop whose
    cycle-gap limit a busy machine can break) only in ``make test-realtime``."""
    import os
    import select
    import subprocess
    import sys
    import time
    master, slave = os.openpty()
    # the widest cycle-gap limit: in real time, on a machine busy with the suite
    shipped = (Path(__file__).resolve().parents[1] / "firmware_py" / "configs" / "robot.toml")
    config = tmp_path / "robot.toml"
    config.write_text(shipped.read_text().replace("max_cycle_gap_s = 0.05",
                                                  "max_cycle_gap_s = 0.1"))
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "calibrate", "ft-bias",
                             "--config", str(config),
                             "--file", str(tmp_path / "c.toml"), "--sim-truth-seed", "1",
                             *(["--realtime"] if realtime else [])],
                            stdin=slave, stdout=slave, stderr=slave, close_fds=True,
                            cwd=Path(__file__).resolve().parents[1])
    os.close(slave)
    seen = b""
    sent = False
    deadline = time.monotonic() + 120.0              # for the whole run, on a busy machine
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 0.5)
            if ready:
                try:
                    chunk = os.read(master, 4096)
                except OSError:
                    break
                if not chunk:
                    break
                seen += chunk
            if not sent and b"press Enter when ready" in seen:
                assert proc.poll() is None               # waiting for the person
                if realtime:
                    time.sleep(0.3)                      # 300 cycles of the real-time loop
                assert b"%" not in seen.split(b"press Enter")[-1]   # nothing measured yet
                os.write(master, b"\n")
                sent = True
            if proc.poll() is not None and not ready:
                break
    finally:
        proc.kill() if proc.poll() is None else None
        os.close(master)
    assert sent and proc.wait(60) == 0
    text = seen.decode(errors="replace")
    assert "==> Take your hands off the handle" in text
    assert "[" in text and "#" in text and "%" in text          # the progress bar
    assert "written" in text


def test_a_prompt_holds_the_step_until_enter(tmp_path, monkeypatch, capsys):
    """The step waits at its instruction, cycle by cycle, for as long as the person takes:
    here Enter comes after 3000 cycles (3 s simulated, longer than the whole measurement of
    0.5 s at rest and 2 s of samples), the step polls exactly until then, draws no bar
    meanwhile, and measures and writes only after it. The terminal's Enter through a pipe,
    the firmware at the simulation's pace: no wall-clock time in the verdict."""
    import io
    import os
    import sys

    from control.calibration import CalibrationError
    enter_after = 3000
    read_fd, write_fd = os.pipe()
    bar = io.StringIO()
    monkeypatch.setattr(sys, "stderr", bar)          # where the live bar goes

    class Person(calibrate.TerminalOperator):
        unconfirmed = 0
        drawn_while_waiting = 0
        drawn = 0

        def confirmed(self) -> bool:
            if super().confirmed():
                return True
            self.unconfirmed += 1
            if self.unconfirmed == enter_after:
                os.write(write_fd, b"\n")            # the person presses Enter
            elif self.unconfirmed > enter_after + 100:
                raise CalibrationError("prompt", "Enter was not taken")
            return False

        def progress(self, fraction: float, reading: str) -> None:
            if self._waiting:
                self.drawn_while_waiting += 1
            else:
                self.drawn += 1
            super().progress(fraction, reading)

    prompts = io.StringIO()
    with os.fdopen(read_fd) as source:
        person = Person(auto=False, stream=prompts, source=source)
        person.bar = True                            # as on a terminal
        try:
            rc = calibrate.run_step(_args("ft-bias", tmp_path / "cal.toml", yes=False,
                                          sim_truth_seed=1), operator=person)
        finally:
            os.close(write_fd)
    assert rc == 0 and "written" in capsys.readouterr().out
    assert "==> Take your hands off the handle" in prompts.getvalue()
    assert "press Enter when ready" in prompts.getvalue()
    # the step waited for the Enter (polled until the line came, then went on) ...
    assert person.unconfirmed == enter_after
    # ... and measured only after it: progress (about 10 a second) only then, on the bar
    assert person.drawn_while_waiting == 0 and person.drawn >= 20
    assert "[" in bar.getvalue() and "#" in bar.getvalue() and "%" in bar.getvalue()
    assert store.load(tmp_path / "cal.toml").ft_bias is not None


# ------------------------------------------------------------------ review findings


def test_calibrate_runs_on_a_hardware_config_without_a_calibration_yet(tmp_path, capsys):
    """The hardware backends require a calibration to *run*; the tool that makes one must
    get as far as opening the devices (here: there is no CAN interface)."""
    config = tmp_path / "robot.toml"
    config.write_text('[firmware]\nscenario = "path"\nlock_file = "%s"\n[scenario]\n'
                      'backend = "can"\n[calibration]\nfile = "cal.toml"\n' % (tmp_path / "l"))
    assert cli_main(["calibrate", "ft-bias", "--yes", "--config", str(config)]) == 3  # no device: 3
    err = capsys.readouterr().err
    assert "cannot open CAN" in err and "calibration.file" not in err


def test_a_bad_encoders_run_keeps_the_good_file(tmp_path, monkeypatch, capsys):
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("encoders", path)) == 0
    before = path.read_bytes()
    people = [{"until_s": 1.0, "action": "off"},
              {"until_s": 7.0, "action": "walk", "speed_m_s": 0.5, "distance_m": 0.6},
              {"until_s": 8.0, "action": "hold"},
              {"until_s": 16.0, "action": "walk", "speed_m_s": 0.4, "heading_deg": 90.0,
               "distance_m": 1.5}, {"until_s": 120.0, "action": "hold"}]
    monkeypatch.setitem(calibrate.SIM_PEOPLE, "encoders", people)   # stopped at 0.6 of 1.0 m
    _fails_and_changes_nothing(_args("encoders", path), path, before, capsys,
                               "both wheels read -39.7%", "was the robot pushed exactly 1.00 m")


def test_brake_curve_needs_bias_and_pivot_zero_first(tmp_path, capsys):
    path = tmp_path / "cal.toml"
    assert cli_main(["calibrate", "brake-curve", "--yes", "--file", str(path)]) == 2
    assert "run ft-bias and pivot-zero first" in capsys.readouterr().err
    assert calibrate.run_step(_args("ft-bias", path)) == 0
    assert cli_main(["calibrate", "brake-curve", "--yes", "--file", str(path)]) == 2
    assert "run pivot-zero first" in capsys.readouterr().err


def test_an_unusable_fit_is_not_written(tmp_path, monkeypatch, capsys):
    import dataclasses

    import firmware_py.calibration as session_module
    path, before = _good_file(tmp_path, sim_truth_seed=3)
    real = session_module.fit_brake_curve

    def broken(*a, **kw):
        return dataclasses.replace(real(*a, **kw), residual_torque_nm=float("nan"))
    monkeypatch.setattr(session_module, "fit_brake_curve", broken)
    _fails_and_changes_nothing(_args("brake-curve", path, sim_truth_seed=3), path, before, capsys,
                               "result is not usable", "residual_torque_nm")


def test_a_relative_calibration_file_is_next_to_the_config(tmp_path, monkeypatch):
    folder = tmp_path / "etc"
    folder.mkdir()
    config = folder / "robot.toml"
    config.write_text('[firmware]\nscenario = "path"\n[calibration]\nfile = "cal.toml"\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert calibrate.run_step(_args("ft-bias", None, file=None, config=str(config))) == 0
    assert (folder / "cal.toml").exists() and not (elsewhere / "cal.toml").exists()
    from firmware_py.config import load_firmware_config
    assert load_firmware_config(str(config)).calibration_file == str(folder / "cal.toml")


@pytest.mark.parametrize("argv, needle", [
    (["verify", "--duration", "nan"], "--duration = nan: must be > 0 s"),
    (["encoders", "--distance", "-1"], "--distance = -1.0: must be 0.1–100 m"),
    (["ft-bias", "--file", "/proc/no/cal.toml"], "cannot create its folder"),
])
def test_bad_arguments_name_the_field(argv, needle, capsys):
    assert cli_main(["calibrate", *argv, "--yes"]) == 2
    assert needle in capsys.readouterr().err


def test_a_bad_calibration_table_in_the_config_names_the_field(tmp_path, capsys):
    config = tmp_path / "robot.toml"
    config.write_text('[firmware]\nscenario = "path"\n[calibration]\nfile = 5\n')
    assert cli_main(["calibrate", "ft-bias", "--yes", "--config", str(config)]) == 2
    assert "calibration.file = 5: must be a string" in capsys.readouterr().err


def test_commissioning_through_the_wire(tmp_path):
    """The same steps through the real drivers: the CAN node (24-bit counters) and the
    Bota sensor on a pty (`can-sim`)."""
    path = tmp_path / "cal.toml"
    for step in ("ft-bias", "pivot-zero"):
        assert calibrate.run_step(_args(step, path, backend="can-sim", sim_truth_seed=2)) == 0
    cal = store.load(path)
    truth = calibrate.random_truth(2, 2)
    assert all(abs(a - b) < 0.05
               for a, b in zip(cal.ft_bias[:3], truth["ft"]["bias"][:3], strict=True))
    pivot_truth = truth["encoders"]["pivot_zero_counts"]
    for got, true in zip(cal.pivot_zero_counts, pivot_truth, strict=True):
        assert abs(((got - true + 2 ** 23) % 2 ** 24) - 2 ** 23) * 360.0 / 10000 < 0.5


def test_a_table_beyond_the_amplifiers_current_fails_the_selftest(tmp_path):
    """A calibration made with 0.5 A amplifiers, run on a configuration limited to 0.4 A:
    the top of each table is out of reach, so the firmware will not start on it."""
    path, _ = _good_file(tmp_path, sim_truth_seed=6)
    assert calibrate.run_step(_args("brake-curve", path, sim_truth_seed=6)) == 0
    from firmware_py.firmware import Firmware, State
    from hal.registry import create_io
    doc = _firmware_doc(path)
    doc["sim"] = {"realtime": False, "amplifiers": {"max_current_a": 0.4}}
    config = parse_firmware(doc)
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    fw.run(duration_s=0.2)
    io.shutdown()
    assert fw.state is State.STOPPED
    assert "calibration table goes to 0.500 A, the amplifiers stop at 0.400 A" in fw.fault_reason


def test_ft_bias_records_the_sensor_and_the_firmware_checks_it(tmp_path, capsys):
    """`calibrate ft-bias` stores the serial number and firmware the sensor reported; the
    firmware refuses to start on another sensor's bias (self-test FAULT naming both), and
    measuring the bias anew on the new sensor is what takes it into use."""
    import dataclasses

    from control.calibration_file import format_calibration, parse_calibration
    from firmware_py.firmware import State
    from hal.sim.backend import SimForceTorqueSensor
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("ft-bias", path)) == 0
    _, serial, firmware = SimForceTorqueSensor.IDENTITY
    assert f"S/N {serial} firmware {firmware}" in capsys.readouterr().out
    cal = store.load(path)
    assert (cal.ft_sensor_serial, cal.ft_sensor_firmware) == (serial, firmware)
    assert parse_calibration(format_calibration(cal)) == cal

    start = _boot
    fw = start(path)
    assert fw.fault_reason is None
    other = tmp_path / "other.toml"
    other.write_text(format_calibration(dataclasses.replace(cal, ft_sensor_serial="777")))
    fw = start(other)
    assert fw.state is State.STOPPED and fw.transitions[1][2] == "FAULT"
    assert "this sensor is S/N 0, firmware sim" in fw.fault_reason
    assert "measured on S/N 777" in fw.fault_reason and "calibrate ft-bias" in fw.fault_reason
    # ft-bias itself runs on the other file and records the sensor in use
    assert calibrate.run_step(_args("ft-bias", other)) == 0
    assert store.load(other).ft_sensor_serial == serial
    assert start(other).fault_reason is None


def test_a_bias_the_sensor_does_not_read_is_refused_and_measured_anew(tmp_path):
    """A calibration whose F/T bias is 30 N off (issue #23): with no hand on the grip the
    firmware's self-test refuses it, naming the bias; ``calibrate ft-bias`` still runs on
    that file (the bias it replaces is not checked) and the new bias is taken."""
    import dataclasses

    from control.calibration_file import format_calibration
    from firmware_py.firmware import State
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("ft-bias", path)) == 0
    cal = store.load(path)
    off = list(cal.ft_bias)
    off[0] += 30.0
    path.write_text(format_calibration(dataclasses.replace(cal, ft_bias=tuple(off))))

    def start():
        return _boot(path, person={"let_go_s": 0.0})   # nobody at the handle: grip open
    fw = start()
    assert fw.state is State.STOPPED and fw.transitions[1][2] == "FAULT"
    assert "calibration's F/T bias" in fw.fault_reason
    assert calibrate.run_step(_args("ft-bias", path)) == 0
    assert abs(store.load(path).ft_bias[0] - cal.ft_bias[0]) < 0.1
    assert start().fault_reason is None


def test_a_bias_that_names_no_sensor_is_refused_on_the_robot(tmp_path):
    """A calibration written before sensors were recorded: a warning on the simulated
    robot, a self-test FAULT on hardware (there the bias may be another sensor's)."""
    import dataclasses

    from control.calibration_file import format_calibration
    from firmware_py.firmware import Firmware
    from hal.registry import create_io
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("ft-bias", path)) == 0
    anonymous = dataclasses.replace(store.load(path), ft_sensor_serial="",
                                    ft_sensor_firmware="")
    path.write_text(format_calibration(anonymous))
    for hardware in (False, True):
        config = parse_firmware({**_firmware_doc(path), "sim": {"realtime": False}}, "test")
        io = create_io(config.scenario.backend, config.scenario.params,
                       config.scenario.backend_options)
        if hardware:
            io.truth = None                  # what a hardware backend's RobotIO says
        fw = Firmware(config, io, telemetry=False)
        try:
            fw.run(duration_s=0.2)
        finally:
            io.shutdown()
        if hardware:
            assert fw.fault_reason and "names no sensor" in fw.fault_reason
        else:
            assert fw.fault_reason is None


def test_a_sensor_swapped_while_held_is_refused_at_the_reset(tmp_path):
    """The F/T sensor goes quiet (a FAULT), is swapped for another at its connector while
    the robot holds, and the person resets: the reset configures the sensor again, reads the
    new identity, and refuses the old sensor's bias (can-sim: the Bota identity on a pty)."""
    from firmware_py.firmware import Firmware, State
    from hal.registry import create_io
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("ft-bias", path, backend="can-sim")) == 0
    config = parse_firmware({**_firmware_doc(path), "scenario": {"backend": "can-sim"},
                             "sim": {"realtime": False,
                                     "serial": {"faults": {"frozen": [[0.3, 0.4]]}}}}, "test")
    io = create_io(config.scenario.backend, config.scenario.params,
                   config.scenario.backend_options)
    sensor, _ = io.truth.serial
    fw = Firmware(config, io, telemetry=False)
    marks = {}

    def hook(f):
        if f.state is State.FAULT and "swap" not in marks:
            marks["swap"] = True
            sensor.SERIAL_NUMBER = 9999          # another sensor on the same port
        if f.clock.now() > 0.6 and "reset" not in marks:
            marks["reset"] = True
            f.request_reset()
    try:
        fw.run(duration_s=0.9, on_cycle=hook)
    finally:
        io.shutdown()
    assert marks.get("reset") and fw.state is State.STOPPED
    assert fw.fault_reason and "reset failed" in fw.fault_reason
    assert "this sensor is S/N 9999" in fw.fault_reason


def _read_until(proc, needle: bytes, timeout_s: float = 60.0) -> bytes:
    """What ``proc`` wrote on its stdout up to and with ``needle`` (less if it ended first,
    or nothing came for ``timeout_s``): waiting for its output, not for a time."""
    import os
    import select
    seen = b""
    fd = proc.stdout.fileno()
    while needle not in seen:
        ready, _, _ = select.select([fd], [], [], timeout_s)
        chunk = os.read(fd, 4096) if ready else b""
        if not chunk:
            break
        seen += chunk
    return seen


def test_the_temp_file_goes_on_every_exit_path(tmp_path, monkeypatch):
    """The calibration is written to a mkstemp file in the target's folder, then renamed;
    an error (here the fsync) or an interrupt while writing leaves no temp file behind and
    the old file as it was; a SIGTERM to `calibrate` does not either."""
    import os
    import signal
    import subprocess
    import sys
    path = tmp_path / "cal.toml"
    assert calibrate.run_step(_args("ft-bias", path)) == 0
    before = path.read_bytes()
    cal = store.load(path)
    for error in (OSError(28, "No space left on device"), KeyboardInterrupt()):
        def fail(fd, error=error):
            raise error
        monkeypatch.setattr(os, "fsync", fail)
        with pytest.raises(type(error)):
            store.save(path, cal)
        monkeypatch.undo()
        assert path.read_bytes() == before
        assert [p.name for p in tmp_path.iterdir()] == ["cal.toml"]
    root = Path(__file__).resolve().parents[1]
    # a SIGTERM at each stage of a run, each taken when the tool reports it (never after a
    # guessed time): while it starts (before or during its imports), while it measures (its
    # first instruction printed), and as it writes (the result printed, the file next)
    for stage in (None, b"==> Take your hands off", b"ft-bias: ["):
        proc = subprocess.Popen([sys.executable, "-u", "-m", "tools.cli", "calibrate",
                                 "ft-bias", "--yes", "--file", str(path)], cwd=root,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        out = _read_until(proc, stage) if stage is not None else b""
        proc.send_signal(signal.SIGTERM)
        rest, err = proc.communicate(timeout=60)
        assert b"Traceback" not in err, err
        assert stage is None or stage in out, out + rest
        assert sorted(p.name for p in tmp_path.iterdir()) == ["cal.toml"]
        store.load(path)                                  # intact, old or new
