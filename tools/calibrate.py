"""``casterbrake calibrate``: commission a robot — measure what the controller must know and
write it to the calibration file the firmware reads.

Steps (run them in this order on a new robot)::

    ft-bias      hands off: the F/T sensor's offsets (rejected if the handle is touched)
    encoders     push a measured distance, then turn: directions and counts per revolution
    pivot-zero   push straight about a metre: each pivot encoder's count at φ = 0
    brake-lag    walk at a steady pace while each brake gets current steps: its torque lag
    brake-curve  walk at a steady pace while each brake's current steps up and down
    show         print the calibration file and check it
    verify       a short path-following run with the calibration, reporting tracking error

Each step tells the person what to do, shows a live reading and a progress bar, and only
writes the file (atomically) if the whole step succeeded: a failed or aborted run leaves
the previous file as it was. ``--yes`` (or no terminal) runs without waiting for Enter.

On the simulated backends the person is simulated too: each step comes with a scripted
commissioning person (``SIM_PEOPLE``), and ``--sim-truth-seed N`` draws random true
parameters (F/T bias, pivot zeros, brake gains, residual torques, hysteresis, lag) so the run
can be checked against the truth, which is printed at the end.
"""

from __future__ import annotations

import copy
import dataclasses
import datetime
import math
import random
import sys
from pathlib import Path

from control.calibration import CalibrationError
from control.calibration_file import BrakeCalibration, format_calibration, parse_calibration
from control.config import ConfigError, Table
from firmware_py import calibration_store as store
from firmware_py.calibration import (
    LAG_SPREAD,
    CalibrationSession,
    SessionSettings,
    fit_lags,
    run_procedure,
)
from firmware_py.config import (
    BRAKE_LAG_MARGIN,
    SHIPPED_CONFIGS,
    apply_calibration,
    calibration_path,
    config_dir,
    parse_firmware,
    planned_brake_lag_s,
    read_document,
)
from firmware_py.instance_lock import open_robot
from hal.errors import HalError
from hal.interfaces import SimTruth
from hal.registry import DEFAULT_BACKEND, backend_spec

STEPS = ("ft-bias", "encoders", "pivot-zero", "brake-lag", "brake-curve", "show", "verify")
DEFAULT_FILE = "out/calibration.toml"
# above this scatter of the brake points about their line (N·m), the 3 % gain target is at
# risk with 6 levels (a per-level noise of 0.01 N·m misses it in 7 % of sweeps)
NOISY_FIT_NM = 0.01


def _walk(until, speed, **kw):
    return {"until_s": until, "action": "walk", "speed_m_s": speed, **kw}


# The simulated commissioning person for each step: what a person following the prompts
# does, on a timeline long enough for the step (the procedures wait for the robot, so the
# timing need not match exactly).
SIM_PEOPLE = {
    "ft-bias": [{"until_s": 60.0, "action": "off"}],
    "pivot-zero": [{"until_s": 1.0, "action": "off"}, _walk(8.0, 0.5, distance_m=1.2),
                   {"until_s": 60.0, "action": "hold"}],
    "encoders": [{"until_s": 1.0, "action": "off"}, _walk(7.0, 0.5, distance_m=1.0),
                 {"until_s": 8.0, "action": "hold"},
                 _walk(16.0, 0.4, heading_deg=90.0, distance_m=1.5),
                 {"until_s": 120.0, "action": "hold"}],
    "brake-curve": [{"until_s": 1.0, "action": "off"}, _walk(4.5, 0.3), _walk(8.0, 0.6),
                    _walk(120.0, 0.4)],
    "brake-lag": [{"until_s": 1.0, "action": "off"}, _walk(120.0, 0.5)],
    "verify": None,                     # the scenario's own person (the path follower)
}


def random_truth(seed: int, caster_count: int) -> dict:
    """Randomised true parameters for the simulated robot (``[sim]`` options)."""
    rng = random.Random(seed)
    n = caster_count
    return {
        "ft": {"bias": [rng.uniform(-5.0, 5.0) for _ in range(3)]
               + [rng.uniform(-0.3, 0.3) for _ in range(3)]},
        "encoders": {"pivot_zero_counts": [rng.randrange(-3000, 3000) for _ in range(n)]},
        "brakes": {"gain_scale": [rng.uniform(0.85, 1.15) for _ in range(n)],
                   "residual_torque_nm": [rng.uniform(0.02, 0.10) for _ in range(n)],
                   "hysteresis_nm": [rng.uniform(0.0, 0.10) for _ in range(n)],
                   # (drawn last: the values above are what they were before it)
                   "torque_lag_s": [rng.uniform(0.03, 0.3) for _ in range(n)]},
    }


class TerminalOperator:
    """Prompts on stdout, a live progress bar on stderr; waits for Enter unless ``auto``."""

    def __init__(self, auto: bool, stream=None, source=None) -> None:
        self.auto = auto
        self.out = stream or sys.stdout
        self.source = source or sys.stdin
        self.bar = sys.stderr.isatty()
        self._drawn = False
        self._waiting = False

    def instruct(self, text: str) -> None:
        self._clear()
        print(f"==> {text}", file=self.out, flush=True)
        if not self.auto:
            print("    press Enter when ready ", end="", file=self.out, flush=True)
            self._waiting = True

    def confirmed(self) -> bool:
        """Enter pressed? Polled once a cycle, never blocking (the loop keeps running)."""
        if not self._waiting:
            return True
        import select
        ready, _, _ = select.select([self.source], [], [], 0.0)
        if not ready:
            return False
        if not self.source.readline():
            raise CalibrationError("prompt", "the terminal closed before Enter was pressed: "
                                             "calibration aborted")
        self._waiting = False
        return True

    def progress(self, fraction: float, reading: str) -> None:
        if not self.bar or self._waiting:
            return
        filled = int(round(20 * fraction))
        bar = f"[{'#' * filled}{'.' * (20 - filled)}]"
        sys.stderr.write(f"\r    {bar} {fraction:4.0%} {reading}"[:160]
                         + "\x1b[K")
        sys.stderr.flush()
        self._drawn = True

    def _clear(self) -> None:
        if self._drawn:
            sys.stderr.write("\r\x1b[K")
            self._drawn = False


def add_arguments(p) -> None:
    p.add_argument("step", choices=STEPS, help="what to calibrate (the steps are listed below)")
    p.add_argument("--config", default=None,
                   help="firmware config TOML (default: the shipped paper robot on the sim)")
    p.add_argument("--backend", default=None, help="backend name (overrides the config)")
    p.add_argument("--file", default=None,
                   help=f"calibration file (default: the config's [calibration] file, else "
                        f"{DEFAULT_FILE})")
    p.add_argument("--yes", action="store_true", help="do not wait for Enter at each prompt")
    p.add_argument("--replace", action="store_true",
                   help="start a new file even if the existing one is corrupt or another robot's")
    p.add_argument("--distance", type=float, default=1.0,
                   help="encoders: the measured distance between the two floor marks (m)")
    p.add_argument("--levels", type=int, default=6,
                   help="brake-curve: current levels from 0 A to the maximum (≥ 4)")
    p.add_argument("--average", type=float, default=0.5,
                   help="brake-curve: seconds of steady walking averaged per current level")
    p.add_argument("--repeats", type=int, default=2,
                   help="brake-lag: current steps per brake (1–10)")
    p.add_argument("--duration", type=float, default=10.0, help="verify: run length (s)")
    p.add_argument("--max-rms", type=float, default=0.05,
                   help="verify: the lateral RMS error (m, the controller's estimate) it passes at")
    p.add_argument("--sim-truth-seed", type=int, default=None,
                   help="simulated backends: draw random true parameters with this seed")
    p.add_argument("--realtime", action="store_true",
                   help="simulated backends: run in real time (default: as fast as it goes)")


def _document(args):
    document, source = read_document(args.config or "robot", SHIPPED_CONFIGS, "configs",
                                     "--config")
    document = copy.deepcopy(document)
    if args.backend:
        document.setdefault("scenario", {})["backend"] = args.backend
    # the file this tool writes: --file (relative to here), else the config's [calibration]
    # file, resolved as the firmware resolves it; the config is read without it (there may
    # be none yet, and the hardware backends would otherwise insist on one)
    t = Table(document.pop("calibration", {}), "calibration", source="config")
    file = t.string("file", "")
    t.boolean("required", True)
    t.done()
    document["calibration"] = {"required": False}
    if args.file:
        path = Path(args.file)
    elif file:
        path = calibration_path(file, config_dir(source))
    else:
        path = Path(DEFAULT_FILE)
    return document, source, path


def _sim_options(document, step: str, args) -> None:
    """Set the simulated person for the step (and random truth) in the document's [sim]."""
    sim = document.setdefault("sim", {})
    sim["realtime"] = bool(args.realtime)
    if args.sim_truth_seed is not None:
        n = 2
        for key, values in random_truth(args.sim_truth_seed, n).items():
            sim.setdefault(key, {}).update(values)
        sim.setdefault("seed", args.sim_truth_seed)          # and its own sensor noise
        rng = random.Random(args.sim_truth_seed + 1000)
        sim["start_pivot_deg"] = [rng.uniform(-90.0, 90.0) for _ in range(n)]
    else:
        sim.setdefault("encoders", {}).setdefault("pivot_zero_counts", [0, 0])
    if step == "encoders":
        sim["start_pivot_deg"] = [0.0, 0.0]     # the prompt: casters trailing at the start
    people = SIM_PEOPLE.get(step)
    if people is not None:
        sim["person"] = {"behaviour": "script", "max_force_n": 150.0, "max_moment_nm": 20.0,
                         "phases": people}


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat()


def _fmt(values, digits=3) -> str:
    return "[" + ", ".join(f"{v:.{digits}f}" for v in values) + "]"


def _show(path: str) -> int:
    cal = store.load(path)
    print(f"{path}: robot {cal.robot_id!r}, {cal.caster_count} casters, created {cal.created}, "
          f"updated {cal.updated}; checksum OK"
          + (f" (migrated from version {cal.migrated_from})" if cal.migrated_from else ""))
    if cal.ft_bias is not None:
        print(f"  ft-bias ({cal.ft_bias_date}): {_fmt(cal.ft_bias, 4)} (N, N·m)" + (
            f", sensor S/N {cal.ft_sensor_serial} firmware {cal.ft_sensor_firmware}"
            if cal.ft_sensor_serial else ", sensor not recorded"))
    if cal.encoders is not None:
        e = cal.encoders
        print(f"  encoders ({e['date']}): {'passed' if e['passed'] else 'FAILED'}; wheel "
              f"counts/rev {_fmt(e['wheel_counts_per_rev'], 0)}, directions "
              f"{list(e['wheel_direction'])} / pivots {list(e['pivot_direction'])}")
    if cal.pivot_zero_counts is not None:
        print(f"  pivot-zero ({cal.pivot_zero_date}): counts {list(cal.pivot_zero_counts)}")
    for k, b in enumerate(cal.brakes or ()):
        print(f"  brake {k} ({b.date}): residual {b.residual_torque_nm:.4f} N·m, gain "
              f"{b.gain_nm_per_a:.4f} N·m/A, hysteresis {b.hysteresis_nm:.4f} N·m; table "
              f"{_fmt(b.current_a, 2)} A → {_fmt(b.torque_nm)} N·m")
    if cal.brake_lag_s is not None:
        print(f"  brake-lag ({cal.brake_lag_date}): {_fmt(cal.brake_lag_s)} s (the stop rule "
              f"plans with {planned_brake_lag_s(cal.brake_lag_s):.3f} s)")
    missing = cal.missing()
    if missing:
        print(f"  not calibrated yet: {', '.join(missing)}")
    return 0


def _verify(args, document, source, path) -> int:
    if not (args.duration > 0 and math.isfinite(args.duration)):
        raise ConfigError("--duration", args.duration, "must be > 0 s", source="calibrate")
    if not (args.max_rms > 0 and math.isfinite(args.max_rms)):
        raise ConfigError("--max-rms", args.max_rms, "must be > 0 m", source="calibrate")
    document = copy.deepcopy(document)
    document["calibration"] = {"file": str(path), "required": True}
    document.setdefault("telemetry", {})["enabled"] = False
    config = parse_firmware(document, source)
    from firmware_py.controller import Mode
    from firmware_py.firmware import Firmware, State
    from firmware_py.simulation import true_lateral_error_m
    sc = config.scenario
    if sc.controller.law != "path":
        raise ConfigError("scenario.law", sc.controller.law,
                          "verify follows the path law: use a path scenario config",
                          source="calibrate")
    io = open_robot(config, "casterbrake calibrate verify")
    fw = Firmware(config, io)
    errors, truth = [], []
    world = io.truth

    def hook(f):
        if f.state is State.RUNNING and f.controller.report.mode is Mode.RUNNING:
            errors.append(f.controller.report.lateral_error_m)
            if world is not None:
                truth.append(true_lateral_error_m(world.true_point_p(), sc.controller.path))
    try:
        fw.run(duration_s=args.duration, on_cycle=hook)
    finally:
        io.shutdown()
    if fw.fault_reason or not errors:
        print(f"verify: FAILED: {fw.fault_reason or 'the controller never ran'}")
        return 1
    rms = math.sqrt(sum(e * e for e in errors) / len(errors))
    print(f"verify: {len(errors)} cycles following the path with {path}: lateral error "
          f"(estimate) RMS {rms * 100:.1f} cm, max {max(abs(e) for e in errors) * 100:.1f} cm")
    if truth:
        t_rms = math.sqrt(sum(e * e for e in truth) / len(truth))
        print(f"  simulated truth: RMS {t_rms * 100:.1f} cm, max "
              f"{max(abs(e) for e in truth) * 100:.1f} cm")
    if rms > args.max_rms:
        print(f"verify: FAILED: RMS {rms * 100:.1f} cm above {args.max_rms * 100:.1f} cm")
        return 1
    print(f"verify: passed (≤ {args.max_rms * 100:.1f} cm)")
    return 0


def run_step(args, operator=None) -> int:
    document, source, path = _document(args)
    if args.step == "show":
        return _show(path)
    backend = backend_spec(document.get("scenario", {}).get("backend") or DEFAULT_BACKEND,
                           "scenario.backend")
    if not backend.drives_hardware:
        # a simulated robot: the person (and the truth) of the step are simulated too
        _sim_options(document, args.step, args)
    if args.step == "verify":
        return _verify(args, document, source, path)
    if args.step == "brake-lag" and not (1 <= args.repeats <= 10):
        raise ConfigError("--repeats", args.repeats, "must be 1–10", source="calibrate")
    if args.step == "brake-curve" and args.levels < 4:
        raise ConfigError("--levels", args.levels, "must be ≥ 4", source="calibrate")
    average = getattr(args, "average", 0.5)
    if args.step == "brake-curve" and not (0.05 <= average <= 10.0):
        raise ConfigError("--average", average, "must be 0.05–10 s", source="calibrate")
    if args.step == "encoders" and not (0.1 <= args.distance <= 100.0):
        raise ConfigError("--distance", args.distance, "must be 0.1–100 m (the marks the "
                                                       "robot is pushed between)",
                          source="calibrate")
    config = parse_firmware(document, source)
    sc = config.scenario
    params = sc.params
    n = params.caster_count
    if n != 2:
        raise ConfigError("robot.caster_pivots_m", n,
                          "the calibration procedures are written for two casters",
                          source="calibrate")
    # corrupt or another robot's → a clear error before anything runs
    existing = store.existing(path, params.name, n, args.replace)
    store.check_writable(path)                         # before the person does the work
    if args.step == "brake-curve":
        # the brake torques are read through the F/T bias and the casters' angles
        missing = [name for name, value in (
            ("ft-bias", existing and existing.ft_bias),
            ("pivot-zero", existing and existing.pivot_zero_counts)) if not value]
        if missing:
            raise ConfigError("step", "brake-curve",
                              f"run {' and '.join(missing)} first: the brake torques "
                              "are measured through them (" + (
                                  f"{path} has no such sections" if existing else
                                  "--replace: the existing file is not read"
                                  if args.replace and Path(path).exists() else
                                  f"{path} has not been written") + ")", source="calibrate")
    elif args.step in ("ft-bias", "pivot-zero") and existing and existing.brakes:
        print(f"note: the brake curves in {path} were measured with the previous "
              f"{args.step}; run brake-curve again afterwards")
    if existing is not None:
        # the bias and zeros in use: the HAL applies them (the steps read raw values where
        # they measure them anew)
        config = dataclasses.replace(config, scenario=apply_calibration(sc, existing))
    operator = operator or TerminalOperator(args.yes or not sys.stdin.isatty())
    io = open_robot(config, f"casterbrake calibrate {args.step}")
    date = _now()
    try:
        from firmware_py.firmware import Firmware
        # (measuring the bias anew is how a new sensor is taken into use)
        firmware = Firmware(config, io, telemetry=False,
                            check_ft_identity=args.step != "ft-bias")
        enc = io.encoders
        settings = SessionSettings(
            handle_m=sc.controller.handle_m, limits=io.brakes.limits,
            wheel_counts_per_rev=enc.wheel_counts_per_rev,
            pivot_counts_per_rev=enc.pivot_counts_per_rev,
            counter_modulus=enc.counter_modulus, rate_hz=config.loop.rate_hz)
        session = CalibrationSession(params, settings, operator)

        def run(procedure):
            return run_procedure(firmware, session, procedure, args.step)
        if args.step == "ft-bias":
            r = run(session.measure_ft_bias())
            sections = dict(ft_bias=r.bias, ft_bias_std=r.std, ft_bias_date=date)
            identity = io.ft_sensor.identity
            if identity is not None:
                sections.update(ft_sensor_serial=identity[1], ft_sensor_firmware=identity[2])
            print(f"ft-bias: {_fmt(r.bias, 4)} (N, N·m) from {r.samples} samples, std "
                  f"{_fmt(r.std, 4)}" + (f", sensor {identity[0]} S/N {identity[1]} firmware "
                                         f"{identity[2]}" if identity is not None else ""))
        elif args.step == "pivot-zero":
            r = run(session.measure_pivot_zero())
            sections = dict(pivot_zero_counts=r.zero_counts, pivot_zero_spread_deg=r.spread_deg,
                            pivot_zero_date=date)
            print(f"pivot-zero: counts {list(r.zero_counts)} (spread {_fmt(r.spread_deg, 3)}°, "
                  f"push {r.travel_m:.2f} m, turned {r.heading_change_deg:+.2f}°)")
        elif args.step == "encoders":
            r = run(session.check_encoders(args.distance))
            sections = dict(encoders={"date": date, "passed": r.passed,
                                      "wheel_direction": r.wheel_direction,
                                      "wheel_counts_per_rev": r.wheel_counts_per_rev,
                                      "pivot_direction": r.pivot_direction})
            for i in range(n):
                print(f"encoders: wheel {i} direction {r.wheel_direction[i]:+d}, "
                      f"{r.wheel_counts_per_rev[i]:.0f} counts/rev ({r.wheel_error[i]:+.2%}); "
                      f"pivot {i} direction {r.pivot_direction[i]:+d}")
            for problem in r.problems:
                print(f"  problem: {problem}")
        elif args.step == "brake-lag":
            recording = run(session.measure_brake_lag(repeats=args.repeats))
            r = fit_lags(recording, params)
            sections = dict(brake_lag_s=r.lag_s, brake_lag_date=date,
                            brake_lag_fit_rms_m=r.rms_m)
            for k in range(n):
                print(f"brake-lag: brake {k} {r.lag_s[k]:.3f} s (steps "
                      f"{_fmt(r.per_step_s[k])} s, fit rms {r.rms_m[k] * 1000:.2f} mm, "
                      f"{r.force_n[k]:.1f} N at {recording.steps[0].current_a:.2f} A)")
            print(f"  the travel's response to the push says {r.mass_kg:.1f} kg (the robot "
                  f"file: {params.mass_kg:g} kg)")
            print(f"  the stop rule plans with {planned_brake_lag_s(r.lag_s):.3f} s "
                  f"(the slowest × {BRAKE_LAG_MARGIN:g}; it assumed "
                  f"{sc.controller.avoid.brake_lag_s:g} s without)")
            if r.spread > LAG_SPREAD:
                raise CalibrationError("brake-lag", f"the steps of one brake differ by "
                                                    f"{r.spread:.0%} (more than "
                                                    f"{LAG_SPREAD:.0%}): a push that was not "
                                                    "steady; walk evenly and run it again")
        else:
            # each level waits for the brakes' torque to settle: five of the slowest lag
            # when brake-lag has measured it (a 0.3 s brake is at 74 % after the 0.4 s
            # otherwise waited, and the curve reads it low), else 0.4 s
            lags = existing.brake_lag_s if existing is not None else None
            settle = max(0.4, 5.0 * max(lags)) if lags else 0.4
            r = run(session.measure_brake_curve(levels=args.levels, average_s=average,
                                                settle_s=settle))
            sections = dict(brakes=tuple(BrakeCalibration(
                date=date, residual_torque_nm=f.residual_torque_nm,
                gain_nm_per_a=f.gain_nm_per_a, hysteresis_nm=f.hysteresis_nm,
                current_a=f.current_a, torque_nm=f.torque_nm, rising_nm=f.rising_nm,
                falling_nm=f.falling_nm) for f in r.fits))
            print(f"brake-curve: damping {r.damping_n_s_per_m:.2f} N·s/m, drag {r.drag_n:.2f} N "
                  f"at 0 A")
            for k, f in enumerate(r.fits):
                print(f"  brake {k}: residual {f.residual_torque_nm:.4f} N·m, gain "
                      f"{f.gain_nm_per_a:.4f} N·m/A, hysteresis {f.hysteresis_nm:.4f} N·m, fit "
                      f"rms {f.fit_rms_nm:.4f} N·m"
                      + (f", saturated from {f.saturated_from_a:.2f} A" if f.saturated_from_a
                         else ""))
                if f.fit_rms_nm > NOISY_FIT_NM:
                    print(f"  note: brake {k}'s points scatter by {f.fit_rms_nm:.3f} N·m about "
                          "the line (a push that was not steady): the gain may be off by a few "
                          "per cent; run it again with more --levels or a longer --average")
    except CalibrationError as exc:
        print(f"calibration failed: {exc}\nThe calibration file was not changed.")
        return 1
    finally:
        io.shutdown()
    if io.truth is not None and args.sim_truth_seed is not None:
        _print_truth(io.truth, params)
    if args.step == "encoders" and not r.passed:
        print("encoders: FAILED: fix the problems above and run it again. The calibration "
              "file was not changed.")
        return 1
    cal = store.revised(existing, params.name, n, date, **sections)
    try:
        # what is written must read back: a fit the firmware would refuse is not saved
        parse_calibration(format_calibration(cal))
    except ConfigError as exc:
        print(f"calibration failed: the result is not usable ({exc}).\nThe calibration file "
              "was not changed.")
        return 1
    try:
        store.save(path, cal)
    except OSError as exc:
        raise ConfigError("--file", str(path),
                          f"cannot write it: {exc.strerror}; the results above were "
                          "not saved", source="calibrate") from None
    print(f"written {path}")
    return 0


def _print_truth(truth: SimTruth, params) -> None:
    t = truth.true_parameters()
    nominal = (params.brake_max_torque_nm - params.brake_residual_torque_nm) / \
        params.brake_rated_current_a
    print(f"simulated truth: ft bias {_fmt(t['ft_bias'], 4)}; pivot zero "
          f"{t['pivot_zero_counts']}; brakes "
          + "; ".join(f"gain {b['gain_nm_per_a']:.4f} (×{b['gain_nm_per_a'] / nominal:.3f}) "
                      f"residual {b['residual_torque_nm']:.4f} hysteresis "
                      f"{b['hysteresis_nm']:.4f} lag {b['torque_lag_s']:.3f} s (coil "
                      f"{b['current_lag_s']:.3f} s)" for b in t["brakes"]))


def main(args) -> int:
    try:
        return run_step(args)
    except ConfigError as exc:
        print(f"casterbrake calibrate: error: {exc}", file=sys.stderr)
        return 2
    except HalError as exc:                   # a device (or the robot's lock) before the run
        print(f"casterbrake calibrate: error: {exc}", file=sys.stderr)
        return 3
    except (KeyboardInterrupt, EOFError):
        print("\ncalibration aborted; the calibration file was not changed.", file=sys.stderr)
        return 130
