"""The LocalCluster of :func:`curvao.pipeline.runner.cluster.make_client`: its workers' environment
and
settings."""

from __future__ import annotations

import os

import pytest

from curvao.pipeline.runner.cluster import QUIET, make_client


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


def _worker_settings() -> dict:
    import dask

    return {key: dask.config.get(key) for key in QUIET}


def test_local_cluster_housekeeping_is_slowed_down():
    """The workers run with the QUIET settings (no stack profiler, slow ticks), and the
    settings do not leak into the caller's dask configuration."""
    import distributed  # noqa: F401  (loads distributed's defaults)

    before = _worker_settings()
    client, cluster = make_client(1)
    try:
        (seen,) = client.run(_worker_settings).values()
    finally:
        client.close()
        cluster.close()
    for key, value in QUIET.items():
        assert seen[key] == value, key
    assert before["distributed.worker.profile.enabled"] is True  # dask's default
    assert _worker_settings() == before
