"""The dask client of the sweep and of the Sec. 4 scenarios: a LocalCluster or a scheduler.

A LocalCluster here has one single-threaded worker process per core (one BLAS/FFT
thread each), a dashboard on a free port (with ``None`` distributed still binds its
routes to 8787 and warns when a second Snakemake job holds it), and the scheduler's
chatter kept out of the log.

Its workers are started *without* dask's default ``MALLOC_TRIM_THRESHOLD_=65536``.
That setting switches off glibc's adaptive mmap threshold, so every array of 128 KiB
or more is a fresh ``mmap`` whose pages fault in on first touch: the closed loop's
per-iteration vectors (150 KB at the paper's size) made a worker 13 % slower than
the same code in a plain process (2.63 against 2.33 ms per loop iteration, measured
with ``curvao.bench``'s sweep task at l = 0.6 m). The loop's hot path allocates no
such arrays any more, but NumPy temporaries elsewhere still would.

The cluster's housekeeping is also slowed down (:data:`QUIET`). By default the parent
process (scheduler, nannies, client) wakes every 20 ms to check its event loop, every
100 ms to read each worker's memory, every 500 ms for system statistics, and each
worker samples its task thread's stack every 10 ms for the dashboard's profile page.
On a 2-core machine whose two workers run long tasks, that parent took 6-7.5 % of a
core (1.2-2.1 % with :data:`QUIET`), and in three alternating pairs of runs (two
workers, one l = 0.7 m sweep task each, 700 iterations) the workers ran 6-18 % faster
with it (Xeon at 2.0 GHz; 131-154 against 153-164 loop-iterations per second per
worker). The dashboard still works, without its profile page.
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

QUIET = {
    "distributed.worker.profile.enabled": False,  # stack sampling every 10 ms
    "distributed.admin.tick.interval": "1s",  # event-loop check, default 20 ms
    "distributed.admin.system-monitor.interval": "5s",  # default 500 ms
    "distributed.worker.memory.monitor-interval": "2s",  # nanny's memory check, 100 ms
    "distributed.scheduler.work-stealing-interval": "1s",  # default 100 ms; tasks last minutes
}
"""dask settings of the LocalCluster (see the module docstring); its workers run long
tasks, so housekeeping every second or so is enough."""


def make_client(n_workers: int, address: str | None = None):
    """A dask client: on the scheduler at ``address``, else on a new LocalCluster.

    Parameters
    ----------
    n_workers : int
        Worker processes of the LocalCluster (one thread each).
    address : str, optional
        Scheduler address of an existing cluster (its workers are used as they are).

    Returns
    -------
    client : distributed.Client
    cluster : distributed.LocalCluster or None
        The cluster to close after the client (None on an existing scheduler).
    """
    import dask
    from dask.distributed import Client, LocalCluster

    for name in list(logging.root.manager.loggerDict):
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.WARNING)
    if address:
        log.info("using the dask scheduler at %s", address)
        return Client(address, timeout=60), None
    # None unsets a variable of the nanny's pre-spawn environment (see module docstring);
    # the nannies hand the settings in force here to the worker processes they start
    settings = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None, **QUIET}
    with dask.config.set(settings):
        cluster = LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.WARNING,
        )
    return Client(cluster), cluster
