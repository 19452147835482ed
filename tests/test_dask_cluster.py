"""The sweep on an existing dask cluster: a real scheduler and two worker processes on
127.0.0.1, one of them killed (SIGKILL) while it holds tasks.

The cluster is what a user starts by hand (``dask scheduler`` / ``dask worker``, here as
``python -m distributed.cli.dask_*`` so that the test's interpreter is used); curvao only
gets its address through ``sweep.scheduler_address``. The store must equal, bit for bit,
the one a LocalCluster run of the same configuration writes. Every process the test
starts is stopped in the fixture's teardown (graceful shutdown, then SIGTERM, then SIGKILL
of its process group), and the processes have their own time limits
(``--death-timeout``, ``--idle-timeout``) in case the test process itself dies.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr

from curvao.config import config_hash, load_config, stage_hash, sweep_axes
from curvao.sweep import finalize, run_sweep
from paper_system import write_system_and_bank

REPO = Path(__file__).resolve().parents[1]
STARTUP_S = 30  # limit for the scheduler file and for both workers to connect
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """System and bank stores of the test configuration, 4 seeing values (8 tasks)."""
    cfg = load_config(REPO / "config/config.yaml", REPO / "config/test.yaml")
    cfg["sweep"]["seeing_arcsec"]["num"] = 4
    root = tmp_path_factory.mktemp("cluster")
    write_system_and_bank(cfg, root)
    return cfg, root


def _stop(procs: dict[str, subprocess.Popen], settle: float = 5.0, grace: float = 5.0) -> None:
    """Wait for the processes to exit on their own (after a shutdown request), then SIGTERM,
    wait, then SIGKILL the process group of each process still running."""
    deadline = time.monotonic() + settle
    while time.monotonic() < deadline and any(p.poll() is None for p in procs.values()):
        time.sleep(0.05)
    for proc in procs.values():
        if proc.poll() is None:
            proc.terminate()
    deadline = time.monotonic() + grace
    for proc in procs.values():
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for proc in procs.values():
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # own session: the group is this process's
            except ProcessLookupError:
                pass
            proc.wait(10)


@pytest.fixture
def dask_cluster(tmp_path, monkeypatch):
    """A dask scheduler and two single-threaded workers (no nanny) on 127.0.0.1."""
    from distributed import Client

    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    env = {**os.environ, **ONE_THREAD}
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    probe = None

    def start(name: str, *args: str) -> None:
        log = open(tmp_path / f"{name}.log", "w")  # closed in the teardown
        logs.append(log)
        procs[name] = subprocess.Popen(
            [sys.executable, "-m", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=tmp_path,
            start_new_session=True,
        )

    def log_tail() -> str:
        for log in logs:
            log.flush()
        return "\n".join(
            f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(tmp_path.glob("*.log"))
        )

    scheduler_file = tmp_path / "scheduler.json"
    try:
        start(
            "scheduler",
            "distributed.cli.dask_scheduler",
            "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
            "--scheduler-file", str(scheduler_file),
            "--idle-timeout", "300",
        )  # fmt: skip
        deadline = time.monotonic() + STARTUP_S
        address = None
        while address is None:
            assert procs["scheduler"].poll() is None, "scheduler exited\n" + log_tail()
            assert time.monotonic() < deadline, "no scheduler file\n" + log_tail()
            try:
                address = json.loads(scheduler_file.read_text())["address"]
            except (FileNotFoundError, json.JSONDecodeError, KeyError):
                time.sleep(0.1)
        for k in range(2):
            start(
                f"w{k}",
                "distributed.cli.dask_worker", address,
                "--name", f"w{k}", "--host", "127.0.0.1",
                "--nthreads", "1", "--no-nanny", "--no-dashboard",
                "--death-timeout", "60",
            )  # fmt: skip
        probe = Client(address, timeout=STARTUP_S, set_as_default=False)
        probe.wait_for_workers(2, timeout=STARTUP_S)
        yield SimpleNamespace(address=address, procs=procs, probe=probe, log_tail=log_tail)
    finally:
        if probe is not None:
            try:
                probe.shutdown()  # scheduler and workers close themselves
            except Exception:
                pass
            probe.close()
        _stop({n: p for n, p in procs.items() if n != "scheduler"})
        _stop({n: p for n, p in procs.items() if n == "scheduler"}, settle=1.0)
        for log in logs:
            log.close()


def _without_creation_time(ds: xr.Dataset) -> xr.Dataset:
    return ds.assign_attrs(created_utc=None)


def test_sweep_survives_a_killed_worker_and_matches_a_local_run(stores, dask_cluster, tmp_path):
    cfg, root = stores
    n_tasks = int(np.prod([a.size for a in sweep_axes(cfg)[:2]]))
    remote = {**cfg, "sweep": {**cfg["sweep"], "scheduler_address": dask_cluster.address}}
    probe = dask_cluster.probe

    # the workers are checked first: stores they cannot see stop the sweep before any task
    with pytest.raises(RuntimeError, match="cannot see"):
        run_sweep(root / "system.zarr", root / "missing.zarr", remote, tmp_path / "bad.zarr")

    killed: dict = {}

    def report(line: str) -> None:
        # after the first stored task, SIGKILL the worker holding the most tasks
        if killed or not line.startswith("sweep: task seeing["):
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
    assert killed["lines_before"] == 2  # killed after the first of the tasks was stored
    assert sum(line.startswith("sweep: task seeing[") for line in lines) == n_tasks
    # the tasks the dead worker held went to a worker (processing) a second time
    story = probe.story(*killed["keys"])
    sent = Counter(e[1] for e in story if e[0] == "scheduler" and e[3] == "processing")
    assert all(sent[key] >= 2 for key in killed["keys"]), (sent, killed)
    assert len(probe.scheduler_info(n_workers=-1)["workers"]) == 1
    print(f"cluster sweep with a killed worker: {n_tasks} tasks in {seconds:.1f} s")

    # reference: a LocalCluster run of the same configuration and seed
    ref_work = tmp_path / "local_work.zarr"
    assert run_sweep(root / "system.zarr", root / "bank.zarr", cfg, ref_work, n_workers=2).all()
    ref = finalize(ref_work, tmp_path / "local.zarr", cfg).load()
    got = finalize(work, tmp_path / "cluster.zarr", remote).load()
    # the configuration hash differs by the scheduler address only; the stage hash not
    assert got.attrs["config_hash"] == config_hash(remote) != ref.attrs["config_hash"]
    assert got.attrs["stage_hash"] == ref.attrs["stage_hash"] == stage_hash(cfg, "sweep")
    xr.testing.assert_identical(
        _without_creation_time(got).assign_attrs(config_hash=None),
        _without_creation_time(ref).assign_attrs(config_hash=None),
    )
    for name in ("strehl", "residual_rms", "dm_phase_variance"):
        assert got[name].values.tobytes() == ref[name].values.tobytes(), name
