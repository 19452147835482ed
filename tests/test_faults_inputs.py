"""Files a configuration names are inputs by their content: another screen (or seeing file)
under the same name changes the stage hashes, reruns what reads it and is recorded in the
stores' provenance."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from curvao.config import load_settings
from curvao.config.hashing import file_digest
from curvao.store import open_store

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"


def _screen(path: Path, seed: int) -> None:
    np.save(path, np.random.default_rng(seed).standard_normal((64, 256)))


@pytest.fixture
def with_screen(tmp_path):
    screen = tmp_path / "screen.npy"
    _screen(screen, 1)
    extra = tmp_path / "screen.yaml"
    extra.write_text(  # a file is one screen: one realisation
        f"atmosphere:\n  screen_file: {screen}\n"
        "realizations: {count: 1, longexposure: 1, k3: 1, adaptive: 1}\n"
    )
    return screen, extra


def test_another_screen_under_the_same_name_changes_the_hashes(with_screen):
    screen, extra = with_screen
    before = load_settings(TEST_CONFIG, extra)
    _screen(screen, 2)
    after = load_settings(TEST_CONFIG, extra)
    for stage in ("system", "bank", "sweep", "fits", "adaptive"):
        assert before.stage_hash(stage) != after.stage_hash(stage), stage
    assert before.config_hash != after.config_hash
    entry = after.input_files["atmosphere.screen_file"]
    assert entry == {"path": str(screen), "sha256": file_digest(screen)}
    # without a file the hashes are those of the configuration alone
    plain = load_settings(TEST_CONFIG)
    assert plain.input_files == {}
    assert plain.stage_hash("system") != after.stage_hash("system")


def _snakemake(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "snakemake", "-j1", "--snakefile", str(REPO / "Snakefile"),
         "--directory", str(workdir), *args],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip


def test_a_changed_screen_reruns_the_system_and_is_recorded(with_screen, tmp_path):
    screen, extra = with_screen
    work = tmp_path / "run"
    target = "results/system.zarr"
    config = ["--configfile", str(TEST_CONFIG), str(extra)]
    proc = _snakemake(work, target, *config)
    assert proc.returncode == 0, proc.stderr[-3000:]
    stored = open_store(work / target)
    assert stored.attrs["input_files"]["atmosphere.screen_file"]["sha256"] == file_digest(screen)
    proc = _snakemake(work, "-n", target, *config)
    assert "Nothing to be done" in proc.stdout + proc.stderr
    _screen(screen, 2)  # same name, same shape, another screen
    proc = _snakemake(work, "-n", target, *config)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "rule system:" in proc.stdout + proc.stderr, proc.stdout[-3000:]


def test_a_scheduler_that_does_not_answer_is_named_not_a_traceback(monkeypatch):
    from curvao.config import ConfigError
    from curvao.pipeline.runner import cluster

    monkeypatch.setattr(cluster, "CONNECT_TIMEOUT_S", 2.0)
    with pytest.raises(ConfigError, match=r"sweep\.scheduler_address.*127\.0\.0\.1:9"):
        cluster.make_client(1, "tcp://127.0.0.1:9")


def test_a_rule_script_ends_a_users_error_without_a_traceback(tmp_path):
    script = tmp_path / "rule.py"
    script.write_text(
        "import logging\n"
        "from curvao.snakemake.rulescript import report_user_errors\n"
        "from curvao.config import ConfigError\n"
        "report_user_errors(logging.getLogger('curvao'))\n"
        "raise ConfigError(\"config key 'sweep.scheduler_address': no scheduler\")\n"
    )
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert done.returncode == 1
    assert "Traceback" not in done.stderr
    assert "curvao: error: config key 'sweep.scheduler_address'" in done.stderr
    # any other error keeps its traceback
    script.write_text(
        "import logging\n"
        "from curvao.snakemake.rulescript import report_user_errors\n"
        "report_user_errors(logging.getLogger('curvao'))\n"
        "raise KeyError('a bug')\n"
    )
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True)
    assert done.returncode == 1 and "Traceback" in done.stderr
