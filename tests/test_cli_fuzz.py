"""Every subcommand against bad command lines and bad files: no traceback, no hang. Each
case runs in-process (``tools.cli.main``) under an alarm (HANG_S); it must return (exit 2 for bad
input, or another code the command documents) or exit through argparse (``SystemExit``),
print no traceback, and any ``--json`` output must be valid JSON (no NaN)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import signal
from pathlib import Path

from tools.cli import main

ROOT = Path(__file__).resolve().parents[1]


class Hang(Exception):
    pass


def _bad_files(tmp: Path) -> dict[str, str]:
    """Paths that are not a usable file, each made once."""
    files = {}
    d = tmp / "a_directory"
    d.mkdir()
    files["directory"] = str(d)
    fifo = tmp / "a_fifo"
    os.mkfifo(fifo)
    files["fifo"] = str(fifo)
    files["dev_zero"] = "/dev/zero"
    files["dev_null"] = "/dev/null"
    loop = tmp / "loop"
    loop.symlink_to(tmp / "loop")
    files["link_loop"] = str(loop)
    files["missing"] = str(tmp / "missing.toml")
    for name, data in {
        "non_utf8": b"\xff\xfe\x00[robot]\n",
        "binary": bytes(range(256)) * 4,
        "nested": b"a = " + b"[" * 5000 + b"]" * 5000 + b"\n",
        "nested_tables": b"a = " + b"{b = " * 3000 + b"1" + b"}" * 3000 + b"\n",
        "syntax": b"[robot\nmass_kg = 3\n",
        "empty": b"",
        "huge": b"# " + b"x" * (2 << 20) + b"\n",
        "wrong_types": b'[robot]\nmass_kg = "heavy"\nwheel_radius_m = [1]\n',
        "nan_values": b"[robot]\nmass_kg = nan\nwheel_radius_m = inf\n",
        "unknown_tables": b"[firmware]\nscenario = \"path\"\n[nonsense]\nx = 1\n",
        "bad_firmware": b"[firmware]\nscenario = 42\n",
        "bad_scenario_ref": b"[firmware]\nscenario = \"/dev/zero\"\n",
        "telemetry_huge": b"[firmware]\nscenario = \"path\"\n[telemetry]\ncapacity = 20000000\n",
        "ft_rate": b"[firmware]\nscenario = \"path\"\n[sim.ft]\nrate_hz = 1e9\n",
        "physics_step": b"[firmware]\nscenario = \"path\"\n[sim]\nphysics_step_s = 1e-12\n",
        "hardware_no_cal": b"[firmware]\nscenario = \"path\"\n[scenario]\nbackend = \"can\"\n",
        "calibration_bad": b"[calibration]\nversion = 2\n[integrity]\nchecksum = \"x\"\n",
        "deep_keys": b"[" + b".".join(b"k%d" % i for i in range(2000)) + b"]\nx = 1\n",
        "long_string": b'a = "' + b"y" * 100000 + b'"\n',
    }.items():
        p = tmp / f"{name}.toml"
        p.write_bytes(data)
        files[name] = str(p)
    # planted MCAP logs for `plot`: not MCAP, cut short, a /cycle channel without columns
    # or with the wrong row size, a segment that is a FIFO
    from firmware_py.mcap_writer import MAGIC, McapWriter

    def mcap(metadata: dict, rows: list[bytes]) -> bytes:
        buf = io.BytesIO()
        w = McapWriter(buf)
        w.start()
        schema = w.register_schema("casterbrake/msg/Cycle", "ros2msg", b"float64 t_s\n")
        channel = w.register_channel("/cycle", "cdr", schema, metadata)
        for k, row in enumerate(rows):
            w.add_message(channel, k, row)
        w.finish()
        return buf.getvalue()
    good_row = b"\x00\x01\x00\x00" + b"\x00" * 8
    for name, data in {
            "mcap_junk": b"hello" * 100, "mcap_magic_only": MAGIC,
            "mcap_magic_junk": MAGIC + b"\x01" + b"\xff" * 8 + b"x" * 64,
            "mcap_no_columns": mcap({}, [good_row]),
            "mcap_columns_int": mcap({"columns": "5"}, [good_row]),
            "mcap_columns_deep": mcap({"columns": "[" * 20000 + "]" * 20000}, [good_row]),
            "mcap_wrong_size": mcap({"columns": '["t_s"]'}, [good_row + b"\x00"]),
            "mcap_empty": mcap({"columns": '["t_s"]'}, []),
            "mcap_cut": mcap({"columns": '["t_s"]'}, [good_row] * 50)[:300]}.items():
        p = tmp / f"{name}.mcap"
        p.write_bytes(data)
        files[name] = str(p)
    run = tmp / "fifo_segment"
    run.mkdir()
    os.mkfifo(run / "casterbrake-0000.mcap")
    files["fifo_segment"] = str(run)
    unreadable = tmp / "unreadable.toml"
    unreadable.write_text("[robot]\n")
    unreadable.chmod(0)
    files["unreadable"] = str(unreadable)
    return files


def _cases(tmp: Path) -> list[list[str]]:
    files = _bad_files(tmp)
    cases: list[list[str]] = []
    for f in files.values():
        cases += [
            ["params", f], ["params", f, "--json"],
            ["allocate", "--config", f, "--pivot-deg", "0", "0", "--rate", "1", "1",
             "--force", "1", "--moment", "0"],
            ["sim", "--config", f, "--no-figures"], ["sim", "--scenario", f, "--no-figures"],
            ["run", "--config", f, "--duration", "0.1", "--no-realtime", "--quiet"],
            ["calibrate", "show", "--file", f],
            ["calibrate", "ft-bias", "--yes", "--config", f, "--file", str(tmp / "c.toml")],
            ["calibrate", "verify", "--file", f],
            ["plot", f], ["reset", "--lock", f], ["decode", f],
            ["decode", str(tmp / "rec.log"), "--dbc", f, "--out", str(tmp / "d.mcap")],
            ["bridge", "--config", f, "--duration", "0.1", "--no-zenoh", "--no-foxglove"],
        ]
    # the runs below step the simulated robot in simulated time: a real-time loop's verdict
    # (and its sleeps) would be the machine's, not the command line's
    simtime = tmp / "simulated-time.toml"
    simtime.write_text('[firmware]\nscenario = "path"\n[sim]\nrealtime = false\n')
    numbers = ["nan", "inf", "-inf", "1e308", "-1e308", "abc", "", "1e-320", "0x10"]
    for n in numbers:
        cases += [
            ["allocate", "--pivot-deg", n, "0", "--rate", "1", "1", "--force", "1",
             "--moment", "0", "--json"],
            ["allocate", "--pivot-deg", "0", "0", "--rate", n, "1", "--force", "1",
             "--moment", "0", "--json"],
            ["allocate", "--pivot-deg", "0", "0", "--rate", "1", "1", "--force", n,
             "--moment", "0", "--json"],
            ["allocate", "--pivot-deg", "0", "0", "--rate", "1", "1", "--force", "1",
             "--moment", n],
            ["allocate", "--pivot-deg", "0", "0", "--rate", "1", "1", "--force", "1",
             "--moment", "0", "--regularisation", n],
            ["run", "--config", str(simtime), "--duration", n, "--no-realtime", "--quiet"],
            ["sim", "--seed", n, "--no-figures"],
            ["calibrate", "encoders", "--yes", "--distance", n, "--file", str(tmp / "c.toml")],
            ["calibrate", "brake-curve", "--yes", "--levels", n, "--file", str(tmp / "c.toml")],
            ["reset", "--pid", n],
        ]
    sets = ["sim.ft.rate_hz=1e9", "sim.ft.rate_hz=0", "sim.physics_step_s=1e-12",
            "scenario.backend=can", "scenario.backend=sysfs", "scenario.backend=nope",
            "telemetry.capacity=20000000", "scenario.duration_s=1e308", "scenario.duration_s=nan",
            "controller.rate_window=0", "nonsense", "=", "a.b.c.d.e=1", "robot.mass_kg=-1",
            "robot.mass_kg=[", "sim.seed=1e400", "world.obstacles=[[1,2]]",
            "controller.path.kp_n_per_m=inf", "sim.faults.stall=[[0, 1e9]]",
            "sim.faults.encoder_glitches=[[0, 9, 1]]", "sim.person.max_force_n=1e300",
            "loop.rate_hz=1e9", "sim.encoders.max_age_s=1e308", "safety.safe_current_a=0"]
    for s in sets:
        cases += [["sim", "--set", s, "--no-figures"]]
    outputs = ["/proc/version", "/proc/self/nope/x", str(tmp / "a_directory"), "/dev/full",
               str(tmp / "a_fifo")]
    for o in outputs:
        cases += [["run", "--config", str(simtime), "--duration", "0.05", "--no-realtime",
                   "--quiet", "--summary", o],
                  ["run", "--config", str(simtime), "--duration", "0.05", "--no-realtime",
                   "--quiet", "--telemetry", o],
                  *([] if o.endswith("a_directory") else [["sim", "--out", o, "--no-figures"]]),
                  ["calibrate", "ft-bias", "--yes", "--file", o],
                  ["plot", str(tmp / "a_directory"), "--out", o]]
    # valid, at the edges: the JSON must still be JSON (a singular layout, a standstill)
    for a, b in (("90", "90"), ("90", "-90"), ("0", "180"), ("45", "45"), ("0", "0")):
        for rates in (("0", "0"), ("1", "-1"), ("1e-9", "0")):
            cases.append(["allocate", "--pivot-deg", a, b, "--rate", *rates, "--force", "1",
                          "--moment", "0", "--json"])
    cases.append(["params", "--json"])
    cases += [[], ["nope"], ["--version", "x"], ["params", "--json", "--json", "x", "y"],
              ["calibrate"], ["calibrate", "nope"],
              ["run", "--backend", "vcan", "--duration", "0.1"], ["reset", "--pid", "1"],
              ["reset", "--pid", "-5"], ["reset", "--pid", str(2 ** 70)],
              ["bridge", "--port", "70000", "--socket", "x"], ["bridge", "--retry", "nan"],
              ["bridge", "--socket", "x", "--robot-id", "a/b", "--no-zenoh"],
              ["bridge", "--socket", str(tmp / "none.sock"), "--duration", "0.1",
               "--no-zenoh", "--no-foxglove"],
              ["fleet", "--once", "--timeout", "nan"], ["fleet", "--once", "--expect", "-1"],
              ["fleet", "--once", "--zenoh-connect", "bogus"],
              ["fleet", "--once", "--zenoh-config", str(tmp / "a_directory")],
              ["decode", str(tmp / "a_directory")], ["decode", "/dev/zero"]]
    return cases


# a command still running after this long is hung (a FIFO that never opens, /dev/zero read
# to the end): each answers in milliseconds on an idle machine, and a loaded one must not
# turn a slow answer into a "hang", so the bound is generous; a real hang costs it once
HANG_S = 30.0


def _run(argv: list[str]) -> tuple[int | str, str, str]:
    out, err = io.StringIO(), io.StringIO()
    handlers = {s: signal.getsignal(s) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)}

    def alarm(signum, frame):
        raise Hang
    signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, HANG_S)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code: int | str = main(argv)
            except SystemExit as exc:       # argparse's usage errors
                code = exc.code if isinstance(exc.code, int) else 2
            except Hang:
                code = "hang"
            except BaseException as exc:    # noqa: BLE001 - what a traceback would be
                code = f"traceback: {type(exc).__name__}: {exc}"
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        for s, h in handlers.items():
            signal.signal(s, h)
    return code, out.getvalue(), err.getvalue()


def test_every_subcommand_refuses_bad_input_without_a_traceback_or_a_hang(
        tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                  # (anything a command writes stays here)
    # the limit is for hangs, not for matplotlib's first import inside `plot` (over 2 s on a
    # loaded machine once): import it before the clock runs
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401
    cases = _cases(tmp_path)
    assert len(cases) >= 300
    failures = []
    for argv in cases:
        code, out, err = _run(argv)
        # 0 (a valid edge case), 2 (bad input) or 3 (a device could not be had); an exit 1
        # would be an error swallowed somewhere
        if code not in (0, 2, 3) or "Traceback" in err:
            failures.append((argv, code, err[-300:]))
            continue
        if "--json" in argv and code == 0:
            try:
                json.loads(out, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
            except ValueError as exc:
                failures.append((argv, "invalid JSON", str(exc)))
    assert not failures, f"{len(failures)} of {len(cases)}:\n" + "\n".join(
        f"{a}: {c} {e}" for a, c, e in failures[:40])


def test_json_output_has_no_nan():
    from firmware_py import jsonsafe
    text = jsonsafe.dumps({"a": math.nan, "b": [math.inf, 1.0], "c": {"d": -math.inf}})
    assert json.loads(text) == {"a": None, "b": [None, 1.0], "c": {"d": None}}
