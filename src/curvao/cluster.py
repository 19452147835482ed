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
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)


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
    # None unsets a variable of the nanny's pre-spawn environment (see module docstring)
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
        cluster = LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            dashboard_address=":0",
            silence_logs=logging.WARNING,
        )
    return Client(cluster), cluster
