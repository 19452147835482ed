"""Damaged stores, failed reruns and interrupted runs.

Each test reproduces a fault met in use and checks what curvao does about it:

* a store with a deleted or truncated chunk, or with edited attributes, is refused for
  computation (``open_store``, ``curvao loop``, every rule's inputs) and flagged by
  ``curvao show``, with a message naming the store, the variable and the rebuild command;
* a rerun whose job fails leaves the previous store in place (Snakemake's ``update()``
  backups);
* the recovery Snakemake suggests after an interrupted ``fft_plans`` job brings the run to
  its end;
* Ctrl-C or SIGTERM to the ``snakemake`` process alone stops the sweep's dask workers
  within seconds, keeps the finished tasks, and the resumed run gives the store of an
  uninterrupted run bit for bit.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

from curvao import store
from curvao.cli import main
from curvao.config import Settings, defocus_label, load_settings
from curvao.control.bank import make_bank_entry
from paper_system import write_system_and_bank

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"
CONFIGS = ["--config", str(REPO / "config/config.yaml"), "--config", str(TEST_CONFIG)]


@pytest.fixture(scope="module")
def settings() -> Settings:
    return load_settings(REPO / "config" / "config.yaml", TEST_CONFIG)


@pytest.fixture(scope="module")
def prepared(settings, tmp_path_factory) -> Path:
    """A working directory holding what Snakemake makes up to the bank, written once.

    The stores of rules ``system``, ``fft_plans``, ``bank_entry`` and ``bank``, in that
    order (so their modification times are in the order of the rules): Snakemake finds
    them up to date and runs only what a test asks for.
    """
    workdir = tmp_path_factory.mktemp("prepared")
    results = workdir / "results"
    system = write_system_and_bank(settings, results)  # system.zarr, bank.zarr
    (results / "fft_plans.json").write_text(json.dumps({"grids": []}))
    for value in settings.bank.defocus_m:
        entry = make_bank_entry(system, settings, value)
        entry.attrs.update(store.provenance(settings, "calibration"))
        store.write_store(entry, results / "bank" / f"defocus_{defocus_label(value)}.zarr")
    os.utime(results / "bank.zarr")  # newer than the entries
    return workdir


@pytest.fixture
def results(prepared, tmp_path) -> Path:
    """A fresh copy of the stores, to damage."""
    out = tmp_path / "results"
    shutil.copytree(prepared / "results", out)
    return out


def _chunks(array_dir: Path) -> list[Path]:
    return sorted(p for p in (array_dir / "c").rglob("*") if p.is_file())


def _truncate(chunk: Path) -> None:
    data = chunk.read_bytes()
    chunk.write_bytes(data[: len(data) // 2])


def _edit_attribute(store_path: Path, key: str, value) -> None:
    meta = store_path / "zarr.json"
    doc = json.loads(meta.read_text())
    doc["attributes"][key] = value
    meta.write_text(json.dumps(doc))


def _loop(results: Path, *extra: str) -> list[str]:
    return [
        "loop", "--seeing", "0.8", "--defocus", "0.5", "--gain", "0.5", "--iterations", "40",
        "--results", str(results), "--json", *CONFIGS, *extra,
    ]  # fmt: skip


# ---------------------------------------------------------------------------------------
# damaged stores are refused


def test_written_store_records_checksums_and_verifies(results):
    found = store.verify_store(results / "bank.zarr")
    assert found.ok, found.message()
    recorded = zarr.open_group(str(results / "bank.zarr"), mode="r").attrs[store.CHECKSUMS_ATTR]
    bank = xr.open_zarr(results / "bank.zarr")
    assert set(recorded["values"]) == {str(v) for v in bank.variables}
    assert {"seed", "config_hash", "stage_hash"} <= set(recorded["attributes"])
    assert store.CHECKSUMS_ATTR not in store.open_store(results / "bank.zarr").attrs


def test_loop_refuses_bank_with_deleted_chunk(results, capsys):
    """A deleted command-matrix chunk read as NaN: the Poisson draw failed on it
    (``lam value too large``), or the loop printed a NaN Strehl and exited 0."""
    (chunk,) = _chunks(results / "bank.zarr" / "command_matrix")
    chunk.unlink()
    assert main(_loop(results)) == 2
    err = capsys.readouterr().err
    assert f"{results / 'bank.zarr'} is damaged" in err
    rel = chunk.relative_to(results / "bank.zarr" / "command_matrix")
    assert f"variable 'command_matrix': file {rel.as_posix()} is missing" in err
    assert f"snakemake -j2 --force {results / 'bank.zarr'}" in err
    assert "Traceback" not in err


def test_loop_refuses_truncated_chunk_naming_the_variable(results, capsys):
    """A truncated chunk gave a long blosc traceback naming no variable.

    Its size gives it away; it is not decoded, since Blosc would read past its end (and,
    with the freed memory of the full chunk behind it, could return the old values).
    """
    chunk = _chunks(results / "system.zarr" / "influence")[0]
    full = chunk.stat().st_size
    _truncate(chunk)
    assert main(_loop(results)) == 2
    err = capsys.readouterr().err
    assert f"{results / 'system.zarr'} is damaged" in err
    rel = chunk.relative_to(results / "system.zarr" / "influence").as_posix()
    assert f"variable 'influence': file {rel} has {full // 2} bytes, {full} when written" in err
    assert "cannot be decoded" not in err
    assert len(err.splitlines()) <= 5, err
    with pytest.raises(store.StoreIntegrityError, match="'influence'"):
        store.open_store(results / "system.zarr")


def test_loop_refuses_undecodable_chunk_of_the_right_size(results, capsys):
    """A chunk overwritten in place at its size, so that the codec rejects it: the
    compressed stream's Zstandard frame marker is zeroed (the Blosc header, and with it
    the length Blosc reads, is left as it was)."""
    chunk = _chunks(results / "system.zarr" / "influence")[0]
    data = bytearray(chunk.read_bytes())
    magic = data.find(bytes.fromhex("28b52ffd"))
    assert magic >= 16, "no Zstandard frame after the Blosc header"
    data[magic : magic + 4] = bytes(4)
    chunk.write_bytes(bytes(data))
    assert main(_loop(results)) == 2
    err = capsys.readouterr().err
    assert f"{results / 'system.zarr'} is damaged" in err
    assert "variable 'influence': a chunk cannot be decoded" in err
    assert "bytes," not in err  # the size is right
    assert len(err.splitlines()) <= 5, err


@pytest.mark.parametrize(("key", "value"), [("seed", 7), ("pixel_size_m", 0.05)])
def test_show_flags_edited_provenance(results, capsys, key, value):
    path = results / "system.zarr"
    _edit_attribute(path, key, value)
    assert main(["show", str(path)]) == 1
    captured = capsys.readouterr()
    assert "integrity: DAMAGED" in captured.out
    assert f"attribute {key!r} differs from the value recorded" in captured.out
    assert "Rebuild it: snakemake -j2 --force" in captured.err
    assert main(["show", str(path), "--verify"]) == 1
    assert f"attribute {key!r}" in capsys.readouterr().err
    with pytest.raises(store.StoreIntegrityError, match=key):
        store.open_store(path)


def test_show_verify_passes_an_intact_store_and_lists_damage(results, capsys):
    assert main(["show", str(results / "bank.zarr"), "--verify"]) == 0
    assert "checksums of" in capsys.readouterr().out
    assert main(["show", str(results / "bank.zarr")]) == 0
    assert "integrity: checksums of" in capsys.readouterr().out
    (chunk,) = _chunks(results / "bank.zarr" / "command_matrix")
    chunk.unlink()
    assert main(["show", str(results / "bank.zarr")]) == 1  # still summarised, flagged
    out = capsys.readouterr().out
    assert "integrity: DAMAGED" in out and "modes kept per defocus" in out
    assert "\n  command_matrix " not in out  # not summarised from fill values


def test_store_without_checksums_is_refused_for_computation_and_warned_in_show(results, capsys):
    """Stores written before checksums were recorded: an error for computation, a warning
    in ``curvao show``."""
    path = results / "bank.zarr"
    _drop_checksums(path)
    with pytest.raises(store.StoreIntegrityError, match="written before curvao recorded"):
        store.open_store(path)
    assert main(_loop(results)) == 2
    assert "has no checksums" in capsys.readouterr().err
    assert main(["show", str(path)]) == 0
    captured = capsys.readouterr()
    assert "integrity: not checked" in captured.out and "written before" in captured.out
    assert "warning" in captured.err and "Rebuild it" in captured.err


def test_show_of_a_work_store_warns_of_nothing(settings, tmp_path, capsys):
    from curvao.pipeline.sweep.store import open_or_create_work_store

    work = tmp_path / "results" / "work" / "sweep.zarr"
    open_or_create_work_store(work, settings)
    assert main(["show", str(work)]) == 0
    captured = capsys.readouterr()
    assert "integrity: not checked" in captured.out and "is a work store" in captured.out
    assert captured.err == ""
    assert main(["seal", str(work)]) == 2


def _drop_checksums(path: Path) -> None:
    meta = path / "zarr.json"
    doc = json.loads(meta.read_text())
    del doc["attributes"][store.CHECKSUMS_ATTR]
    meta.write_text(json.dumps(doc))


def test_seal_records_checksums_in_an_older_store_keeping_its_time(results, capsys):
    path = results / "system.zarr"
    _drop_checksums(path)
    for p in (path / "zarr.json", path):
        os.utime(p, (1.0e9, 1.0e9))
    assert main(["seal", str(path)]) == 0
    assert "sealed" in capsys.readouterr().out
    assert store.open_store(path).attrs["stage"] == "system"
    assert os.stat(path).st_mtime == os.stat(path / "zarr.json").st_mtime == 1.0e9
    assert main(["seal", str(path)]) == 2  # a store with checksums is rebuilt, not sealed
    assert "already records checksums" in capsys.readouterr().err


def test_snakemake_start_names_damaged_and_unchecked_stores(results):
    """Snakemake judges stores by their times only: it saw nothing to do."""
    from curvao.snakemake.snakehooks import store_warnings

    assert store_warnings(results) == []
    (chunk,) = _chunks(results / "bank.zarr" / "command_matrix")
    chunk.unlink()
    _edit_attribute(results / "system.zarr", "seed", 7)
    _drop_checksums(results / "bank" / "defocus_1.000.zarr")
    (results / "work" / "sweep.zarr").mkdir(parents=True)  # work stores are not looked at
    text = "\n".join(store_warnings(results))
    assert f"{results / 'bank.zarr'} is damaged" in text and "'command_matrix'" in text
    assert f"{results / 'system.zarr'} is damaged" in text and "'seed'" in text
    assert "1 store records no checksums" in text and "defocus_1.000.zarr" in text
    assert "work" not in text


def test_check_store_sees_damage_after_an_earlier_check(results):
    path = results / "bank.zarr"
    store.check_store(path)
    (chunk,) = _chunks(path / "command_matrix")
    chunk.unlink()
    with pytest.raises(store.StoreIntegrityError):
        store.check_store(path)


# ---------------------------------------------------------------------------------------
# through Snakemake: failed reruns, the suggested recovery, interruptions


def _snakemake_cmd(workdir: Path, *args: str) -> list[str]:
    return [
        sys.executable, "-m", "snakemake", "-j2",
        "--snakefile", str(REPO / "Snakefile"),
        "--directory", str(workdir),
        "--configfile", str(TEST_CONFIG), *args,
    ]  # fmt: skip


def _snakemake(workdir: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(
        _snakemake_cmd(workdir, *args),
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def _report(proc: subprocess.CompletedProcess) -> str:
    return f"exit {proc.returncode}\n--- stdout\n{proc.stdout}\n--- stderr\n{proc.stderr}"


@pytest.fixture
def workdir(prepared, tmp_path) -> Path:
    out = tmp_path / "run"
    shutil.copytree(prepared, out, symlinks=True)
    return out


def _tree(path: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(path)): p.read_bytes()
        for p in sorted(path.rglob("*"))
        if p.is_file() and p.name != ".snakemake_timestamp"
    }


def test_failed_rerun_keeps_the_previous_store(workdir):
    """``--forcerun`` on a damaged input: the job fails, and the previous good store is
    still there (Snakemake deletes a job's outputs before running it)."""
    bank = workdir / "results" / "bank.zarr"
    before = _tree(bank)
    entry = workdir / "results" / "bank" / "defocus_0.500.zarr"
    _truncate(_chunks(entry / "command_matrix")[0])
    proc = _snakemake(workdir, "--forcerun", "bank", "--", "results/bank.zarr")
    assert proc.returncode != 0, _report(proc)
    assert bank.is_dir(), _report(proc)
    assert _tree(bank) == before
    text = proc.stdout + proc.stderr
    assert "curvao: warning: results/bank/defocus_0.500.zarr is damaged" in text  # at start
    assert "input store results/bank/defocus_0.500.zarr is damaged" in text, _report(proc)
    assert "'command_matrix'" in text
    assert "snakemake -j2 --force results/bank/defocus_0.500.zarr" in text
    assert store.verify_store(bank).ok


def _as_in_a_terminal() -> None:
    # a test run in the background may have SIGINT ignored, which children inherit
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(workdir: Path, log: Path, *args: str) -> subprocess.Popen:
    """snakemake in a session of its own (so its descendants can be found), output to
    ``log``, with SIGINT and SIGTERM handled as in a terminal."""
    with open(log, "w") as out:
        return subprocess.Popen(
            _snakemake_cmd(workdir, *args),
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_as_in_a_terminal,
        )


def _wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.1)


def _resume(workdir: Path, *args: str) -> subprocess.CompletedProcess:
    """Run again as Snakemake suggests: the same command, with ``--rerun-incomplete`` if
    it reports incomplete files."""
    proc = _snakemake(workdir, *args)
    if proc.returncode != 0 and "--rerun-incomplete" in proc.stdout + proc.stderr:
        proc = _snakemake(workdir, "--rerun-incomplete", *args)
    return proc


@pytest.mark.slow
def test_recovery_after_interrupted_fft_plans_reaches_the_end(workdir):
    """Ctrl-C during ``fft_plans``, then the suggested recovery: it ran fft_plans only,
    said "1 of 1 steps (100%) done" and stopped (``ancient()`` input of the bank)."""
    results = workdir / "results"
    for path in (results / "fft_plans.json", results / "bank.zarr", results / "bank"):
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    target = ("--", "results/bank/defocus_0.500.zarr")
    log = workdir / "interrupted.log"
    proc = _start(workdir, log, *target)
    _wait_for(lambda: "rule fft_plans:" in log.read_text(), 300, "the fft_plans job")
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=120) != 0
    assert "rule bank_entry:" not in log.read_text(), "the signal came after fft_plans"
    done = _resume(workdir, *target)
    assert done.returncode == 0, _report(done)
    entry = results / "bank" / "defocus_0.500.zarr"
    assert entry.is_dir(), _report(done)
    assert store.verify_store(entry).ok


# ---------------------------------------------------------------------------------------
# interrupting the sweep

SWEEP_OVERRIDES = """\
loop:
  iterations: {iterations}
sweep:
  seeing_arcsec: {{start: 0.4, stop: 1.0, num: 3}}
realizations:
  count: 1
"""


def _session(sid: int) -> list[int]:
    """Live processes of the session ``sid`` (snakemake and everything it started)."""
    import psutil

    out = []
    for proc in psutil.process_iter():
        try:
            if os.getsid(proc.pid) == sid and proc.status() != psutil.STATUS_ZOMBIE:
                out.append(proc.pid)
        except (ProcessLookupError, PermissionError, psutil.Error):
            continue
    return out


def _done(work: Path) -> int:
    try:
        return int(np.sum(zarr.open_group(str(work), mode="r")["done"][...]))
    except Exception:  # not created yet, or being created
        return 0


def _interrupt(workdir: Path, sig: int, args: tuple[str, ...], name: str) -> int:
    """Start the sweep, send ``sig`` to snakemake once a new task is stored, and check that
    every process it started is gone within seconds. Returns the tasks stored then."""
    work = workdir / "results" / "work" / "sweep.zarr"
    start_done = _done(work)
    log = workdir / f"{name}.log"
    proc = _start(workdir, log, *args)
    _wait_for(lambda: _done(work) > start_done, 400, f"a new sweep task ({name})")
    stored = _done(work)
    assert len(_session(proc.pid)) > 3, "the sweep's workers were not found"
    proc.send_signal(sig)
    t0 = time.monotonic()
    _wait_for(
        lambda: proc.poll() is not None and not _session(proc.pid),
        15,
        f"every process to end after {name}",
    )
    stopped = time.monotonic() - t0
    assert proc.wait(timeout=5) != 0
    assert stopped < 12, f"{name}: processes ran {stopped:.1f} s after the signal"
    kept = _done(work)
    assert kept >= stored  # the finished tasks are kept
    # at most the two tasks running when the signal came may still have been stored
    assert kept <= stored + 2, f"{name}: {kept - stored} tasks were stored after the signal"
    assert kept < 6, f"{name} came too late: the sweep had finished"
    return kept


@pytest.mark.slow
def test_interrupted_sweep_stops_its_workers_and_resumes_to_the_same_store(prepared, tmp_path):
    overrides = tmp_path / "sweep.yaml"
    overrides.write_text(SWEEP_OVERRIDES.format(iterations=400))
    args = ("--configfile", str(TEST_CONFIG), str(overrides), "--", "results/sweep.zarr")
    reference = tmp_path / "reference"
    shutil.copytree(prepared, reference, symlinks=True)
    proc = _snakemake(reference, *args)
    assert proc.returncode == 0, _report(proc)

    workdir = tmp_path / "interrupted"
    shutil.copytree(prepared, workdir, symlinks=True)
    first = _interrupt(workdir, signal.SIGINT, args, "SIGINT")
    # the suggested command, interrupted again, now with SIGTERM
    again = ("--rerun-incomplete", *args)
    second = _interrupt(workdir, signal.SIGTERM, again, "SIGTERM")
    assert second > first
    done = _resume(workdir, *args)
    assert done.returncode == 0, _report(done)
    assert f"{second} tasks already done" in (workdir / "logs" / "sweep.log").read_text()

    ours, theirs = workdir / "results" / "sweep.zarr", reference / "results" / "sweep.zarr"
    for name in xr.open_zarr(theirs).variables:
        assert _tree(ours / name) == _tree(theirs / name), name
    xr.testing.assert_identical(
        xr.open_zarr(ours).drop_attrs(deep=False), xr.open_zarr(theirs).drop_attrs(deep=False)
    )
    sums = [
        zarr.open_group(str(p), mode="r").attrs[store.CHECKSUMS_ATTR]["values"]
        for p in (ours, theirs)
    ]
    assert sums[0] == sums[1]


def test_a_rule_given_an_empty_input_store_stops_with_the_rebuild_command(tmp_path):
    """An input store that is not readable at all (an empty directory, as a deleted
    zarr.json leaves it) ends the rule with a message naming it and the command that
    rebuilds it, not with a traceback."""
    import logging

    from curvao.snakemake.rulescript import check_input_stores

    empty = tmp_path / "results" / "fits.zarr"
    empty.mkdir(parents=True)
    with pytest.raises(SystemExit) as stop:
        check_input_stores([str(empty)], logging.getLogger("test"))
    message = str(stop.value)
    assert str(empty) in message and "snakemake -j2 --force" in message


def test_snakemakes_unlock_advice_works_as_printed(tmp_path):
    """Snakemake tells the user of a locked directory to run ``snakemake --unlock``
    (without --cores); the workflow must parse for it."""
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", "--unlock", "--snakefile", str(REPO / "Snakefile"),
         "--directory", str(tmp_path), "--configfile", str(REPO / "config" / "test.yaml")],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Unlocked working directory" in proc.stdout + proc.stderr


@pytest.mark.slow
def test_jobs_and_workers_end_when_snakemake_is_killed(prepared, tmp_path):
    """SIGKILL leaves Snakemake no chance to pass anything on; its sweep job sees it gone
    and ends itself and its dask workers within seconds."""
    overrides = tmp_path / "sweep.yaml"
    overrides.write_text(SWEEP_OVERRIDES.format(iterations=400))
    workdir = tmp_path / "run"
    shutil.copytree(prepared, workdir, symlinks=True)
    work = workdir / "results" / "work" / "sweep.zarr"
    args = ("--configfile", str(TEST_CONFIG), str(overrides), "--", "results/sweep.zarr")
    proc = _start(workdir, workdir / "killed.log", *args)
    _wait_for(lambda: _done(work) > 0, 400, "a first sweep task")
    assert len(_session(proc.pid)) > 3, "the sweep's workers were not found"
    proc.kill()
    proc.wait(timeout=5)
    _wait_for(lambda: not _session(proc.pid), 30, "the job and its workers to end")
    assert "snakemake (pid" in (workdir / "logs" / "sweep.log").read_text()
