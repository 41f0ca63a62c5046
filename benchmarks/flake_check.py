"""Flake check: `make test` N times on a clean clone, each run beside a CPU-bound process on
every core, and every test that failed at least once (issue #21).

A test whose verdict depends on how busy the machine is passes on an idle machine and fails
on a loaded one; CI runs on whatever machine it gets. This runs the default suite as CI does
(a clean clone, `make test`), with the machine as busy as it gets: one busy loop pinned to
each core for the whole run. It reports per run the exit code, the counts and the wall
time; per test every failure and error; and the largest wall-clock sleep any test took (the
suite's budget is 0.2 s a test, enforced by tests/conftest.py and written to the JUnit
report as the property ``wall_sleep_s``).

    .venv/bin/python benchmarks/flake_check.py --runs 10          # what issue #21 measures
    .venv/bin/python benchmarks/flake_check.py --runs 3 --hogs 0  # idle, for comparison

The clone is of the committed ``--ref`` (HEAD by default): uncommitted work is not measured.
The venv is made once in the clone (its first `make test`); between runs the clone is
cleaned of everything else (``git clean -xdf -e .venv``), so each run starts as CI's does.
Exit 0 when every run passed, 1 otherwise. The summary goes to ``--out`` as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HOG = "while True: pass"


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text}: must be ≥ 0")
    return value


def _die_with_parent() -> None:
    """In a child, before exec: SIGKILL when this script dies, however it dies (a SIGKILL
    to the script skips every `finally`, and a pinned busy loop left behind would slow
    the machine for good)."""
    import ctypes
    libc = ctypes.CDLL(None, use_errno=True)
    PR_SET_PDEATHSIG = 1
    libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)


def start_hogs(count: int) -> list[subprocess.Popen]:
    """``count`` busy loops, the k-th pinned to CPU k modulo the CPUs this process may use."""
    cpus = sorted(os.sched_getaffinity(0))
    hogs = []
    for k in range(count):
        cpu = cpus[k % len(cpus)]

        def pin(cpu: int = cpu) -> None:
            _die_with_parent()
            os.sched_setaffinity(0, {cpu})
        hogs.append(subprocess.Popen([sys.executable, "-c", HOG], stdin=subprocess.DEVNULL,
                                     preexec_fn=pin))
    return hogs


def stop_hogs(hogs: list[subprocess.Popen]) -> None:
    for h in hogs:
        if h.poll() is None:
            h.send_signal(signal.SIGKILL)
    for h in hogs:
        h.wait()


def parse_junit(path: Path) -> dict:
    """Counts, the failed tests (failure or error, with the first line of the message) and
    the largest wall_sleep_s of a JUnit report."""
    out = {"tests": 0, "failed": {}, "skipped": 0, "max_wall_sleep_s": 0.0,
           "max_wall_sleep_test": None}
    if not path.exists():
        return out
    root = ET.parse(path).getroot()
    for case in root.iter("testcase"):
        out["tests"] += 1
        name = f"{case.get('classname', '')}::{case.get('name', '')}"
        whys = []
        for kind in ("failure", "error"):
            for node in case.findall(kind):
                message = (node.get("message") or node.text or "").strip().splitlines()
                whys.append(f"{kind}: {message[0][:200] if message else ''}")
        if whys:
            out["failed"][name] = "; ".join(whys)
        if case.find("skipped") is not None:
            out["skipped"] += 1
        for prop in case.iter("property"):
            if prop.get("name") == "wall_sleep_s":
                value = float(prop.get("value", "0") or 0)
                if value > out["max_wall_sleep_s"]:
                    out["max_wall_sleep_s"], out["max_wall_sleep_test"] = value, name
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=_count, default=10, help="runs of make test (10)")
    ap.add_argument("--hogs", type=_count, default=len(os.sched_getaffinity(0)),
                    help="CPU-bound processes beside each run (default: one per CPU this "
                         "process may use)")
    ap.add_argument("--timeout", type=float, default=1800.0,
                    help="seconds a run may take before it is killed and counted failed "
                         "(1800)")
    ap.add_argument("--repo", type=Path, default=ROOT, help="the repository to clone (this one)")
    ap.add_argument("--ref", default="HEAD", help="the commit to measure (HEAD)")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "flake_check",
                    help="where the reports and summary.json go (out/flake_check)")
    ap.add_argument("--keep", action="store_true", help="keep the clone (its path is printed)")
    args = ap.parse_args(argv)
    if args.runs < 1:
        ap.error(f"--runs = {args.runs}: must be ≥ 1")
    if not args.timeout > 0:
        ap.error(f"--timeout = {args.timeout}: must be > 0")
    # (pytest writes --junitxml relative to the clone, which each run cleans)
    args.out = args.out.resolve()
    # a SIGTERM (a cancelled job, `timeout`) unwinds like Ctrl-C: the hogs and the clone go
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))

    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="casterbrake-flake-"))
    clone = work / "clone"
    try:
        subprocess.run(["git", "clone", "--quiet", "--no-hardlinks", str(args.repo), str(clone)],
                       check=True)
        subprocess.run(["git", "-C", str(clone), "checkout", "--quiet", args.ref], check=True)
        commit = subprocess.run(["git", "-C", str(clone), "rev-parse", "--short", "HEAD"],
                                capture_output=True, text=True, check=True).stdout.strip()
        print(f"flake check of {commit}: {args.runs} runs of `make test` on a clean clone, "
              f"{args.hogs} CPU-bound process(es) beside each "
              f"({len(os.sched_getaffinity(0))} CPUs)",
              flush=True)
        # the venv, once, outside the measured runs (a fresh machine's first make test does
        # the same before its pytest)
        setup = subprocess.run(["make", "setup"], cwd=clone, capture_output=True, text=True)
        if setup.returncode != 0:
            print(setup.stdout[-2000:] + setup.stderr[-2000:], file=sys.stderr)
            print("flake check: make setup failed in the clone", file=sys.stderr)
            return 2
        runs, failures = [], {}
        for k in range(1, args.runs + 1):
            subprocess.run(["git", "-C", str(clone), "clean", "-xdfq", "-e", ".venv"],
                           check=True)
            report = args.out / f"run-{k:02d}.xml"
            report.unlink(missing_ok=True)
            env = dict(os.environ, PYTEST_ADDOPTS=f"--junitxml={report} -p no:cacheprovider")
            env.pop("HYPOTHESIS_PROFILE", None)       # CI's profile, as .ci/run has it
            hogs = start_hogs(args.hogs)
            start = time.monotonic()
            # its own session: a run that hangs is killed whole (pytest, the robots and log
            # processes its tests started), and nothing of it outlives the run
            make = subprocess.Popen(["make", "test"], cwd=clone, env=env, text=True,
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    start_new_session=True, preexec_fn=_die_with_parent)
            try:
                output, _ = make.communicate(timeout=args.timeout)
                code = make.returncode
            except subprocess.TimeoutExpired:
                output, code = "", None
            finally:
                try:
                    os.killpg(make.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                if make.poll() is None or code is None:
                    more, _ = make.communicate()
                    output += more or ""
                stop_hogs(hogs)
            wall_s = time.monotonic() - start
            result = parse_junit(report)
            (args.out / f"run-{k:02d}.log").write_text(output)
            if code is None:
                result["failed"]["(the run)"] = f"hung: killed after {args.timeout:g} s"
            elif code != 0 and not result["failed"]:
                # a run that failed outside any test (make, pip, a crash, no report)
                result["failed"]["(the run)"] = (f"exit {code}, no failed test in the report "
                                                 f"({result['tests']} tests)")
            elif result["tests"] == 0:
                result["failed"]["(the run)"] = "no tests in the report"
            for name, why in result["failed"].items():
                failures.setdefault(name, []).append((k, why))
            tail = [ln for ln in output.splitlines() if ln.strip()][-1:] or [""]
            runs.append({"run": k, "exit": code, "wall_s": round(wall_s, 1),
                         "tests": result["tests"], "failed": len(result["failed"]),
                         "max_wall_sleep_s": result["max_wall_sleep_s"],
                         "max_wall_sleep_test": result["max_wall_sleep_test"],
                         "last_line": tail[0].strip()})
            print(f"run {k:2d}: exit {code}, {result['tests']} tests, "
                  f"{len(result['failed'])} failed, {wall_s:.0f} s wall, largest sleep "
                  f"{result['max_wall_sleep_s']:.3f} s — {tail[0].strip()}", flush=True)
    finally:
        if args.keep:
            print(f"clone kept: {clone}")
        else:
            shutil.rmtree(work, ignore_errors=True)

    if not runs:
        print("flake check: no run finished", file=sys.stderr)
        return 1
    passed = sum(r["exit"] == 0 and r["failed"] == 0 for r in runs)
    walls = [r["wall_s"] for r in runs]
    summary = {
        "commit": commit, "runs": len(runs), "passed": passed, "hogs": args.hogs,
        "cpus": len(os.sched_getaffinity(0)),
        "wall_s": {"min": min(walls), "median": statistics.median(walls), "max": max(walls)},
        "max_wall_sleep_s": max(r["max_wall_sleep_s"] for r in runs),
        "failures": {name: [{"run": k, "why": why} for k, why in seen]
                     for name, seen in sorted(failures.items())},
        "per_run": runs,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(f"\n{passed}/{len(runs)} runs passed ({commit}, {args.hogs} CPU-bound processes "
          f"beside each); suite wall time {min(walls):.0f}–{max(walls):.0f} s (median "
          f"{statistics.median(walls):.0f} s); largest wall-clock sleep of any test "
          f"{summary['max_wall_sleep_s']:.3f} s")
    if failures:
        print("tests that failed at least once:")
        for name, seen in sorted(failures.items()):
            print(f"  {len(seen)}/{len(runs)}  {name}  ({seen[0][1]})")
    else:
        print("no test failed in any run")
    print(f"summary: {args.out / 'summary.json'}")
    return 0 if passed == len(runs) and not failures else 1


if __name__ == "__main__":
    sys.exit(main())
