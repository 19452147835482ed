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
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"


def snakemake_report(proc: subprocess.CompletedProcess) -> str:
    """A finished Snakemake run's exit code and output, for an assertion message."""
    return f"exit {proc.returncode}\n--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}"


@pytest.fixture(scope="session")
def test_config_run(tmp_path_factory) -> Path:
    """Working directory of one Snakemake run of the whole pipeline (rule all) on
    config/test.yaml, made once for the tests that read its stores (the workflow's
    stage checks, the split sweep compared with the unsplit one). Tests read it only."""
    workdir = tmp_path_factory.mktemp("pipeline")
    cmd = [
        sys.executable, "-m", "snakemake", "-j2",
        "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(workdir),
        "--configfile", str(TEST_CONFIG),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, snakemake_report(proc)
    return workdir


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


@pytest.fixture(scope="session")
def kept_test_run(tmp_path_factory) -> tuple[Path, Path]:
    """config/test.yaml with ``sweep.split: seeing`` made into a run directory part by part
    and stage by stage (:func:`curvao.release.publish.run`): the scratch root (the working
    directory is ``root / "work1"``) and the run directory. Shared by the publishing tests
    and the split sweep's comparison with the unsplit one; tests read it only."""
    from curvao.release import publish

    root = tmp_path_factory.mktemp("kept")
    cfg = yaml.safe_load(TEST_CONFIG.read_text())
    cfg["sweep"]["split"] = "seeing"
    dest = root / "dest"
    dest.mkdir()
    (dest / "config.yaml").write_text(yaml.safe_dump(cfg))
    publish.run(dest, root / "work1", allow_modified=True)
    return root, dest
