"""The sweep on an existing dask cluster: a real scheduler and two worker processes on
127.0.0.1, one of them killed (SIGKILL) while it holds tasks.

The cluster is what a user starts by hand (:func:`dask_processes.running_cluster`);
curvao only gets its address through ``sweep.scheduler_address``. The store must equal,
bit for bit, the one a LocalCluster run of the same configuration writes.
"""

from __future__ import annotations

import signal
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from curvao.config import load_config
from curvao.pipeline.sweep.tasks import run_sweep
from dask_processes import assert_matches_local_run, running_cluster
from paper_system import as_settings, write_system_and_bank

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """System and bank stores of the test configuration, 4 seeing values (8 tasks)."""
    cfg = load_config(REPO / "config/config.yaml", REPO / "config/test.yaml")
    cfg["sweep"]["seeing_arcsec"]["num"] = 4
    root = tmp_path_factory.mktemp("cluster")
    write_system_and_bank(cfg, root)
    return cfg, root


@pytest.fixture
def dask_cluster(tmp_path, monkeypatch):
    """A dask scheduler and two single-threaded workers (no nanny) on 127.0.0.1."""
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    with running_cluster(tmp_path) as cluster:
        yield cluster


def test_sweep_survives_a_killed_worker_and_matches_a_local_run(stores, dask_cluster, tmp_path):
    cfg, root = stores
    # every task of every realisation (the window of one step each side covers the grid)
    settings = as_settings(cfg)
    n_tasks = settings.realizations.count * int(
        np.prod([a.size for a in settings.sweep.axes()[:2]])
    )
    remote = as_settings(
        {**cfg, "sweep": {**cfg["sweep"], "scheduler_address": dask_cluster.address}}
    )
    probe = dask_cluster.probe

    # the workers are checked first: stores they cannot see stop the sweep before any task
    with pytest.raises(RuntimeError, match="cannot see"):
        run_sweep(root / "system.zarr", root / "missing.zarr", remote, tmp_path / "bad.zarr")

    killed: dict = {}

    def report(line: str) -> None:
        # after the first stored task, SIGKILL the worker holding the most tasks
        if killed or not line.startswith("sweep: task realization["):
            return
        processing = {a: keys for a, keys in probe.processing().items() if keys}
        assert processing, "no worker holds a task: nothing left to kill"
        address, keys = max(processing.items(), key=lambda item: len(item[1]))
        name = probe.scheduler_info(n_workers=-1)["workers"][address]["name"]
        proc = dask_cluster.procs[name]
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        killed.update(name=name, keys=list(keys), lines_before=len(lines))

    lines: list[str] = []

    def collect(line: str) -> None:
        lines.append(line)
        report(line)

    t0 = time.perf_counter()
    work = tmp_path / "cluster_work.zarr"
    done = run_sweep(root / "system.zarr", root / "bank.zarr", remote, work, report=collect)
    seconds = time.perf_counter() - t0
    assert done.all(), dask_cluster.log_tail()
    assert killed, "the worker was never killed"
    assert dask_cluster.procs[killed["name"]].returncode == -signal.SIGKILL
    assert "2 workers of the cluster" in lines[0]
    # killed after the first of the tasks was stored (after the start and cost lines)
    assert killed["lines_before"] == 3
    assert sum(line.startswith("sweep: task realization[") for line in lines) == n_tasks
    # the tasks the dead worker held went to a worker (processing) a second time
    story = probe.story(*killed["keys"])
    sent = Counter(e[1] for e in story if e[0] == "scheduler" and e[3] == "processing")
    assert all(sent[key] >= 2 for key in killed["keys"]), (sent, killed)
    assert len(probe.scheduler_info(n_workers=-1)["workers"]) == 1
    print(f"cluster sweep with a killed worker: {n_tasks} tasks in {seconds:.1f} s")

    assert_matches_local_run(root, cfg, remote, work, tmp_path)
