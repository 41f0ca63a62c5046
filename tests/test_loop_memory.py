"""Steady state allocates nothing: 100 000 firmware cycles on the sim backend under
tracemalloc, with telemetry on, show no growth and no numpy allocation.

The telemetry writer writes straight from the ring's memory (it used to copy a ~14 KiB
chunk per write, which a snapshot could catch in flight)."""

from __future__ import annotations

import tracemalloc
from pathlib import Path

import numpy as np

from firmware_py import log_process
from firmware_py.config import parse_firmware
from firmware_py.firmware import Firmware, State
from hal.registry import create_io

CYCLES = 100_000
WARM = 5_000


# the log forwarder thread's socket read (up to 64 KiB, made and freed on that line): in
# flight or not at the instant of a snapshot, by how the threads were scheduled, and not the
# loop's. Only that line is left out: a leak anywhere else in the forwarder still shows.
_RECV_LINE = next(n for n, line in enumerate(
    Path(log_process.__file__).read_text().splitlines(), 1) if "sock.recv(1 << 16)" in line)


def _loop_side(snapshot: tracemalloc.Snapshot) -> tracemalloc.Snapshot:
    return snapshot.filter_traces([tracemalloc.Filter(False, log_process.__file__,
                                                      lineno=_RECV_LINE)])


def _size(snapshot: tracemalloc.Snapshot) -> int:
    return sum(stat.size for stat in snapshot.statistics("filename"))


def test_hundred_thousand_cycles_do_not_grow(tmp_path):
    config = parse_firmware({"firmware": {"scenario": "path"},
                             "scenario": {"duration_s": 3600.0},
                             "sim": {"realtime": False},
                             "telemetry": {"enabled": True, "folder": str(tmp_path / "log"),
                                           "capacity": 4096}})
    sc = config.scenario
    io = create_io(sc.backend, sc.params, sc.backend_options)
    fw = Firmware(config, io)
    marks: dict[str, tracemalloc.Snapshot] = {}

    def hook(f):
        if f.cycles == WARM:
            tracemalloc.start()
            marks["start"] = _loop_side(tracemalloc.take_snapshot())
        elif f.cycles == CYCLES:
            marks["end"] = _loop_side(tracemalloc.take_snapshot())
            tracemalloc.stop()
            f.request_stop()
    try:
        assert fw.run(on_cycle=hook) is State.STOPPED
    finally:
        if tracemalloc.is_tracing():
            tracemalloc.stop()
    assert fw.state is State.STOPPED and fw.fault_reason is None
    assert fw.cycles >= CYCLES
    growth = _size(marks["end"]) - _size(marks["start"])
    assert growth < 32 * 1024, f"traced memory grew by {growth} B over {CYCLES - WARM} cycles"
    numpy_domain = tracemalloc.DomainFilter(True, np.lib.tracemalloc_domain)
    diff = marks["end"].filter_traces([numpy_domain]).compare_to(
        marks["start"].filter_traces([numpy_domain]), "filename")
    assert sum(d.count_diff for d in diff) == 0 and sum(d.size_diff for d in diff) == 0
    # and what did grow, per file, stays at noise level (no per-cycle leak anywhere)
    per_file = marks["end"].compare_to(marks["start"], "filename")
    worst = max((d.size_diff for d in per_file), default=0)
    assert worst < 16 * 1024, [str(d) for d in per_file[:5]]
    # Every cycle is accounted for: recorded, or dropped in the loop and counted; every
    # record recorded is written, or counted lost on the way (the log process's ring and
    # socket). Whether the writer keeps up with an unpaced loop (~10x the robot's 1 kHz)
    # depends on the machine's load, so "none dropped" is not asserted here: at the robot's
    # rate it is checked by the short runs whose ring holds the whole run (test_firmware,
    # test_can_backend) and by the real-time tests. (CI on a loaded machine once dropped
    # 4176 of 100 000 here.)
    assert fw.ring.head + fw.ring.dropped == fw.cycles
    assert fw.writer.written + fw.writer.lost_on_disk == fw.ring.head
    assert fw.writer.written > 0
