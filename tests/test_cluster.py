"""The LocalCluster of :func:`curvao.cluster.make_client`: its workers' environment."""

from __future__ import annotations

import os

import pytest

from curvao.cluster import make_client


def _worker_environment() -> dict[str, str | None]:
    keys = ("MALLOC_TRIM_THRESHOLD_", "OMP_NUM_THREADS")
    return {k: os.environ.get(k) for k in keys}


@pytest.mark.skipif(
    "MALLOC_TRIM_THRESHOLD_" in os.environ, reason="set by the caller, so workers inherit it"
)
def test_local_workers_keep_glibc_adaptive_mmap_threshold():
    """dask's default MALLOC_TRIM_THRESHOLD_=65536 made the loop 13 % slower in workers;
    make_client's workers start without it, and still with one BLAS thread."""
    client, cluster = make_client(1)
    try:
        (env,) = client.run(_worker_environment).values()
    finally:
        client.close()
        cluster.close()
    assert env["MALLOC_TRIM_THRESHOLD_"] is None
    assert env["OMP_NUM_THREADS"] == "1"
