"""profiles/slurm on a real SLURM: every rule an sbatch job, faults of the scheduler, and the
sweep's tasks on dask workers that SLURM starts; the stores always equal a local run's.

Needs ``sbatch`` answering and snakemake-executor-plugin-slurm (``pip install -e
".[slurm]"``); skipped otherwise, saying why (with ``CURVAO_REQUIRE_SLURM=1``, as in CI
after ``tools/slurm-local.sh start``, those tests fail instead). Every Snakemake call uses
``--profile profiles/slurm --profile profiles/slurm-local`` on config/test.yaml, in its
own directory under pytest's tmp_path, which the jobs see at the same path (one machine,
or a shared file system). The stores are compared with a local ``snakemake -j2`` run
array by array, bit for bit (tests/store_compare.py).

- Unsplit: every rule but ``all`` is submitted with sbatch, once.
- ``sweep.split: seeing``: the sweep as one job per seeing value plus the merge, starting
  from the system and bank of the unsplit run.
- Faults: a sweep job cancelled with ``scancel`` after its first stored task, then one
  ended by its one-minute time limit (its processes are stopped with SIGSTOP after its
  first new task, as a hung job would be, so the limit comes while tasks are left
  however fast the machine), then a run to the end. Each run stores only the tasks the
  runs before it left (their chunks are not rewritten), and the end result equals an
  uninterrupted sweep.
- Dask: a scheduler on 127.0.0.1 and tools/dask-workers.sbatch (two workers in one
  SLURM job); the sweep job sends its tasks there.

Slow by design (Snakemake starts in every job, and the executor polls SLURM every 5 to
~60 s): minutes, see docs/slurm.md.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import zarr

from curvao.config import load_settings
from store_compare import compare_results, compare_store, find_stores

REPO = Path(__file__).resolve().parents[1]
TEST_CONFIG = REPO / "config" / "test.yaml"
PROFILES = (
    "--profile",
    str(REPO / "profiles/slurm"),
    "--profile",
    str(REPO / "profiles/slurm-local"),
)
UPSTREAM = ("system.zarr", "bank.zarr", "bank", "fft_plans.json")  # what the sweep reads
SUBMITTED = re.compile(r"has been submitted with SLURM jobid (\d+) \(log: .*/rule_([A-Za-z0-9_]+)/")
TASK_LINE = re.compile(r"sweep: task realization\[0\] seeing\[(\d+)\] defocus\[(\d+)\]")
PIPELINE_S = 2400  # limit for one whole-pipeline Snakemake call [s]
SWEEP_S = 900  # limit for one sweep-only Snakemake call [s]


# ---------------------------------------------------------------------------
# helpers


def _env() -> dict[str, str]:
    """This interpreter's environment first on PATH (the jobs inherit it: sbatch --export=ALL)."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    return env


def _command(*args: str, slurm: bool = True) -> list[str]:
    # targets before --configfile, which takes every following argument
    profile = PROFILES if slurm else ("-j2",)
    snakefile = str(REPO / "Snakefile")
    return [sys.executable, "-m", "snakemake", "--snakefile", snakefile, *profile, *args]


def _run(workdir: Path, *args: str, slurm: bool = True, timeout: float = SWEEP_S) -> str:
    """Run Snakemake in ``workdir`` (the plugin puts its job logs under the current
    directory) and return its output; fail the test if it fails."""
    workdir.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(
        _command(*args, slurm=slurm), cwd=workdir, env=_env(), capture_output=True, text=True,
        timeout=timeout, check=False,
    )  # fmt: skip
    out = proc.stdout + proc.stderr
    (workdir / f"snakemake_{len(list(workdir.glob('snakemake_*.log')))}.log").write_text(out)
    assert proc.returncode == 0, (
        f"snakemake failed in {workdir} (exit {proc.returncode}):\n{out[-6000:]}"
    )
    return out


def _submitted(out: str) -> list[tuple[str, str]]:
    """(rule, SLURM job id) of every job Snakemake submitted, in order."""
    return [(rule, job) for job, rule in SUBMITTED.findall(out)]


def _job_stats(out: str) -> Counter:
    """The 'Job stats' table of a Snakemake run: rule -> number of jobs (less 'total')."""
    stats: Counter = Counter()
    table = out.split("Job stats:", 1)[1].split("\n\n", 1)[0]
    for line in table.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1].isdigit() and parts[0] != "total":
            stats[parts[0]] = int(parts[1])
    return stats


def _copy_upstream(results: Path, workdir: Path) -> None:
    """The system, FFT plans and bank of a finished run (times kept, so Snakemake takes
    them as up to date)."""
    (workdir / "results").mkdir(parents=True)
    for name in UPSTREAM:
        src, dst = results / name, workdir / "results" / name
        if src.is_dir():
            shutil.copytree(src, dst)
        else:
            shutil.copy2(src, dst)


def _wait(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out ({timeout:.0f} s) waiting for {what}"
        time.sleep(0.5)


def _squeue_state(job: str) -> str:
    proc = subprocess.run(
        ["squeue", "-h", "--states=all", "-j", job, "-o", "%T"],
        capture_output=True, text=True, timeout=60, check=False,
    )  # fmt: skip
    return proc.stdout.strip()


def _scancel(job: str) -> None:
    subprocess.run(["scancel", job], capture_output=True, timeout=60, check=False)


# ---------------------------------------------------------------------------
# the cluster, and the runs the tests share


def _slurm_problem() -> str | None:
    """Why the SLURM tests cannot run here (None: they can)."""
    if importlib.util.find_spec("snakemake_executor_plugin_slurm") is None:
        return "snakemake-executor-plugin-slurm is not installed (pip install -e '.[slurm]')"
    if shutil.which("sbatch") is None:
        return "no sbatch on PATH (sudo tools/slurm-local.sh start sets up a one-node SLURM)"
    try:
        # scontrol ping answers at once; sinfo retries a controller that is down for 9 s
        ping = subprocess.run(
            ["scontrol", "ping"], capture_output=True, text=True, timeout=30, check=False
        )
        proc = ping if ping.returncode else subprocess.run(
            ["sinfo", "-h", "-o", "%a %T %c"], capture_output=True, text=True, timeout=30,
            check=False,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"the SLURM controller does not answer ({err})"
    if proc.returncode != 0:
        first = (proc.stdout + proc.stderr).strip().splitlines()[:1]
        return f"the SLURM controller does not answer: {' '.join(first)} (tools/slurm-local.sh)"
    ready = [
        line.split()
        for line in proc.stdout.splitlines()
        if line.startswith("up ")
        and line.split()[1].rstrip("*~#") in {"idle", "mixed", "allocated"}
    ]
    if not ready:
        return f"no SLURM partition is up with a node that runs jobs: {proc.stdout.strip()!r}"
    if max(int(parts[2].rstrip("+")) for parts in ready) < 2:
        return "the SLURM nodes have fewer than the 2 CPUs profiles/slurm-local asks for"
    return None


@pytest.fixture(scope="module")
def slurm() -> None:
    problem = _slurm_problem()
    if problem and os.environ.get("CURVAO_REQUIRE_SLURM"):
        pytest.fail(f"CURVAO_REQUIRE_SLURM is set but {problem}")
    if problem:
        pytest.skip(problem)


@pytest.fixture(scope="module")
def local_run(slurm, tmp_path_factory) -> Path:
    """Work directory of a local ``snakemake -j2`` run of config/test.yaml (every target)."""
    workdir = tmp_path_factory.mktemp("local")
    _run(workdir, "--configfile", str(TEST_CONFIG), slurm=False, timeout=PIPELINE_S)
    return workdir


@pytest.fixture(scope="module")
def slurm_run(local_run, tmp_path_factory) -> tuple[Path, str]:
    """Work directory and output of the same run with every job on SLURM."""
    workdir = tmp_path_factory.mktemp("slurm")
    out = _run(workdir, "--configfile", str(TEST_CONFIG), timeout=PIPELINE_S)
    return workdir, out


# ---------------------------------------------------------------------------
# the tests


def test_store_compare_finds_every_difference(tmp_path):
    """The comparison the SLURM tests rely on: equal stores pass, any changed value (a NaN
    of other bits too), attribute or store fails; creation time and config hash may
    differ; work stores are left out."""
    from curvao.store import write_store

    def write(path: Path, values, **attrs) -> None:
        ds = xr.Dataset({"strehl": ("seeing", np.asarray(values))}, coords={"seeing": [0.4, 1.0]})
        ds.attrs.update({"stage_hash": "a", "created_utc": "t0", "config_hash": "h0", **attrs})
        write_store(ds, path)

    a, b = tmp_path / "a", tmp_path / "b"
    for root in (a, b):
        write(root / "sweep.zarr", [0.5, np.nan])
        write(root / "bank" / "defocus_0.500.zarr", [1.0, 2.0])
    write(a / "work" / "sweep.zarr", [0.0, 0.0])  # scratch: not compared
    assert find_stores(a) == ["bank/defocus_0.500.zarr", "sweep.zarr"]
    assert compare_results(a, b) == []
    write(b / "sweep.zarr", [0.5, np.nan], created_utc="t1", config_hash="h1")
    assert compare_results(a, b) == []  # other creation time and configuration hash
    other_nan = np.array([0.5, np.nan])
    other_nan.view(np.uint64)[1] ^= 1  # a NaN of other bits
    for values, attrs, expected in (
        ([0.5 + 1e-16, np.nan], {}, "sweep.zarr/strehl: values differ"),
        (other_nan, {}, "sweep.zarr/strehl: values differ"),
        ([0.5, np.nan], {"stage_hash": "b"}, "sweep.zarr: root attributes differ: ['stage_hash']"),
    ):
        write(b / "sweep.zarr", values, **attrs)
        assert compare_results(a, b) == [expected]
    shutil.rmtree(b / "bank")
    assert compare_results(a, b)[0].startswith("stores ")


def test_every_rule_is_a_slurm_job_and_stores_equal_a_local_run(local_run, slurm_run):
    workdir, out = slurm_run
    stats = _job_stats(out)
    submitted = Counter(rule for rule, _ in _submitted(out))
    assert {"system", "bank_entry", "sweep", "fits", "adaptive"} <= set(stats), stats
    # every job of the DAG but the local rule `all` went through sbatch, once
    assert submitted == stats - Counter({"all": 1}), (submitted, stats)
    assert stats["all"] == 1 and "localrule all:" in out
    assert find_stores(local_run / "results") == find_stores(workdir / "results")
    assert compare_results(local_run / "results", workdir / "results") == []


def test_split_sweep_as_slurm_jobs_equals_the_local_sweep(local_run, slurm_run, tmp_path):
    workdir = tmp_path / "split"
    _copy_upstream(slurm_run[0] / "results", workdir)
    out = _run(
        workdir, "results/sweep.zarr", "--config", "sweep={split: seeing}",
        "--configfile", str(TEST_CONFIG),
    )  # fmt: skip
    settings = load_settings(REPO / "config/config.yaml", TEST_CONFIG)
    n_seeing, n_real = len(settings.sweep.seeing_arcsec), settings.realizations.count
    assert Counter(rule for rule, _ in _submitted(out)) == {
        "sweep_part": n_real * n_seeing,
        "sweep_merge": 1,
    }
    parts = list((workdir / "results" / "sweep").glob("realization_*/seeing_*.zarr"))
    assert len(parts) == n_real * n_seeing
    name = "sweep.zarr"
    assert compare_store(local_run / "results" / name, workdir / "results" / name) == []


# --- faults


FAULT_YAML = """\
# longer loops and 6 tasks (one realisation), so that a job can be stopped with tasks left
loop:
  iterations: 1000
sweep:
  seeing_arcsec: {start: 0.4, stop: 1.0, num: 3}
realizations:
  count: 1
"""


class SweepRun:
    """A Snakemake call for results/sweep.zarr in the background, watched from here."""

    def __init__(self, workdir: Path, fault_yaml: Path, *extra: str):
        self.workdir = workdir
        self.log = workdir / f"snakemake_{len(list(workdir.glob('snakemake_*.log')))}.log"
        # options with several values (--set-resources) must not take the target
        args = ("results/sweep.zarr", *extra, "--configfile", str(TEST_CONFIG), str(fault_yaml))
        self._out = open(self.log, "w")  # closed in finish()
        self.proc = subprocess.Popen(
            _command(*args), cwd=workdir, env=_env(), stdout=self._out, stderr=subprocess.STDOUT
        )

    def output(self) -> str:
        return self.log.read_text()

    def job(self) -> str | None:
        """SLURM job id of the sweep job, once submitted."""
        jobs = [job for rule, job in _submitted(self.output()) if rule == "sweep"]
        return jobs[-1] if jobs else None

    def finish(self, timeout: float = SWEEP_S) -> tuple[int, str, str]:
        """Exit status, Snakemake's output and the sweep's log of this call."""
        try:
            rc = self.proc.wait(timeout)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self._out.close()
        sweep_log = self.workdir / "logs" / "sweep.log"
        return rc, self.output(), sweep_log.read_text() if sweep_log.exists() else ""


def _done(work: Path) -> np.ndarray | None:
    """The work store's done flags of realisation 0 now (None before it exists)."""
    try:
        return zarr.open_array(work / "done", mode="r")[0]
    except Exception:  # not there yet, or a chunk being written: ask again later
        return None


def _n_done(work: Path) -> int:
    done = _done(work)
    return 0 if done is None else int(done.sum())


def _task_files(work: Path, done: np.ndarray) -> dict[str, tuple[int, bytes]]:
    """(mtime, bytes) of every chunk file of the finished tasks (variable/c/i/j/...)."""
    files = {}
    for i, j in zip(*np.nonzero(done), strict=True):
        for path in work.glob(f"*/c/0/{i}/{j}*"):
            for f in [path] if path.is_file() else path.rglob("*"):
                if f.is_file():
                    files[str(f.relative_to(work))] = (f.stat().st_mtime_ns, f.read_bytes())
    return files


def _tasks_run(sweep_log: str) -> set[tuple[int, int]]:
    """(seeing, defocus) index of every task a sweep log says it stored."""
    return {(int(i), int(j)) for i, j in TASK_LINE.findall(sweep_log)}


def _tasks(done: np.ndarray) -> set[tuple[int, int]]:
    return {(int(i), int(j)) for i, j in zip(*np.nonzero(done), strict=True)}


def _freeze_job(job: str) -> int:
    """SIGSTOP every process of a SLURM job on this node (``scontrol listpids``): the job
    then runs on without progress, as a hung one would. Returns the number stopped."""
    proc = subprocess.run(
        ["scontrol", "listpids", job], capture_output=True, text=True, timeout=60, check=False
    )
    stopped = 0
    for line in proc.stdout.splitlines()[1:]:
        pid = line.split()[0]
        if pid.isdigit():
            try:
                os.kill(int(pid), signal.SIGSTOP)
                stopped += 1
            except ProcessLookupError:
                pass
    return stopped


def test_cancelled_and_timed_out_sweep_jobs_resume_to_the_same_store(slurm_run, tmp_path):
    from curvao.pipeline.sweep.store import finalize
    from curvao.pipeline.sweep.tasks import run_sweep

    workdir = tmp_path / "faults"
    _copy_upstream(slurm_run[0] / "results", workdir)
    fault_yaml = workdir / "fault.yaml"
    fault_yaml.write_text(FAULT_YAML)
    settings = load_settings(REPO / "config/config.yaml", TEST_CONFIG, fault_yaml)
    n_tasks = int(np.prod([axis.size for axis in settings.sweep.axes()[:2]]))
    work = workdir / "results" / "work" / "sweep.zarr"
    runs: list[dict] = []

    def interrupted_run(stop: Callable[[str], object], *extra: str) -> None:
        before = _done(work)
        n_before = 0 if before is None else int(before.sum())
        files_before = {} if before is None else _task_files(work, before)
        run = SweepRun(workdir, fault_yaml, "--retries", "0", *extra)
        try:
            _wait(lambda: run.job() is not None or run.proc.poll() is not None, SWEEP_S, "sbatch")
            job = run.job()
            assert job, run.output()
            # a task stored by this job, or the job gone already
            live = {"PENDING", "RUNNING", ""}
            _wait(
                lambda: _n_done(work) > n_before or _squeue_state(job) not in live,
                SWEEP_S, f"a task stored by SLURM job {job}",
            )  # fmt: skip
            if _squeue_state(job) == "RUNNING":
                stop(job)
            rc, out, sweep_log = run.finish()
        finally:
            if run.proc.poll() is None:
                run.proc.kill()
            if run.job():
                _scancel(run.job())
        after = _done(work)
        runs.append(dict(rc=rc, out=out, log=sweep_log, job=job, before=n_before, after=after))
        assert rc != 0, out[-4000:]
        assert 0 < int(after.sum()) < n_tasks, (int(after.sum()), sweep_log)
        if before is not None:  # the tasks stored before this run are kept, chunks untouched
            assert after[before].all() and _task_files(work, before) == files_before

    # 1. scancel after the first stored task
    interrupted_run(_scancel)
    first = runs[-1]
    assert f"SLURM-job '{first['job']}' failed, SLURM status is: 'CANCELLED'" in first["out"]
    assert f"sweep: 0 tasks done, {n_tasks} ready to run" in first["log"]

    # 2. a one-minute time limit, reached while the job's processes are stopped
    t0 = time.monotonic()
    interrupted_run(_freeze_job, "--set-resources", "sweep:runtime=1")
    second = runs[-1]
    k1 = int(first["after"].sum())
    assert f"SLURM-job '{second['job']}' failed, SLURM status is: 'TIMEOUT'" in second["out"]
    assert f"sweep: {k1} tasks done, {n_tasks - k1} ready to run" in second["log"]
    assert not _tasks_run(second["log"]) & _tasks(first["after"])
    timeout_s = time.monotonic() - t0

    # 3. to the end: only the tasks left run
    k2 = int(second["after"].sum())
    files_before = _task_files(work, second["after"])
    final = SweepRun(workdir, fault_yaml)
    rc, out, sweep_log = final.finish()
    assert rc == 0, out[-4000:]
    assert f"sweep: {k2} tasks done, {n_tasks - k2} ready to run" in sweep_log
    assert _tasks_run(sweep_log) == _tasks(~second["after"])
    assert _task_files(work, second["after"]) == files_before
    print(f"tasks done after scancel {k1}, after the time limit {k2} of {n_tasks}; "
          f"time-limit run {timeout_s:.0f} s")  # fmt: skip

    # the same store as one uninterrupted sweep of the same stores and configuration
    ref_work = tmp_path / "reference_work.zarr"
    results = workdir / "results"
    assert run_sweep(
        results / "system.zarr", results / "bank.zarr", settings, ref_work, n_workers=2
    ).all()
    finalize(ref_work, tmp_path / "reference.zarr", settings)
    assert compare_store(tmp_path / "reference.zarr", results / "sweep.zarr") == []


# --- the sweep's tasks on dask workers started by SLURM


def test_sweep_on_dask_workers_in_a_slurm_job_equals_the_local_sweep(
    local_run, slurm_run, tmp_path
):
    from distributed import Client

    workdir = tmp_path / "dask"
    _copy_upstream(slurm_run[0] / "results", workdir)
    scheduler_file = tmp_path / "scheduler.json"
    log = open(tmp_path / "scheduler.log", "w")  # closed below
    scheduler = subprocess.Popen(
        [
            sys.executable, "-m", "distributed.cli.dask_scheduler",
            "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
            "--scheduler-file", str(scheduler_file), "--idle-timeout", "900",
        ],
        env=_env(), stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
    )  # fmt: skip
    job = client = None
    try:
        _wait(scheduler_file.exists, 60, "the scheduler file")
        time.sleep(0.5)
        address = json.loads(scheduler_file.read_text())["address"]
        proc = subprocess.run(
            [
                "sbatch", "--parsable", "--cpus-per-task", "2", "--time", "20",
                "--output", str(tmp_path / "workers.log"),
                str(REPO / "tools" / "dask-workers.sbatch"), str(scheduler_file),
            ],
            cwd=workdir, env=_env(), capture_output=True, text=True, timeout=60, check=False,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        job = proc.stdout.strip().split(";")[0]
        client = Client(address, timeout=60, set_as_default=False)
        client.wait_for_workers(2, timeout=SWEEP_S)
        # both workers are processes of that SLURM job, each with one BLAS thread
        env = client.run(
            lambda: (os.environ.get("SLURM_JOB_ID"), os.environ.get("OMP_NUM_THREADS"))
        )
        assert sorted(env.values()) == [(job, "1"), (job, "1")], env
        out = _run(
            workdir, "results/sweep.zarr",
            "--config", f'sweep={{scheduler_address: "{address}"}}',
            "--configfile", str(TEST_CONFIG),
        )  # fmt: skip
        assert [rule for rule, _ in _submitted(out)] == ["sweep"]
        sweep_log = (workdir / "logs" / "sweep.log").read_text()
        assert f"to run on 2 workers of the cluster at {address}" in sweep_log, sweep_log
        assert _squeue_state(job) == "RUNNING"  # the same workers throughout
    finally:
        if client is not None:
            try:
                client.shutdown()  # scheduler and workers close; the workers' job ends
            except Exception:
                pass
            client.close()
        if job:
            try:
                _wait(lambda: _squeue_state(job) not in {"RUNNING", "PENDING"}, 60, "workers' end")
            except AssertionError:
                pass
            _scancel(job)
        try:
            scheduler.wait(30)
        except subprocess.TimeoutExpired:
            os.killpg(scheduler.pid, signal.SIGKILL)
            scheduler.wait(10)
        log.close()
    name = "sweep.zarr"
    assert compare_store(local_run / "results" / name, workdir / "results" / name) == []
