"""Sweeps beyond one machine: the runs on a Dask distributed scheduler give the summary a
local run of the same seeds gives, byte for byte (issue #22). A run is a pure function of
its family and seed, so where it ran must not show in what it gave."""

from __future__ import annotations

import json

import dask
import pytest
from distributed import LocalCluster

from firmware_py import sweep
from tools.cli import main as cli

SEEDS = (5, 4)          # (first seed, count): slope runs, each with a let-go and the oracle


def _without_timing(runs: list[dict]) -> list[dict]:
    for r in runs:
        r.pop("wall_s", None)
        r.pop("scenario_file", None)
        for key in ("wall_s", "realtime_factor", "source"):
            r["metrics"].pop(key, None)
    return runs


def test_a_dask_cluster_gives_the_local_summary_byte_for_byte(tmp_path):
    first, count = SEEDS
    local = sweep.run_sweep("slope", count, tmp_path / "local", jobs=2, seed=first)
    # (a machine busy on every core starts worker processes slowly: bounds only a broken
    # cluster reaches, not the machine's load)
    with dask.config.set({"distributed.comm.timeouts.connect": "120s",
                          "distributed.comm.timeouts.tcp": "120s",
                          "distributed.deploy.lost-worker-timeout": "120s"}), \
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                         dashboard_address=None, death_timeout=120) as cluster:
        remote = sweep.run_sweep("slope", count, tmp_path / "cluster", seed=first,
                                 cluster=cluster.scheduler_address)
    a, b = tmp_path / "local", tmp_path / "cluster"
    assert (a / "summary.json").read_bytes() == (b / "summary.json").read_bytes()
    # every run the same, but the clocks and where its file is
    assert _without_timing(json.loads((a / "runs.json").read_text())) == \
        _without_timing(json.loads((b / "runs.json").read_text()))
    # the scenarios were written here, by the client, from what the workers sent back
    for seed in range(first, first + count):
        assert (a / f"run-{seed}.toml").read_bytes() == (b / f"run-{seed}.toml").read_bytes()
    assert remote["timing"]["executor"] == "dask" and remote["timing"]["workers"] == 2
    assert local["timing"]["executor"] == "processes"
    assert remote["runs"] == count and remote["oracle_judged_runs"] == count


def test_no_scheduler_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sweep, "CLUSTER_CONNECT_TIMEOUT_S", 1.0)
    code = cli(["sim", "--sweep", "2", "--family", "slope", "--out", str(tmp_path / "s"),
                "--cluster", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2 and "--cluster = 'tcp://127.0.0.1:9'" in err and "Traceback" not in err
    assert "no Dask scheduler answered" in err


def test_a_scheduler_without_workers_is_a_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sweep, "CLUSTER_CONNECT_TIMEOUT_S", 2.0)
    with LocalCluster(n_workers=0, processes=True, dashboard_address=None) as cluster:
        code = cli(["sim", "--sweep", "2", "--family", "slope", "--out", str(tmp_path / "s"),
                    "--cluster", cluster.scheduler_address])
    err = capsys.readouterr().err
    assert code == 2 and "has no workers" in err and "Traceback" not in err


def test_without_the_extra_the_cluster_names_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(__import__("sys").modules, "distributed", None)   # not installed
    code = cli(["sim", "--sweep", "2", "--family", "slope", "--out", str(tmp_path / "s"),
                "--cluster", "tcp://127.0.0.1:8786"])
    err = capsys.readouterr().err
    assert code == 2 and "casterbrake[cluster]" in err and "Traceback" not in err


@pytest.mark.parametrize("argv, field", [
    (["--sweep", "2", "--family", "slope", "--jobs", "2", "--cluster", "tcp://h:8786"],
     "--jobs"),
    (["--cluster", "tcp://h:8786"], "--cluster"),
])
def test_cluster_flags_that_do_not_go_together(tmp_path, capsys, argv, field):
    code = cli(["sim", "--out", str(tmp_path / "s"), *argv])
    assert code == 2 and field in capsys.readouterr().err
