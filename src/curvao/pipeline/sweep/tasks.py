"""The Sec. 3 sweep: one closed loop per (realisation, seeing, defocus, gain), as dask tasks.

Work is split into one task per (realisation, seeing, defocus): the task builds the sensor
once and runs the loops of every gain in lockstep (they share the turbulence and
one mirror product per iteration, :func:`curvao.control.loop.run_closed_loops`). Results go
into a *work store* (a Zarr store filled with NaN and a ``done`` flag per task) as
tasks finish, each task into its own chunks, data first and the flag last. Restarting
the sweep reopens the work store, keeps every task whose flag is set, and runs only the others:
because every loop draws its noise from a seed derived from the master seed and
its own (realisation, seeing, defocus, gain), the result does not depend on which tasks ran
before an interruption, on their order, or on the number of workers. When all
tasks are done the work store is copied into the final product atomically.

A reader may open the work store at any time (``xarray.open_zarr``): values
where ``done`` is False are the fill value NaN.

Where the tasks run: a ``LocalCluster`` by default, or an existing dask cluster whose
scheduler address is ``sweep.scheduler_address`` or ``DASK_SCHEDULER_ADDRESS``. Tasks are
pure functions of (stores, configuration, seeing, defocus) with no side effect: only the
client writes results, as they arrive. A worker that dies mid-task therefore costs only a
rerun of that task elsewhere (dask's scheduler reschedules it, up to
``distributed.scheduler.allowed-failures`` deaths per task, 3 by default), and a task run
twice gives the same numbers.

Realisations (:mod:`curvao.seeds`): realisation 0 runs the whole grid; every other
one, per seeing, a defocus window around realisation 0's optimum, planned from the stored
results as they come (:func:`curvao.pipeline.sweep.store.needed_tasks`), so its tasks start as soon
as realisation 0's row of that seeing is finished.

The sweep can also be run in parts, one (realisation, seeing) each (``seeing_indices``
and ``realizations``, used by Snakemake when ``sweep.split`` is ``seeing``);
:func:`curvao.pipeline.sweep.store.merge_parts` combines the finished part stores into the store a
single run writes, bit for bit. The stores themselves are described in
:mod:`curvao.pipeline.sweep.store`.
"""

from __future__ import annotations

import itertools
import logging
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

import curvao
from curvao.compute.fft import FFTProbe
from curvao.compute.lapclock import StageClock
from curvao.config.hashing import config_hash
from curvao.config.settings import Settings
from curvao.pipeline.runner.cluster import scheduler_settings
from curvao.pipeline.runner.loop_runs import run_loops
from curvao.pipeline.runner.tasks import TaskRunner, WorkerInputs, fft_floor_seconds, worker_cached
from curvao.pipeline.sweep.store import (
    RESULT_VARIABLES,
    finalize,
    merge_parts,
    needed_tasks,
    open_or_create_work_store,
    part_hash,
    part_labels,
    read_state,
    write_task,
)
from curvao.system import System, for_realization, fresnel_grids
from curvao.wfs.curvature import CurvatureSensor

log = logging.getLogger("curvao.pipeline.sweep.tasks")


def loop_summary(res, divergence_ratio: float) -> dict[str, float | bool]:
    """Reduce a :class:`curvao.control.loop.LoopResult` to the sweep's per-loop numbers."""
    aborted = getattr(res, "aborted_at", None)
    n = res.residual_rms.size if aborted is None else aborted
    kept = slice(min(res.discard, n - 1), n)
    tail = slice(max(kept.start, n - max(1, n // 10)), n)
    final_res = float(np.mean(res.residual_rms[tail]))
    final_turb = float(np.mean(res.turbulence_rms[tail]))
    return {
        "strehl": float(res.strehl),
        "residual_rms": float(np.mean(res.residual_rms[kept])),
        "turbulence_rms": float(np.mean(res.turbulence_rms[kept])),
        "dm_phase_variance": float(np.mean(res.mirror_variance[kept])),
        "diverged": bool(
            aborted is not None
            or not np.isfinite(final_res)
            or final_res > divergence_ratio * final_turb
        ),
    }


def run_task(
    system: System,
    cmat: np.ndarray,
    seeing: float,
    defocus: float,
    gains: np.ndarray,
    sensor: CurvatureSensor | None = None,
    progress: Callable[[int, int], None] | None = None,
    clock: StageClock | None = None,
    realization: int = 0,
) -> dict[str, np.ndarray]:
    """All gains of one (seeing, defocus) of a realisation: arrays of shape (n_gain,) per
    variable of :data:`RESULT_VARIABLES`, and ``iterations_run`` (iterations each loop ran: all, or
    fewer where it was stopped early; not stored). ``sensor``, ``progress`` and
    ``clock`` as :func:`curvao.pipeline.runner.loop_runs.run_loops`; ``system`` holds the
    realisation's
    screen (:meth:`curvao.pipeline.runner.tasks.WorkerInputs.system_of`)."""
    ratio = system.settings.sweep.divergence_ratio
    results = run_loops(
        system,
        cmat,
        seeing,
        defocus,
        gains,
        sensor=sensor,
        abort_ratio=system.settings.sweep.abort_ratio,
        progress=progress,
        clock=clock,
        realization=realization,
    )
    rows = [loop_summary(res, ratio) for res in results]
    out = {k: np.array([r[k] for r in rows]) for k in RESULT_VARIABLES}
    out["iterations_run"] = np.array(
        [r.strehl_series.size if r.aborted_at is None else r.aborted_at for r in results]
    )
    return out


# ---------------------------------------------------------------------------
# worker side: inputs loaded once per worker process


def sweep_inputs(system_path: str, bank_path: str, settings: Settings) -> WorkerInputs:
    """The Sec. 3 system and bank, read once per worker process and configuration, and the
    systems on the other realisations' screens (:func:`curvao.system.for_realization`),
    kept for the next tasks (:func:`curvao.pipeline.runner.tasks.worker_cached`). Keyed, as the
    Sec. 4 inputs, by the whole settings: a derived settings object keeps its parent's
    hashes, so the hash alone could hand it its parent's inputs."""
    key = (system_path, bank_path, settings)
    return worker_cached(
        "sweep", key, lambda: WorkerInputs.read(system_path, bank_path, settings, for_realization)
    )


def worker_task(
    system_path: str, bank_path: str, settings: Settings, r: int, i: int, j: int
) -> tuple[int, int, int, dict[str, np.ndarray], float, float, dict[str, float]]:
    """Dask task: run task (realisation r, seeing i, defocus j) from the stores.

    Returns
    -------
    r, i, j : int
    results : dict
        As :func:`run_task`.
    seconds : float
        Wall time of the task on its worker [s], less the FFT timing below.
    fft_seconds : float
        What the task's transforms alone take [s]: one iteration's, timed on this worker
        in about eleven bursts of 5 through the task (:class:`curvao.compute.fft.FFTProbe`, ~0.3 %
        of
        its time), times the loop iterations the task ran. ``seconds / fft_seconds`` is
        the task's overhead over its FFT floor, both measured in the same minutes on the
        same core, so it holds where the machine's speed drifts.
    stages : dict of str to float
        The loops' seconds [s] by stage (:mod:`curvao.compute.lapclock`), the FFT timing left out.
    """
    t0 = time.perf_counter()
    inputs = sweep_inputs(system_path, bank_path, settings)
    system = inputs.system_of(r)
    seeing, defocus, gains = settings.sweep.axes()
    cmat = inputs.command_matrix(float(defocus[j]))
    sensor = system.sensor(float(defocus[j]))
    n_it = settings.loop.iterations
    probe = FFTProbe(sensor.fft_engine, every=max(n_it // 10, 1), repeats=5)
    probe.burst()
    burst = probe.spent  # before the loops, so not on the clock
    clock = StageClock()
    out = run_task(
        system,
        cmat,
        float(seeing[i]),
        float(defocus[j]),
        gains,
        sensor=sensor,
        progress=probe,
        clock=clock,
        realization=r,
    )
    fft_seconds = probe.seconds() * float(out["iterations_run"].sum())
    clock.take_off("other", probe.spent - burst)
    return r, i, j, out, time.perf_counter() - t0 - probe.spent, fft_seconds, dict(clock.seconds)


def stage_shares(seconds: dict[str, float]) -> str:
    """``"fft_inverse 45.1 %, fft_forward 21.0 %, ..."``: each stage's share of the
    seconds booked (:mod:`curvao.compute.lapclock`), largest first."""
    total = sum(seconds.values())
    if total <= 0:
        return "nothing booked"
    ranked = sorted(seconds.items(), key=lambda kv: -kv[1])
    return ", ".join(f"{name} {100 * sec / total:.1f} %" for name, sec in ranked)


# ---------------------------------------------------------------------------
# driver


def _probe_worker(paths: list[str]) -> dict:
    """Run on each worker of an existing cluster before the sweep (see :func:`_check_workers`)."""

    return {
        "curvao_version": curvao.__version__,
        "missing": [p for p in paths if not Path(p).exists()],
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
    }


def _check_workers(client, paths: list[str]) -> int:
    """Check the workers connected now: curvao importable at our version, stores readable.

    Returns the number of workers. Workers that join later are not checked; a task that
    fails on one of them fails the sweep with that worker's error.
    """

    replies = client.run(_probe_worker, paths, on_error="return")
    problems = []
    for worker, reply in sorted(replies.items()):
        if isinstance(reply, BaseException):
            problems.append(f"{worker}: cannot run curvao ({type(reply).__name__}: {reply})")
        elif reply["curvao_version"] != curvao.__version__:
            problems.append(
                f"{worker}: curvao {reply['curvao_version']}, the client has {curvao.__version__}"
            )
        elif reply["missing"]:
            problems.append(
                f"{worker}: cannot see {', '.join(reply['missing'])} (the stores must be on a "
                "file system shared by the client and the workers, at the same path)"
            )
        elif reply["omp_num_threads"] != "1":
            log.warning(
                "%s: OMP_NUM_THREADS=%s; start workers with one BLAS thread (dask's nanny "
                "does, or set OMP_NUM_THREADS=1) for results identical to a local run",
                worker,
                reply["omp_num_threads"],
            )
    if problems:
        raise RuntimeError("dask workers not usable for the sweep:\n  " + "\n  ".join(problems))
    return len(replies)


def task_cost(settings: Settings, tasks: Sequence[tuple[int, int, int]]) -> dict[int, int]:
    """Loop iterations of ``tasks`` (realisation, seeing, defocus) per Fresnel grid [px]."""

    _, defocus, gains = settings.sweep.axes()
    grids = fresnel_grids(settings)
    per_task = settings.loop.iterations * gains.size
    out: dict[int, int] = {}
    for _, _, j in tasks:
        n = grids.get(float(defocus[j]), 0)  # 0: not a defocus of the bank (the task fails)
        out[n] = out.get(n, 0) + per_task
    return dict(sorted(out.items()))


def describe_cost(settings: Settings, tasks: Sequence[tuple[int, int, int]], workers: int) -> str:
    """One line: the tasks' loop iterations per grid and, where the FFT plans recorded
    their time per iteration (``results/fft_plans.json``), the FFT floor on ``workers``."""

    cost = task_cost(settings, tasks)
    parts = ", ".join(f"{n} px: {it / 1e6:.2f} M" for n, it in cost.items())
    line = f"{len(tasks)} tasks, loop iterations by grid {parts}"
    floor = fft_floor_seconds(cost, workers)
    if floor is not None:
        line += (
            f"; FFT floor {floor / 3600:.2f} h on {workers} workers (the loops take about "
            "1.4-1.8x their FFTs)"
        )
    return line


def planned_cost(settings: Settings, workers: int) -> str:
    """One line: what the whole sweep of a configuration will cost, before any of it runs.

    Realisation 0 runs every (seeing, defocus); each further realisation a window of up
    to ``2 realizations.sweep_window + 1`` defocus values around realisation 0's optimum
    at each seeing, which is not known yet: it is counted as that share of realisation
    0's loops at every grid. The time is the FFT floor where ``results/fft_plans.json``
    records this machine's transforms (:func:`describe_cost`); the loops take 1.4-1.8
    times as long.
    """
    seeing, defocus, _ = settings.sweep.axes()
    first = [(0, i, j) for i in range(seeing.size) for j in range(defocus.size)]
    window = min(2 * settings.realizations.sweep_window + 1, defocus.size)
    share = 1 + (settings.realizations.count - 1) * window / defocus.size
    cost = {n: round(it * share) for n, it in task_cost(settings, first).items()}
    parts = ", ".join(f"{n} px: {it / 1e6:.2f} M" for n, it in cost.items())
    later = (
        "the whole grid in each"
        if window == defocus.size
        else f"windows of {window} after the first"
    )
    line = (
        f"the sweep: {settings.realizations.count} realisations of {seeing.size} seeing x "
        f"{defocus.size} defocus values ({later}), loop iterations by Fresnel grid {parts}"
    )

    floor = fft_floor_seconds(cost, workers)
    if floor is None:
        return line + (
            "; for a time on this machine, `snakemake -j2 results/fft_plans.json` (with the "
            "same --configfile) times its transforms"
        )
    return line + (
        f"; on {workers} worker{'s' if workers != 1 else ''} the transforms alone take "
        f"{floor / 3600:.2f} h, the loops about {1.4 * floor / 3600:.1f}-{1.8 * floor / 3600:.1f} h"
    )


def task_order(settings: Settings, todo: list[tuple[int, int, int]]) -> list[tuple[int, int, int]]:
    """Expensive tasks (small defocus: large Fresnel grid) first, for load balance; then
    by realisation and seeing."""
    _, defocus, _ = settings.sweep.axes()
    return sorted(todo, key=lambda t: (defocus[t[2]], t[0], t[1]))


def _check_indices(values: Sequence[int] | None, n: int, what: str) -> list[int]:
    if values is None:
        return list(range(n))
    rows = [int(i) for i in values]
    if (
        not rows
        or any(b <= a for a, b in itertools.pairwise(rows))
        or not (0 <= rows[0] and rows[-1] < n)
    ):
        raise ValueError(f"{what} must be ascending indices in 0..{n - 1}, got {rows}")
    return rows


def run_sweep(
    system_path: str | Path,
    bank_path: str | Path,
    settings: Settings,
    work_path: str | Path,
    n_workers: int = 1,
    max_tasks: int | None = None,
    report: Callable[[str], None] | None = None,
    seeing_indices: Sequence[int] | None = None,
    realizations: Sequence[int] | None = None,
    reference: np.ndarray | None = None,
) -> np.ndarray:
    """Run (or resume) the sweep into the work store.

    Parameters
    ----------
    system_path, bank_path : path
        The system and bank stores. On an existing dask cluster the workers open them at
        the same (absolute) path, so they must be on a shared file system.
    settings : Settings
        The configuration.
    work_path : path
        Work store (created or resumed).
    n_workers : int
        Worker processes of the LocalCluster (ignored with a scheduler address, see
        :func:`curvao.pipeline.runner.cluster.scheduler_address`).
    max_tasks : int, optional
        Stop after this many new tasks (used to test resuming).
    report : callable, optional
        Receives progress lines (called in this process, after each task is stored).
    seeing_indices, realizations : sequence of int, optional
        Run only these seeing values and realisations (ascending) into a part store; see
        :func:`curvao.pipeline.sweep.store.merge_parts`. None: all of them.
    reference : ndarray of int, optional
        Realisation 0's best defocus index per seeing of the store (a part without
        realisation 0, see :func:`curvao.pipeline.sweep.store.reference_from_part`).

    Returns
    -------
    ndarray of bool, shape (n_real, n_seeing of the store, n_defocus)
        The ``done`` flags at the end.

    Raises
    ------
    RuntimeError
        If tasks failed (e.g. dask's ``KilledWorker`` after too many worker deaths). The
        other tasks are still run and stored; a rerun resumes with the failed ones.
    """
    work_path = Path(work_path)
    system_path = str(Path(system_path).absolute())
    bank_path = str(Path(bank_path).absolute())
    report = report or log.info
    rows = _check_indices(seeing_indices, len(settings.sweep.seeing_arcsec), "seeing_indices")
    reals = _check_indices(realizations, settings.realizations.count, "realizations")
    if 0 not in reals and reference is None:
        raise ValueError("a part without realisation 0 needs realisation 0's optimum (reference)")
    half = settings.realizations.sweep_window
    address, security = scheduler_settings(settings)  # a bad TLS setting stops here
    open_or_create_work_store(work_path, settings, rows, reals)

    def plan() -> list[tuple[int, int, int]]:
        done, strehl = read_state(work_path)
        return needed_tasks(done, strehl, reals, reference, half)[0]

    todo = task_order(settings, plan())
    done, _ = read_state(work_path)
    if not todo:
        report(f"sweep: {int(done.sum())} tasks done, nothing to run")
        return done
    runner = TaskRunner(n_workers, (address, security), in_process=False).start()
    client = runner.client
    h = config_hash({"parts": [part_hash(settings, r) for r in reals]})
    submitted: set[tuple[int, int, int]] = set()
    budget = [len(todo) + 10**9 if max_tasks is None else int(max_tasks)]

    def submit(tasks):
        futures = []
        for a, i, j in tasks:
            if (a, i, j) in submitted or budget[0] <= 0:
                continue
            submitted.add((a, i, j))
            budget[0] -= 1
            futures.append(
                runner.submit(
                    worker_task,
                    system_path,
                    bank_path,
                    settings,
                    reals[a],
                    rows[i],
                    j,
                    key=f"curvao-sweep-{reals[a]}-{rows[i]}-{j}-{h}",
                )
            )
        return futures

    try:
        if address:
            workers = _check_workers(client, [system_path, bank_path])
            where = f"{workers} workers of the cluster at {address} (now)"
        else:
            workers = n_workers
            where = f"{n_workers} local workers"
        report(
            f"sweep: {int(done.sum())} tasks done, {len(todo)} ready to run on {where}"
            + ("" if reals == [0] else " (more are planned as realisation 0's rows finish)")
        )
        report(f"sweep: estimated cost: {describe_cost(settings, todo, workers)}")
        row_of_r = {r: a for a, r in enumerate(reals)}
        row_of_i = {i: k for k, i in enumerate(rows)}
        pending = runner.as_completed(submit(todo))
        t0 = time.perf_counter()
        finished = 0
        task_s = fft_s = 0.0
        stage_s: dict[str, float] = {}
        failed: list[str] = []
        elapsed = 0.0
        for fut in pending:
            try:
                # a result lost with its worker after completion ("lost") is recomputed by
                # the scheduler; result() waits for that
                r, i, j, result, seconds, fft_seconds, stages = fut.result()
            except Exception as err:  # the task's own error, KilledWorker, CancelledError
                why = f"{type(err).__name__}: {err}"
                failed.append(f"{fut.key}: {why}")
                report(f"sweep: task {fut.key} failed ({why})")
                continue
            write_task(work_path, row_of_r[r], row_of_i[i], j, result)
            fut.release()
            finished += 1
            task_s += seconds
            fft_s += fft_seconds
            for name, sec in stages.items():
                stage_s[name] = stage_s.get(name, 0.0) + sec
            if not failed:
                for new in submit(task_order(settings, plan())):
                    pending.add(new)
            elapsed = time.perf_counter() - t0
            left = pending.count()
            eta = elapsed / finished * left / max(workers, 1) * min(workers, max(left, 1))
            report(
                f"sweep: task realization[{r}] seeing[{i}] defocus[{j}] in {seconds:.1f} s "
                f"({seconds / fft_seconds:.2f}x its FFTs alone); {finished} done here, "
                f"{left} queued, elapsed {elapsed:.0f} s, eta {eta:.0f} s for those queued"
            )
        if finished:
            report(
                f"sweep: {finished} tasks ran {task_s:.0f} core-s in {elapsed:.0f} s; "
                f"their FFTs alone, timed beside each task, {fft_s:.0f} core-s "
                f"({task_s / fft_s:.2f}x)"
            )
            report(f"sweep: the loops' time by stage: {stage_shares(stage_s)}")
    finally:
        runner.close()
    if failed:
        raise RuntimeError(
            f"{len(failed)} sweep tasks failed (the {finished} others are stored in "
            f"{work_path}; rerun to resume):\n  " + "\n  ".join(failed)
        )
    return read_state(work_path)[0]


__all__ = [
    "finalize",
    "loop_summary",
    "merge_parts",
    "open_or_create_work_store",
    "part_labels",
    "run_sweep",
    "run_task",
    "stage_shares",
    "sweep_inputs",
    "worker_task",
]
