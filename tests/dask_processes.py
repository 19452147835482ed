"""A dask scheduler and workers started as separate processes, as a user starts them by
hand (``dask scheduler`` / ``dask worker``, here as ``python -m distributed.cli.dask_*``
so that the test's interpreter is used), on 127.0.0.1, in plain TCP or in TLS; and the
check that a sweep run on them equals a LocalCluster run.

Every process is stopped when the context ends (graceful shutdown, then SIGTERM, then
SIGKILL of its process group), and the processes have their own time limits
(``--death-timeout``, ``--idle-timeout``) in case the test process itself dies.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from types import SimpleNamespace

import xarray as xr

from curvao.config import Settings
from curvao.pipeline.sweep.store import finalize, store_hash
from curvao.pipeline.sweep.tasks import run_sweep
from paper_system import as_settings

STARTUP_S = 30  # limit for the scheduler file and for the workers to connect
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def stop(procs: dict[str, subprocess.Popen], settle: float = 5.0, grace: float = 5.0) -> None:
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


def make_certificates(folder: Path, name: str = "dask") -> SimpleNamespace:
    """A new CA and one certificate it signed (EC P-256 keys, valid two days), made with
    the ``openssl`` command as the README shows. Returns the paths ``ca``, ``cert``,
    ``key`` (PEM files)."""
    folder.mkdir(parents=True, exist_ok=True)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    ca, ca_key = folder / f"{name}-ca.pem", folder / f"{name}-ca.key"
    cert, key, csr = folder / f"{name}.pem", folder / f"{name}.key", folder / f"{name}.csr"
    commands = [
        ["req", "-x509", *ec, "-days", "2", "-subj", f"/CN={name}-ca",
         "-keyout", ca_key, "-out", ca],
        ["req", *ec, "-subj", f"/CN={name}", "-keyout", key, "-out", csr],
        ["x509", "-req", "-in", csr, "-CA", ca, "-CAkey", ca_key, "-CAcreateserial",
         "-days", "2", "-out", cert],
    ]  # fmt: skip
    for args in commands:
        subprocess.run(["openssl", *map(str, args)], check=True, capture_output=True)
    return SimpleNamespace(ca=ca, cert=cert, key=key)


@contextmanager
def running_cluster(
    folder: Path, n_workers: int = 2, tls: SimpleNamespace | None = None
) -> Iterator[SimpleNamespace]:
    """A dask scheduler and ``n_workers`` single-threaded workers (no nanny) on 127.0.0.1.

    Parameters
    ----------
    folder : Path
        Working directory of the processes (logs, scheduler file).
    n_workers : int
        Worker processes, named ``w0``, ``w1``, ...
    tls : namespace, optional
        ``ca``, ``cert``, ``key`` (:func:`make_certificates`): the scheduler and the
        workers speak TLS with these files, and so does the probe client.

    Yields
    ------
    namespace
        ``address`` (the scheduler's), ``procs`` (name to process), ``probe`` (a client
        connected to the scheduler), ``security`` (the probe's, None in plain TCP) and
        ``log_tail()`` (the end of every process's log).
    """
    from distributed import Client, Security

    env = {**os.environ, **ONE_THREAD}
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    security = None
    tls_args: list[str] = []
    if tls is not None:
        security = Security(
            tls_ca_file=str(tls.ca),
            tls_client_cert=str(tls.cert),
            tls_client_key=str(tls.key),
            require_encryption=True,
        )
        tls_args = ["--protocol", "tls", "--tls-ca-file", str(tls.ca),
                    "--tls-cert", str(tls.cert), "--tls-key", str(tls.key)]  # fmt: skip
    procs: dict[str, subprocess.Popen] = {}
    logs = []
    probe = None

    def start(name: str, *args: str) -> None:
        log = open(folder / f"{name}.log", "w")  # closed at the end
        logs.append(log)
        procs[name] = subprocess.Popen(
            [sys.executable, "-m", *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
            cwd=folder,
            start_new_session=True,
        )

    def log_tail() -> str:
        for log in logs:
            log.flush()
        return "\n".join(
            f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(folder.glob("*.log"))
        )

    scheduler_file = folder / "scheduler.json"
    try:
        start(
            "scheduler",
            "distributed.cli.dask_scheduler",
            "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
            "--scheduler-file", str(scheduler_file),
            "--idle-timeout", "300",
            *tls_args,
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
        for k in range(n_workers):
            start(
                f"w{k}",
                "distributed.cli.dask_worker", address,
                "--name", f"w{k}", "--host", "127.0.0.1",
                "--nthreads", "1", "--no-nanny", "--no-dashboard",
                "--death-timeout", "60",
                *tls_args,
            )  # fmt: skip
        probe = Client(address, timeout=STARTUP_S, set_as_default=False, security=security)
        probe.wait_for_workers(n_workers, timeout=STARTUP_S)
        yield SimpleNamespace(
            address=address, procs=procs, probe=probe, security=security, log_tail=log_tail
        )
    finally:
        if probe is not None:
            try:
                probe.shutdown()  # scheduler and workers close themselves
            except Exception:
                pass
            probe.close()
        stop({n: p for n, p in procs.items() if n != "scheduler"})
        stop({n: p for n, p in procs.items() if n == "scheduler"}, settle=1.0)
        for log in logs:
            log.close()


def assert_matches_local_run(
    root: Path,
    cfg: Mapping | Settings,
    remote: Mapping | Settings,
    work: Path,
    folder: Path,
    n_workers: int = 2,
) -> None:
    """The sweep store of the finished work store ``work`` (run with configuration
    ``remote`` on a cluster) equals, bit for bit, a LocalCluster run of ``cfg`` (same
    system and bank stores in ``root``, ``n_workers`` workers), but for ``created_utc``
    and ``config_hash``. Either may be a mapping or its settings."""
    settings, remote = as_settings(cfg), as_settings(remote)
    ref_work = folder / "local_work.zarr"
    system, bank = root / "system.zarr", root / "bank.zarr"
    assert run_sweep(system, bank, settings, ref_work, n_workers=n_workers).all()
    ref = finalize(ref_work, folder / "local.zarr", settings).load()
    got = finalize(work, folder / "cluster.zarr", remote).load()
    # the configuration hash differs by where the tasks ran; the stage hash not
    assert got.attrs["config_hash"] == remote.config_hash != ref.attrs["config_hash"]
    assert got.attrs["stage_hash"] == ref.attrs["stage_hash"] == store_hash(settings)
    unstamped = {"created_utc": None, "config_hash": None}
    xr.testing.assert_identical(got.assign_attrs(unstamped), ref.assign_attrs(unstamped))
    for name in ("strehl", "residual_rms", "dm_phase_variance"):
        assert got[name].values.tobytes() == ref[name].values.tobytes(), name
