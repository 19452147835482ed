"""Session-wide test settings.

FFTW plans are made with ``FFTW_ESTIMATE`` (at once, where the default ``FFTW_PATIENT``
takes minutes over the test suite's many grid sizes) and kept in a wisdom file of
this session, so the tests never read or write the user's cache. Subprocesses
(Snakemake runs, dask workers) inherit both settings. Estimated plans do not depend on
timings, so two processes that plan the same grid at once get the same plan (timed
plans made concurrently can differ, and then round differently), and every process of
the session transforms alike.
"""

from __future__ import annotations

import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _fftw_wisdom_of_this_session(tmp_path_factory):
    saved = {k: os.environ.get(k) for k in ("CURVAO_FFTW_PLANNER", "CURVAO_FFTW_WISDOM")}
    os.environ["CURVAO_FFTW_PLANNER"] = "estimate"
    os.environ["CURVAO_FFTW_WISDOM"] = str(tmp_path_factory.mktemp("fftw") / "wisdom.json")
    yield
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value
