"""The ``casterbrake`` command.

Subcommands:

* ``casterbrake params [FILE]`` — validate a robot file (default: the shipped paper robot)
  and print its parameters, marking those that are assumptions;
* ``casterbrake allocate`` — one brake allocation for a given caster state and desired
  wrench: the torques, the achieved wrench, the person's share, the feasible set's corners;
* ``casterbrake sim`` — run a scenario on the simulated robot (:mod:`tools.sim`);
* ``casterbrake run`` — the firmware in real time, the systemd service (:mod:`tools.run`);
* ``casterbrake reset`` — a person clears the running firmware's FAULT (:mod:`tools.reset`);
* ``casterbrake plot LOG`` — the sim's figures from a firmware telemetry log.
"""

from __future__ import annotations

from firmware_py import jsonsafe

if __name__ == "__main__":             # python -m tools.cli: the signal handlers first
    from tools import entry as _entry
    _entry.install()

import argparse
import math
import sys
from importlib import metadata

from control import (
    BrakeAllocator,
    MotionClassifier,
    flag_names,
    force_map,
    load_parameters,
    motion_type,
    paper_robot,
)
from control.config import ConfigError
from hal.errors import HalError


def _load(path: str | None):
    return paper_robot() if path is None else load_parameters(path)


def _cmd_params(args: argparse.Namespace) -> int:
    params = _load(args.config)
    table = params.to_table()
    if args.json:
        print(jsonsafe.dumps(table))
        return 0
    print(f"robot {params.name!r}: {params.caster_count} braked casters"
          f" ({'*' if params.assumed else 'no'} = assumption, not from the paper or a measurement)")
    for key, value in table.items():
        if key in ("name", "assumed"):
            continue
        mark = "*" if key in params.assumed else " "
        print(f"  {mark} {key:28s} {value}")
    return 0


def _cmd_allocate(args: argparse.Namespace) -> int:
    params = _load(args.config)
    n = params.caster_count
    for name in ("pivot_deg", "rate"):
        values = getattr(args, name)
        if len(values) != n:
            raise ConfigError(f"--{name.replace('_', '-')}", values,
                              f"needs {n} values, one per caster")
        if not all(math.isfinite(v) and abs(v) <= 1e6 for v in values):
            raise ConfigError(f"--{name.replace('_', '-')}", values,
                              "must be finite numbers (|value| ≤ 1e6)")
    for name in ("force", "moment", "regularisation"):
        value = getattr(args, name)
        if not (math.isfinite(value) and abs(value) <= 1e6) or (
                name == "regularisation" and value < 0):
            raise ConfigError(f"--{name}", value, "must be a finite number, |value| ≤ 1e6"
                              + (", ≥ 0" if name == "regularisation" else ""))
    allocator = BrakeAllocator(params, regularisation=args.regularisation)
    classifier = MotionClassifier(n)
    signs = classifier.update(args.rate)
    phis = [math.radians(d) for d in args.pivot_deg]
    res = allocator.allocate(phis, signs, args.force, args.moment)
    a = force_map(params, phis)
    report = {
        "motion_signs": list(signs),
        "motion_type": motion_type(signs[0], signs[1]) if n == 2 else None,
        "brake_torque_nm": [round(t, 6) for t in res.brake_torque_nm],
        "achieved": {"force_n": round(res.force_n, 6), "moment_nm": round(res.moment_nm, 6)},
        "person_supplies": {"force_n": round(res.residual_force_n, 6),
                            "moment_nm": round(res.residual_moment_nm, 6)},
        "flags": flag_names(res.flags),
        "singular_ratio": res.singular_ratio,
        "force_map": [[round(v, 6) for v in row] for row in a],
    }
    if args.json:
        print(jsonsafe.dumps(report))
        return 0
    print(f"pivot angles {args.pivot_deg} deg, wheel rates {args.rate} rad/s "
          f"-> motion signs {list(signs)}"
          + (f" (motion type {report['motion_type']})" if n == 2 else ""))
    print(f"desired  F_d = ({args.force:+.3f} N, {args.moment:+.3f} N·m)")
    print(f"torques  tau = {', '.join(f'{t:+.4f}' for t in res.brake_torque_nm)} N·m")
    print(f"achieved F_w = ({res.force_n:+.4f} N, {res.moment_nm:+.4f} N·m)")
    print(f"person   F_a = ({res.residual_force_n:+.4f} N, {res.residual_moment_nm:+.4f} N·m)")
    print(f"flags    {', '.join(flag_names(res.flags))}; sigma_min/sigma_max = "
          f"{res.singular_ratio:.3g}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    try:
        version = metadata.version("casterbrake")
    except metadata.PackageNotFoundError:
        version = "unknown"
    parser = argparse.ArgumentParser(
        prog="casterbrake",
        description="Controller of a passive caster-brake robot (Saida, Hirata & Kosuge).",
    )
    parser.add_argument("--version", action="version", version=f"casterbrake {version}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("params", help="validate and print a robot parameter file")
    p.add_argument("config", nargs="?", default=None,
                   help="robot TOML file with a [robot] table (default: shipped paper robot)")
    p.add_argument("--json", action="store_true", help="print the table as JSON")
    p.set_defaults(func=_cmd_params)

    p = sub.add_parser("allocate", help="brake torques for one caster state and desired wrench")
    p.add_argument("--config", default=None, help="robot TOML file (default: paper robot)")
    p.add_argument("--pivot-deg", type=float, nargs="+", required=True,
                   help="pivot angle of each caster, degrees")
    p.add_argument("--rate", type=float, nargs="+", required=True,
                   help="wheel rate of each caster, rad/s")
    p.add_argument("--force", type=float, required=True, help="desired force along x, N")
    p.add_argument("--moment", type=float, required=True,
                   help="desired moment about the rigid wheel, N·m")
    p.add_argument("--regularisation", type=float, default=0.0,
                   help="λ of the allocation objective (0 = least-braking limit)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=_cmd_allocate)

    p = sub.add_parser("sim", help="run the firmware on the simulated robot (faster than "
                                   "real time)",
                       description="Run a scenario on the simulated robot; writes metrics, "
                                   "telemetry and figures.")
    from . import sim as sim_tool
    sim_tool.add_arguments(p)
    p.set_defaults(func=sim_tool.main)

    p = sub.add_parser("run", help="the firmware in real time (what the systemd service runs)",
                       description="Run the 1 kHz firmware loop in real time on a backend.")
    from . import run as run_tool
    run_tool.add_arguments(p)
    p.set_defaults(func=run_tool.main)

    p = sub.add_parser("plot", help="draw the sim figures from a run's MCAP log")
    from . import plot as plot_tool
    plot_tool.add_arguments(p)
    p.set_defaults(func=plot_tool.main)

    from . import bridge as bridge_tool
    from . import calibrate as calibrate_tool
    from . import decode as decode_tool
    from . import fleet as fleet_tool
    from . import reset as reset_tool
    for name, tool, text in (
            ("calibrate", calibrate_tool, "commission the robot: F/T bias, encoders, pivot "
                                          "zeros, brake curves; show, verify"),
            ("reset", reset_tool, "clear a FAULT of the running firmware (a person's reset: "
                                  "taken only in FAULT, through the self-test)"),
            ("bridge", bridge_tool, "serve the firmware's live stream to Foxglove "
                                    "(WebSocket) and to the fleet (Zenoh)"),
            ("fleet", fleet_tool, "a table of every robot on the Zenoh network"),
            ("decode", decode_tool, "a CAN bus recording (candump log, BLF, ASC) to MCAP "
                                    "through the I/O node's DBC")):
        # the module's docstring: its first paragraph the description, the rest the epilog
        doc = tool.__doc__ or ""
        p = sub.add_parser(name, help=text, description=doc.split("\n\n")[0],
                           epilog="\n\n".join(doc.split("\n\n")[1:]),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        tool.add_arguments(p)
        p.set_defaults(func=tool.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        # bad input: the config, a calibration file, an argument (the field named)
        print(f"casterbrake: error: {exc}", file=sys.stderr)
        return 2
    except HalError as exc:
        # a device that could not be opened or set up before the loop ran: like a failed
        # self-test, exit 3 (another program holding the robot included)
        print(f"casterbrake: error: {exc}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
