"""curvao as a wheel, installed outside the source tree: the defaults come with it, and the
tutorial's first calls and ``curvao loop`` run from a directory that is not a clone."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def _pip(*args: str, cwd: Path) -> None:
    done = subprocess.run(
        [sys.executable, "-m", "pip", "--disable-pip-version-check", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
    )
    if done.returncode != 0:
        pytest.fail(f"pip {' '.join(args)} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(site, work): the wheel's files in ``site``, an empty working directory ``work``."""
    root = tmp_path_factory.mktemp("wheel")
    shutil.copytree(
        REPO,
        root / "source",
        ignore=shutil.ignore_patterns(
            ".git", ".venv", "results", "published", "logs", ".snakemake", "*.egg-info",
            "__pycache__", "site", ".cache", "build",
        ),
    )  # fmt: skip
    _pip("wheel", "--no-deps", "--no-cache-dir", "-w", str(root / "dist"), ".", cwd=root / "source")
    (wheel,) = (root / "dist").glob("curvao-*.whl")
    site = root / "site"
    _pip("install", "--no-deps", "--no-cache-dir", "--target", str(site), str(wheel), cwd=root)
    work = root / "work"
    work.mkdir()
    shutil.copy(REPO / "config" / "test.yaml", work / "small.yaml")
    return site, work


def _python(site: Path, work: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run(
        [sys.executable, *args], cwd=work, env=env, capture_output=True, text=True, timeout=600
    )


def test_the_wheel_carries_its_defaults(installed):
    site, work = installed
    done = _python(
        site,
        work,
        "-c",
        "import curvao, json; from curvao.config import DEFAULT_CONFIG, load_settings; "
        "s = load_settings(); "
        "print(json.dumps([curvao.__file__, str(DEFAULT_CONFIG), s.telescope.diameter_m]))",
    )
    assert done.returncode == 0, done.stderr
    module, defaults, diameter = json.loads(done.stdout)
    assert Path(module).is_relative_to(site)  # the wheel's copy, not the clone's
    assert Path(defaults).is_relative_to(site) and Path(defaults).is_file()
    assert diameter == 7.9


def test_the_tutorials_first_calls_run_from_the_wheel(installed):
    site, work = installed
    code = (
        "import curvao, json\n"
        "system = curvao.build_system('small.yaml')\n"
        "loop = curvao.closed_loop(system, seeing_arcsec=0.4, defocus_m=0.5, gain=0.3,"
        " iterations=60, psf_frames=10)\n"
        "axis = float(loop.psf.sel(x=0, y=0))\n"
        "print(json.dumps([loop.strehl, axis, loop.psf.attrs['frames']]))\n"
    )
    done = _python(site, work, "-c", code)
    assert done.returncode == 0, done.stderr
    strehl, on_axis, frames = json.loads(done.stdout)
    assert 0 < strehl < 1 and 0 < on_axis < 1 and frames == 10


def test_curvao_loop_runs_from_the_wheel_with_a_file_of_changes_only(installed):
    site, work = installed
    (work / "mine.yaml").write_text("loop:\n  iterations: 60\n  discard_iterations: 10\n")
    done = _python(
        site, work, "-m", "curvao.cli", "loop", "--seeing", "0.8", "--defocus", "0.5",
        "--gain", "0.5", "--config", "small.yaml", "--config", "mine.yaml", "--json", "--quiet",
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["iterations"] == 60 and 0 <= out["strehl"] <= 1
