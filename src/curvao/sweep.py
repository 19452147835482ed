"""The Sec. 3 sweep: one closed loop per (seeing, defocus, gain), run as dask tasks.

Work is split into one task per (seeing, defocus): the task builds the sensor
once and runs the loops of every gain in lockstep (they share the turbulence and
one mirror product per iteration, :func:`curvao.loop.run_closed_loops`). Results go
into a *work store* (a Zarr store filled with NaN and a ``done`` flag per task) as
tasks finish, each task into its own chunks, data first and the flag last. Restarting
the sweep reopens the work store, keeps every task whose flag is set, and runs only the others:
because every loop draws its noise from a seed derived from the master seed and
its own (seeing, defocus, gain), the result does not depend on which tasks ran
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

The sweep can also be run in parts, a subset of the seeing values each (``seeing_indices``,
used by Snakemake when ``sweep.split`` is ``seeing``); :func:`merge_parts` combines the
finished part stores into the store a single run writes, bit for bit.
"""

from __future__ import annotations

import logging
import os
import tempfile
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import xarray as xr

from .bank import select_defocus
from .cluster import make_client, scheduler_settings
from .config import config_hash, stage_hash, sweep_axes
from .fft import FFTProbe
from .simulate import run_loops
from .stages import StageClock
from .system import System
from .wfs import CurvatureSensor

log = logging.getLogger("curvao.sweep")

#: Variables of the sweep store with dims (seeing, defocus, gain).
RESULT_VARIABLES: dict[str, tuple[str, str, str]] = {
    "strehl": ("1", "long-exposure Strehl at the imaging wavelength", "float64"),
    "residual_rms": (
        "rad",
        "residual phase rms at the sensing wavelength, mean over kept iterations",
        "float64",
    ),
    "turbulence_rms": (
        "rad",
        "uncorrected phase rms at the sensing wavelength, mean over kept iterations",
        "float64",
    ),
    "dm_phase_variance": (
        "rad2",
        "mirror phase (2 k I V) spatial variance at the sensing wavelength, mean over kept "
        "iterations",
        "float64",
    ),
    "diverged": (
        "1",
        "loop diverged: final residual rms above sweep.divergence_ratio x open-loop rms, or "
        "stopped early (sweep.abort_ratio)",
        "bool",
    ),
}
FILL = {"float64": np.nan, "bool": False}


def loop_summary(res, divergence_ratio: float) -> dict[str, float | bool]:
    """Reduce a :class:`curvao.loop.LoopResult` to the sweep's per-loop numbers."""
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
) -> dict[str, np.ndarray]:
    """All gains of one (seeing, defocus): arrays of shape (n_gain,) per variable of
    :data:`RESULT_VARIABLES`, and ``iterations_run`` (iterations each loop ran: all, or
    fewer where it was stopped early; not stored). ``sensor``, ``progress`` and
    ``clock`` as :func:`curvao.simulate.run_loops`."""
    ratio = float(system.cfg["sweep"]["divergence_ratio"])
    abort = system.cfg["sweep"].get("abort_ratio")
    results = run_loops(
        system,
        cmat,
        seeing,
        defocus,
        gains,
        sensor=sensor,
        abort_ratio=None if abort is None else float(abort),
        progress=progress,
        clock=clock,
    )
    rows = [loop_summary(res, ratio) for res in results]
    out = {k: np.array([r[k] for r in rows]) for k in RESULT_VARIABLES}
    out["iterations_run"] = np.array(
        [r.strehl_series.size if r.aborted_at is None else r.aborted_at for r in results]
    )
    return out


# ---------------------------------------------------------------------------
# worker side: inputs loaded once per worker process


_INPUTS: dict[tuple[str, str, str], tuple[System, xr.Dataset]] = {}


def _worker_inputs(system_path: str, bank_path: str, cfg: dict) -> tuple[System, xr.Dataset]:
    """System and bank, read from the stores once per worker process and configuration.

    The stores are read in this thread (dask's synchronous scheduler): inside a dask worker
    ``.load()`` would otherwise send the chunk reads to the cluster as sub-tasks and wait
    for them from a task, which costs a round trip per chunk and can stall a cluster whose
    threads are all waiting.
    """
    import dask

    from .store import open_store

    key = (system_path, bank_path, config_hash(cfg))
    if key not in _INPUTS:
        _INPUTS.clear()
        with dask.config.set(scheduler="synchronous"):
            system = System.from_dataset(open_store(system_path).load(), cfg)
            bank = open_store(bank_path).load()
        _INPUTS[key] = (system, bank)
    return _INPUTS[key]


def worker_task(
    system_path: str, bank_path: str, cfg: dict, i: int, j: int
) -> tuple[int, int, dict[str, np.ndarray], float, float, dict[str, float]]:
    """Dask task: run task (i, j) from the stores.

    Returns
    -------
    i, j : int
    results : dict
        As :func:`run_task`.
    seconds : float
        Wall time of the task on its worker [s], less the FFT timing below.
    fft_seconds : float
        What the task's transforms alone take [s]: one iteration's, timed on this worker
        in about eleven bursts of 5 through the task (:class:`curvao.fft.FFTProbe`, ~0.3 % of
        its time), times the loop iterations the task ran. ``seconds / fft_seconds`` is
        the task's overhead over its FFT floor, both measured in the same minutes on the
        same core, so it holds where the machine's speed drifts.
    stages : dict of str to float
        The loops' seconds [s] by stage (:mod:`curvao.stages`), the FFT timing left out.
    """
    t0 = time.perf_counter()
    system, bank = _worker_inputs(system_path, bank_path, cfg)
    seeing, defocus, gains = sweep_axes(cfg)
    cmat = np.asarray(select_defocus(bank, float(defocus[j]))["command_matrix"].values)
    sensor = system.sensor(float(defocus[j]))
    n_it = int(cfg["loop"]["iterations"])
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
    )
    fft_seconds = probe.seconds() * float(out["iterations_run"].sum())
    clock.take_off("other", probe.spent - burst)
    return i, j, out, time.perf_counter() - t0 - probe.spent, fft_seconds, dict(clock.seconds)


def stage_shares(seconds: dict[str, float]) -> str:
    """``"fft_inverse 45.1 %, fft_forward 21.0 %, ..."``: each stage's share of the
    seconds booked (:mod:`curvao.stages`), largest first."""
    total = sum(seconds.values())
    if total <= 0:
        return "nothing booked"
    ranked = sorted(seconds.items(), key=lambda kv: -kv[1])
    return ", ".join(f"{name} {100 * sec / total:.1f} %" for name, sec in ranked)


# ---------------------------------------------------------------------------
# the work store


def _coords(cfg: dict) -> dict:
    seeing, defocus, gains = sweep_axes(cfg)
    return {
        "seeing": ("seeing", seeing, {"units": "arcsec", "long_name": "seeing FWHM at 0.5 um"}),
        "defocus": (
            "defocus",
            defocus,
            {"units": "m", "long_name": "defocus distance l in the f/60 beam"},
        ),
        "gain": ("gain", gains, {"units": "1", "long_name": "integrator gain"}),
    }


def empty_sweep_dataset(cfg: dict) -> xr.Dataset:
    """The sweep dataset filled with fill values (NaN / False) and ``done = False``."""
    seeing, defocus, gains = sweep_axes(cfg)
    shape = (seeing.size, defocus.size, gains.size)
    data = {}
    for name, (units, long_name, dtype) in RESULT_VARIABLES.items():
        data[name] = (
            ("seeing", "defocus", "gain"),
            np.full(shape, FILL[dtype], dtype=dtype),
            {"units": units, "long_name": long_name},
        )
    data["done"] = (
        ("seeing", "defocus"),
        np.zeros(shape[:2], dtype=bool),
        {"units": "1", "long_name": "task (all gains of a seeing and defocus) finished"},
    )
    loop = cfg["loop"]
    return xr.Dataset(
        data,
        coords=_coords(cfg),
        attrs={
            "title": "curvao Sec. 3 sweep: closed loops over seeing x defocus x gain",
            "iterations": int(loop["iterations"]),
            "discard_iterations": int(loop["discard_iterations"]),
            "magnitude": float(cfg["source"]["magnitude"]),
            "science_wavelength_m": float(loop["science_wavelength_m"]),
            "sensing_wavelength_m": float(cfg["wfs"]["wavelength_m"]),
            "rate_hz": float(loop["rate_hz"]),
            "divergence_ratio": float(cfg["sweep"]["divergence_ratio"]),
        },
    )


def _part_attr(seeing_indices: Sequence[int] | None) -> list[int] | None:
    return None if seeing_indices is None else [int(i) for i in seeing_indices]


def open_or_create_work_store(
    path: Path, cfg: dict, seeing_indices: Sequence[int] | None = None
) -> np.ndarray:
    """Open the work store if it belongs to this configuration, else (re)create it.

    Parameters
    ----------
    path : Path
        The work store.
    cfg : dict
        Validated configuration.
    seeing_indices : sequence of int, optional
        Part of the sweep: only these seeing values (indices into the sweep's seeing axis,
        ascending). The store then covers these rows only and records them in its
        ``seeing_indices`` attribute. None: the whole sweep.

    Returns
    -------
    ndarray of bool, shape (n_seeing of the store, n_defocus)
        The ``done`` flags.
    """
    import zarr
    import zarr.errors

    from .store import provenance

    want = stage_hash(cfg, "sweep")
    part = _part_attr(seeing_indices)
    if path.exists():
        try:
            group = zarr.open_group(str(path), mode="r")
            attrs = group.attrs.asdict()
            if attrs.get("stage_hash") == want and attrs.get("seeing_indices") == part:
                done = np.asarray(group["done"][...])
                log.info("resuming %s: %d of %d tasks already done", path, done.sum(), done.size)
                return done
            log.info("%s belongs to another configuration or part: starting afresh", path)
        except Exception as err:  # unreadable leftovers: start afresh
            log.info("%s unreadable (%s): starting afresh", path, err)
    ds = empty_sweep_dataset(cfg)
    if part is not None:
        ds = ds.isel(seeing=part)
        ds.attrs["seeing_indices"] = part
    ds.attrs.update(provenance(cfg, "sweep"))
    n_gain = ds.sizes["gain"]
    encoding = {name: {"chunks": (1, 1, n_gain)} for name in RESULT_VARIABLES}
    encoding["done"] = {"chunks": (1, 1)}
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        # consolidated metadata is deliberate (the project's one policy), see curvao.store
        warnings.filterwarnings(
            "ignore", message="Consolidated metadata", category=zarr.errors.ZarrUserWarning
        )
        ds.to_zarr(str(path), mode="w", consolidated=True, encoding=encoding, zarr_format=3)
    return np.zeros((ds.sizes["seeing"], ds.sizes["defocus"]), dtype=bool)


def write_task(path: Path, i: int, j: int, result: dict[str, np.ndarray]) -> None:
    """Write one task's values into its own chunks, then set its ``done`` flag.

    ``i`` is the row of the store (the seeing index within a part store).
    """
    import zarr

    group = zarr.open_group(str(path), mode="r+")
    for name in RESULT_VARIABLES:
        group[name][i, j, :] = result[name]
    group["done"][i, j] = True


# ---------------------------------------------------------------------------
# driver


def _probe_worker(paths: list[str]) -> dict:
    """Run on each worker of an existing cluster before the sweep (see :func:`_check_workers`)."""
    import curvao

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
    import curvao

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


def task_order(cfg: dict, todo: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Expensive tasks (small defocus: large Fresnel grid) first, for load balance."""
    _, defocus, _ = sweep_axes(cfg)
    return sorted(todo, key=lambda ij: (defocus[ij[1]], ij[0]))


def _check_seeing_indices(cfg: dict, seeing_indices: Sequence[int] | None) -> np.ndarray:
    n_seeing = sweep_axes(cfg)[0].size
    if seeing_indices is None:
        return np.arange(n_seeing)
    rows = np.asarray([int(i) for i in seeing_indices], dtype=int)
    if rows.size == 0 or np.any(np.diff(rows) <= 0) or rows[0] < 0 or rows[-1] >= n_seeing:
        raise ValueError(
            f"seeing_indices must be ascending indices in 0..{n_seeing - 1}, got {list(rows)}"
        )
    return rows


def run_sweep(
    system_path: str | Path,
    bank_path: str | Path,
    cfg: dict,
    work_path: str | Path,
    n_workers: int = 1,
    max_tasks: int | None = None,
    report: Callable[[str], None] | None = None,
    seeing_indices: Sequence[int] | None = None,
) -> np.ndarray:
    """Run (or resume) the sweep into the work store.

    Parameters
    ----------
    system_path, bank_path : path
        The system and bank stores. On an existing dask cluster the workers open them at
        the same (absolute) path, so they must be on a shared file system.
    cfg : dict
        Validated configuration.
    work_path : path
        Work store (created or resumed).
    n_workers : int
        Worker processes of the LocalCluster (ignored with a scheduler address, see
        :func:`scheduler_address`).
    max_tasks : int, optional
        Stop after this many new tasks (used to test resuming).
    report : callable, optional
        Receives progress lines (called in this process, after each task is stored).
    seeing_indices : sequence of int, optional
        Run only these seeing values (ascending indices of the sweep's seeing axis) into a
        part store; see :func:`merge_parts`. None: the whole sweep.

    Returns
    -------
    ndarray of bool, shape (n_seeing of the store, n_defocus)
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
    rows = _check_seeing_indices(cfg, seeing_indices)
    address, security = scheduler_settings(cfg)  # a bad TLS setting stops here
    done = open_or_create_work_store(work_path, cfg, seeing_indices)
    row_of = {int(i): k for k, i in enumerate(rows)}
    todo = task_order(
        cfg, [(int(rows[k]), int(j)) for k, j in zip(*np.nonzero(~done), strict=True)]
    )
    if max_tasks is not None:
        todo = todo[:max_tasks]
    total = done.size
    if not todo:
        report(f"sweep: {int(done.sum())}/{total} tasks done, nothing to run")
        return done
    from dask.distributed import as_completed

    client, cluster = make_client(n_workers, address, security)
    try:
        if address:
            workers = _check_workers(client, [system_path, bank_path])
            where = f"{workers} workers of the cluster at {address} (now)"
        else:
            where = f"{n_workers} local workers"
        report(f"sweep: {int(done.sum())}/{total} tasks done, {len(todo)} to run on {where}")
        h = stage_hash(cfg, "sweep")
        futures = [
            client.submit(
                worker_task,
                system_path,
                bank_path,
                cfg,
                i,
                j,
                key=f"curvao-sweep-{i}-{j}-{h}",
                pure=False,
            )
            for i, j in todo
        ]
        t0 = time.perf_counter()
        finished = 0
        task_s = fft_s = 0.0
        stage_s: dict[str, float] = {}
        failed: list[str] = []
        for fut in as_completed(futures):
            try:
                # a result lost with its worker after completion ("lost") is recomputed by
                # the scheduler; result() waits for that
                i, j, result, seconds, fft_seconds, stages = fut.result()
            except Exception as err:  # the task's own error, KilledWorker, CancelledError
                why = f"{type(err).__name__}: {err}"
                failed.append(f"{fut.key}: {why}")
                report(f"sweep: task {fut.key} failed ({why})")
                continue
            write_task(work_path, row_of[i], j, result)
            done[row_of[i], j] = True
            fut.release()
            finished += 1
            task_s += seconds
            fft_s += fft_seconds
            for name, sec in stages.items():
                stage_s[name] = stage_s.get(name, 0.0) + sec
            elapsed = time.perf_counter() - t0
            left = len(todo) - finished - len(failed)
            eta = elapsed / finished * left
            report(
                f"sweep: task seeing[{i}] defocus[{j}] in {seconds:.1f} s "
                f"({seconds / fft_seconds:.2f}x its FFTs alone); "
                f"{int(done.sum())}/{total} done, elapsed {elapsed:.0f} s, eta {eta:.0f} s"
            )
        if finished:
            report(
                f"sweep: {finished} tasks ran {task_s:.0f} core-s in {elapsed:.0f} s; "
                f"their FFTs alone, timed beside each task, {fft_s:.0f} core-s "
                f"({task_s / fft_s:.2f}x)"
            )
            report(f"sweep: the loops' time by stage: {stage_shares(stage_s)}")
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if failed:
        raise RuntimeError(
            f"{len(failed)} sweep tasks failed (the {finished} others are stored in "
            f"{work_path}; rerun to resume):\n  " + "\n  ".join(failed)
        )
    return done


def finalize(work_path: str | Path, out_path: str | Path, cfg: dict) -> xr.Dataset:
    """Copy a complete work store into the final sweep store (atomic) and return it.

    A part work store (see ``seeing_indices`` of :func:`run_sweep`) gives a part store.
    """
    from .store import open_store, provenance, write_store

    ds = xr.open_zarr(str(work_path), consolidated=False).load()
    if not bool(ds["done"].all()):
        missing = int((~ds["done"]).sum())
        raise RuntimeError(f"{work_path}: {missing} sweep tasks are not done; rerun to resume")
    ds.attrs.update(provenance(cfg, "sweep"))
    write_store(ds, out_path)
    return open_store(out_path)


# ---------------------------------------------------------------------------
# parts: the sweep split by seeing (Snakemake, sweep.split = seeing)


def part_labels(cfg: dict) -> list[str]:
    """File-name labels of the per-seeing parts: zero-padded seeing indices ("00", "01" ...)."""
    n_seeing = sweep_axes(cfg)[0].size
    width = max(2, len(str(n_seeing - 1)))
    return [f"{i:0{width}d}" for i in range(n_seeing)]


def merge_parts(part_paths: Sequence[str | Path], out_path: str | Path, cfg: dict) -> xr.Dataset:
    """Combine finished part stores into the sweep store a single run writes.

    Each part must come from this configuration's sweep (same ``stage_hash``), be complete
    and cover its ``seeing_indices``; together the parts must cover every seeing value once.
    The values are copied unchanged into a work store of the whole sweep, which is then
    finalized as an unsplit run is (:func:`finalize`), so the result equals that run's
    store bit for bit; the provenance attributes record the configuration and time of the
    merge.

    Parameters
    ----------
    part_paths : sequence of path
        Part stores (any order).
    out_path : path
        The sweep store to write (atomically).
    cfg : dict
        Validated configuration.

    Returns
    -------
    xarray.Dataset
        The merged store, opened lazily.
    """
    from .store import open_store

    seeing, defocus, gains = sweep_axes(cfg)
    want = stage_hash(cfg, "sweep")
    owner: dict[int, str] = {}
    parts = []
    for path in part_paths:
        ds = open_store(path)
        rows = ds.attrs.get("seeing_indices")
        if ds.attrs.get("stage") != "sweep" or ds.attrs.get("stage_hash") != want:
            raise ValueError(f"{path}: not a part of this configuration's sweep")
        if rows is None:
            raise ValueError(f"{path}: a whole sweep store, not a part (no seeing_indices)")
        if not bool(ds["done"].all()):
            raise ValueError(f"{path}: part store with unfinished tasks")
        if not (
            np.array_equal(ds["seeing"].values, seeing[rows])
            and np.array_equal(ds["defocus"].values, defocus)
            and np.array_equal(ds["gain"].values, gains)
        ):
            raise ValueError(f"{path}: coordinates differ from the configured sweep axes")
        for i in rows:
            if i in owner:
                raise ValueError(f"seeing[{i}] is in both {owner[i]} and {path}")
            owner[int(i)] = str(path)
        parts.append((rows, ds))
    missing = sorted(set(range(seeing.size)) - set(owner))
    if missing:
        raise ValueError(f"no part store holds seeing indices {missing}")
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=f".{out_path.name}.merge-", dir=out_path.parent) as d:
        work = Path(d) / "sweep.zarr"
        open_or_create_work_store(work, cfg)
        for rows, ds in parts:
            values = {name: ds[name].values for name in RESULT_VARIABLES}
            for k, i in enumerate(rows):
                for j in range(defocus.size):
                    write_task(work, int(i), j, {n: v[k, j] for n, v in values.items()})
            ds.close()
        return finalize(work, out_path, cfg)
