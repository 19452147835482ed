"""The sweep split into per-(realisation, seeing) Snakemake jobs (``sweep.split: seeing``)
and merged gives the store of the unsplit run, bit for bit.

Both runs go through Snakemake on config/test.yaml, each in its own scratch directory, to
the target results/sweep.zarr. Every chunk file and every array's metadata of the two
stores is compared byte for byte; the root metadata may differ only in the creation time
and the configuration hash (the hash of the whole configuration, which contains the
switch); the stage hash, which decides reruns, is the same. The merge's checks on its
inputs are tested on the part stores of the split run.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import xarray as xr

from curvao.config import Settings, load_config, load_settings, parse_settings
from curvao.pipeline.sweep.store import merge_parts, part_labels, store_hash
from curvao.store import CHECKSUMS_ATTR

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"
TARGET = "results/sweep.zarr"


def _snakemake(workdir: Path, *configfiles: Path, extra=(), timeout: float = 300):
    # the target comes before --configfile, which takes every following argument
    cmd = [
        sys.executable, "-m", "snakemake", "-j2",
        "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(workdir),
        *extra,
        TARGET,
        "--configfile", *(str(p) for p in configfiles),
    ]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)


def _report(proc: subprocess.CompletedProcess) -> str:
    return f"exit {proc.returncode}\n--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}"


@pytest.fixture(scope="module")
def split_yaml(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("split_cfg") / "split.yaml"
    path.write_text("sweep:\n  split: seeing\n")
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory, split_yaml, test_config_run):
    """Work directories of an unsplit run of config/test.yaml (the shared whole-pipeline
    run) and a split one, both with the FFT plans of the test session (a published run's
    kept plans would round differently)."""
    split = tmp_path_factory.mktemp("split")
    proc = _snakemake(split, TEST_CONFIG, split_yaml)
    assert proc.returncode == 0, _report(proc)
    return test_config_run, split


def _part_paths(workdir: Path, settings: Settings) -> list[Path]:
    return [
        workdir / "results" / "sweep" / f"realization_{r}" / f"seeing_{label}.zarr"
        for r in range(settings.realizations.count)
        for label in part_labels(settings)
    ]


def _files(store: Path) -> dict[str, bytes]:
    return {str(p.relative_to(store)): p.read_bytes() for p in store.rglob("*") if p.is_file()}


def test_split_dry_run_has_one_sweep_job_per_seeing(tmp_path, split_yaml):
    proc = _snakemake(tmp_path, TEST_CONFIG, split_yaml, extra=("--dry-run",), timeout=120)
    assert proc.returncode == 0, _report(proc)
    settings = load_settings(REPO / "config" / "config.yaml", TEST_CONFIG, split_yaml)
    n_seeing = len(settings.sweep.seeing_arcsec)
    stats = {}
    for line in proc.stdout.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1].isdigit():
            stats[parts[0]] = int(parts[1])
    n_real = settings.realizations.count
    assert n_real > 1  # the test configuration has realisations to split
    assert stats.get("sweep_part") == n_real * n_seeing, _report(proc)
    assert stats.get("sweep_merge") == 1 and "sweep" not in stats, _report(proc)


def test_split_and_unsplit_stores_are_identical(runs, split_yaml):
    whole, split = runs
    whole_settings = load_settings(REPO / "config" / "config.yaml", TEST_CONFIG)
    split_settings = load_settings(REPO / "config" / "config.yaml", TEST_CONFIG, split_yaml)
    a = _files(whole / TARGET)
    b = _files(split / TARGET)
    assert sorted(a) == sorted(b)
    differing = sorted(name for name in a if a[name] != b[name])
    assert differing == ["zarr.json"], differing  # chunks and array metadata: same bytes
    meta_a = json.loads(a["zarr.json"])
    meta_b = json.loads(b["zarr.json"])
    attrs_a = meta_a.pop("attributes")
    attrs_b = meta_b.pop("attributes")
    assert meta_a == meta_b  # consolidated metadata of every array
    assert attrs_a["config_hash"] == whole_settings.config_hash
    assert attrs_b["config_hash"] == split_settings.config_hash
    assert attrs_a["stage_hash"] == attrs_b["stage_hash"] == store_hash(whole_settings)
    sums_a, sums_b = attrs_a.pop(CHECKSUMS_ATTR), attrs_b.pop(CHECKSUMS_ATTR)
    for key in ("created_utc", "config_hash"):
        attrs_a.pop(key)
        attrs_b.pop(key)
        sums_a["attributes"].pop(key)
        sums_b["attributes"].pop(key)
    assert attrs_a == attrs_b
    assert sums_a == sums_b  # the same values, array metadata, files and other attributes
    # and as a user reads them
    xr.testing.assert_identical(
        xr.open_zarr(whole / TARGET).drop_attrs(deep=False),
        xr.open_zarr(split / TARGET).drop_attrs(deep=False),
    )
    for path in _part_paths(split, split_settings):
        log = split / "logs" / path.relative_to(split / "results").with_suffix(".log")
        assert log.is_file(), log
    assert not (whole / "results" / "sweep").exists()


def test_merge_checks_its_parts(runs, split_yaml, tmp_path):
    _, split = runs
    cfg = load_config(REPO / "config" / "config.yaml", TEST_CONFIG, split_yaml)
    settings = parse_settings(cfg)
    parts = _part_paths(split, settings)
    # any order of the parts gives the same store
    merged = merge_parts(parts[::-1], tmp_path / "merged.zarr", settings).load()
    xr.testing.assert_identical(
        merged.drop_attrs(deep=False),
        xr.open_zarr(split / TARGET).load().drop_attrs(deep=False),
    )
    with pytest.raises(ValueError, match="no part store holds"):
        merge_parts(parts[:1], tmp_path / "m1.zarr", settings)
    copy = tmp_path / "copy.zarr"
    shutil.copytree(parts[0], copy)
    with pytest.raises(ValueError, match="is in both"):
        merge_parts([*parts, copy], tmp_path / "m2.zarr", settings)
    other = parse_settings({**cfg, "loop": {**cfg["loop"], "iterations": 150}})
    with pytest.raises(ValueError, match="not a part of this configuration"):
        merge_parts(parts, tmp_path / "m3.zarr", other)
    with pytest.raises(ValueError, match="not a part"):
        merge_parts([split / TARGET], tmp_path / "m4.zarr", settings)
    assert not any((tmp_path / f"m{k}.zarr").exists() for k in range(1, 5))


# ---------------------------------------------------------------------------
# profiles/slurm: checked without SLURM and without snakemake-executor-plugin-slurm, as a
# local copy (the same file less its `executor` line) in dry runs of both sweep modes

PROFILE = REPO / "profiles" / "slurm" / "config.yaml"
PROFILED_RULES = {
    "system", "bank_entry", "bank", "sweep", "sweep_part", "sweep_merge",
    "longexposure", "fits", "fig2",
}  # fmt: skip


def _dry_run_jobs(stdout: str) -> dict[str, dict[str, str]]:
    """Rule name -> the threads and resources a dry run prints for its (first) job."""
    jobs: dict[str, dict[str, str]] = {}
    current = None
    for line in stdout.splitlines():
        head = line.strip()
        if line.startswith(("rule ", "localrule ")) and head.endswith(":"):
            name = head.split()[1].rstrip(":")
            current = None if name in jobs else jobs.setdefault(name, {"threads": "1"})
        elif current is not None and head.startswith("threads: "):
            current["threads"] = head.split()[1]
        elif current is not None and head.startswith("resources: "):
            for item in head.removeprefix("resources: ").split(", "):
                key, _, value = item.partition("=")
                current[key] = value
    return jobs


def test_slurm_profile_resources_in_a_local_dry_run(tmp_path):
    import yaml

    profile = yaml.safe_load(PROFILE.read_text())
    assert profile["executor"] == "slurm"
    threads, resources = profile["set-threads"], profile["set-resources"]
    assert PROFILED_RULES <= set(threads) and PROFILED_RULES <= set(resources)
    for rule in PROFILED_RULES:
        assert {"mem_mb", "runtime"} <= set(resources[rule]), rule
    local = tmp_path / "profile"
    local.mkdir()
    lines = PROFILE.read_text().splitlines(keepends=True)
    local_text = "".join(line for line in lines if not line.startswith("executor:"))
    (local / "config.yaml").write_text(local_text)
    seen: dict[str, dict[str, str]] = {}
    for split, target in (("none", "all"), ("seeing", TARGET)):
        cmd = [
            sys.executable, "-m", "snakemake", "--profile", str(local), "--dry-run",
            "--snakefile", str(REPO / "Snakefile"),
            "--directory", str(tmp_path / f"work_{split}"),
            target,
            "--configfile", str(TEST_CONFIG),
            "--config", f"sweep={{split: {split}}}",
        ]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
        assert proc.returncode == 0, _report(proc)
        seen.update(_dry_run_jobs(proc.stdout))
    assert set(threads) | set(resources) <= set(seen)  # no stale rule names in the profile
    for rule in PROFILED_RULES:
        job = seen[rule]
        assert int(job["threads"]) == threads[rule], (rule, job)
        assert int(job["mem_mb"]) == resources[rule]["mem_mb"], (rule, job)
        assert int(job["runtime"]) == resources[rule]["runtime"], (rule, job)
