"""Replay published loops with the code at hand and compare them with the published values.

A published run directory (:mod:`curvao.release.publish`) holds its configuration and its sweep.
:func:`replay_sweep` picks sweep tasks at random among the cheapest Fresnel grid,
rebuilds the system and those command matrices from the configuration (seconds), reruns
a few of each task's loops (several gains of one task run in lockstep, as the sweep runs
them; every loop of a lockstep batch gets the bits it gets in any other batch of at least
four loops, since the mirror product's GEMM computes each row alike), and compares each
loop's Strehl, residual rms and mirror-phase variance with the published ones.
:func:`replay_k3` does the same for one loop of the k3 stage (``k3.zarr``): a
realisation and a seeing at random, the loop at that seeing's (l0, g0), and its whole
mirror-phase variance and Strehl series compared.

Bit for bit is expected where the replay runs the published code (same ``package_tree``)
on the published kind of CPU with the published FFTW plans (``fftw-wisdom.json``);
elsewhere the transforms round differently, and the comparison allows
:data:`CROSS_MACHINE_RTOL`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from curvao.config.loading import load_settings
from curvao.config.settings import Settings
from curvao.control.bank import make_bank_entry
from curvao.pipeline.adaptive.k3 import run_k3_loop
from curvao.pipeline.adaptive.loops import adaptive_system
from curvao.pipeline.runner.loop_runs import run_loops
from curvao.pipeline.sweep.tasks import loop_summary
from curvao.store.origin import source_identity
from curvao.store.zarr_io import open_store
from curvao.system import System, for_realization, fresnel_grids, make_system_dataset

__all__ = [
    "CROSS_MACHINE_RTOL",
    "Replayed",
    "ReplayedSeries",
    "replay_in_process",
    "replay_k3",
    "replay_k3_in_process",
    "replay_sweep",
    "verify",
]

#: Relative tolerance of a replay that cannot be bit for bit (other CPU, other FFT plans):
#: ten times the largest difference (4.8e-5) measured between the two FFT back ends on 16
#: loops of the paper's system (analyses/replay_tolerance.py; docs/publishing.md).
CROSS_MACHINE_RTOL = 5e-4

COMPARED = ("strehl", "residual_rms", "dm_phase_variance")


@dataclass(frozen=True)
class Replayed:
    """One replayed loop: where it is in the sweep, and the published and replayed values."""

    realization: int
    seeing: float
    defocus: float
    gain: float
    published: dict[str, float]
    replayed: dict[str, float]

    def max_relative_difference(self) -> float:
        return max(
            abs(self.replayed[k] - self.published[k]) / max(abs(self.published[k]), 1e-300)
            for k in COMPARED
        )

    def identical(self) -> bool:
        return all(self.replayed[k] == self.published[k] for k in COMPARED)

    def where(self) -> str:
        return (
            f'sweep loop of realisation {self.realization}, seeing {self.seeing:g}", '
            f"l {self.defocus:g} m, g {self.gain:g}: published {self.published}, "
            f"replayed {self.replayed}"
        )


#: Series of a k3 loop compared by :func:`replay_k3`.
K3_COMPARED = ("mirror_variance", "strehl")


@dataclass(frozen=True)
class ReplayedSeries:
    """One replayed k3 loop: its settings and the published and replayed series."""

    realization: int
    seeing: float
    defocus: float
    gain: float
    published: dict[str, list[float]]
    replayed: dict[str, list[float]]

    def max_relative_difference(self) -> float:
        worst = 0.0
        for k in K3_COMPARED:
            a, b = np.asarray(self.published[k]), np.asarray(self.replayed[k])
            if a.shape != b.shape:
                return float("inf")
            rel = np.abs(b - a) / np.maximum(np.abs(a), 1e-300)
            worst = max(worst, float(np.max(rel, initial=0.0)))
        return worst

    def identical(self) -> bool:
        return all(
            np.array_equal(np.asarray(self.published[k]), np.asarray(self.replayed[k]))
            for k in K3_COMPARED
        )

    def where(self) -> str:
        return (
            f'k3 loop of realisation {self.realization}, seeing {self.seeing:g}", '
            f"l {self.defocus:g} m, g {self.gain:g}: largest relative difference "
            f"{self.max_relative_difference():.3g} over {len(self.published['strehl'])} "
            "iterations"
        )


def _cheapest_tasks(settings: Settings, sweep: xr.Dataset) -> list[tuple[int, int, int]]:

    grids = fresnel_grids(settings)
    defocus = sweep["defocus"].values
    size = np.array([grids[float(d)] for d in defocus])
    cheapest = np.flatnonzero(size == size.min())
    done = sweep["done"].values
    return [
        (a, i, int(j))
        for a in range(done.shape[0])
        for i in range(done.shape[1])
        for j in cheapest
        if done[a, i, j]
    ]


def _replay_environment(run_dir: Path, store: Path) -> dict[str, str]:
    """The environment of the run's jobs: one BLAS thread, the FFT back end and FFTW
    planner ``store`` names, and the run's FFTW plans."""

    backend = str(open_store(store).attrs.get("fft_backend", ""))
    env = {
        **os.environ,
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
    }
    if backend.startswith("scipy"):
        env["CURVAO_FFT"] = "scipy"
    elif backend.startswith("pyfftw"):
        env["CURVAO_FFT"] = "fftw"
        env["CURVAO_FFTW_PLANNER"] = backend.split(",")[1].strip()
    wisdom = run_dir / "fftw-wisdom.json"
    if wisdom.exists():
        env["CURVAO_FFTW_WISDOM"] = str(wisdom)
    return env


def _in_fresh_process(run_dir: Path, store: Path, args: list[str]) -> dict:
    import json
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "curvao.release.replay", str(run_dir), *args]
    env = _replay_environment(run_dir, store)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode:
        raise RuntimeError(f"replay of {run_dir} failed:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def replay_sweep(
    run_dir: str | Path,
    tasks: int = 2,
    gains_per_task: int = 4,
    seed: int | None = None,
    sweep: str | Path | None = None,
) -> tuple[list[Replayed], bool]:
    """:func:`replay_in_process` in a fresh Python process set up as the run's jobs were:
    one BLAS thread, the FFT back end and FFTW planner the published store names, and the
    run's FFTW plans. A process that already holds plans of its own for the same grids
    could otherwise round differently. Parameters and returns as
    :func:`replay_in_process`."""
    run_dir = Path(run_dir)
    sweep = Path(sweep) if sweep is not None else run_dir / "sweep.zarr"
    args = ["--tasks", str(tasks), "--gains", str(gains_per_task), "--sweep", str(sweep)]
    doc = _in_fresh_process(run_dir, sweep, args + ([] if seed is None else ["--seed", str(seed)]))
    return [Replayed(**lp) for lp in doc["loops"]], bool(doc["exact"])


def replay_k3(
    run_dir: str | Path, seed: int | None = None, k3: str | Path | None = None
) -> tuple[list[ReplayedSeries], bool]:
    """:func:`replay_k3_in_process` in a fresh process set up as the run's jobs were (see
    :func:`replay_sweep`)."""
    run_dir = Path(run_dir)
    k3 = Path(k3) if k3 is not None else run_dir / "k3.zarr"
    args = ["--k3", str(k3)] + ([] if seed is None else ["--seed", str(seed)])
    doc = _in_fresh_process(run_dir, k3, args)
    return [ReplayedSeries(**lp) for lp in doc["loops"]], bool(doc["exact"])


def _run_setup(run_dir: Path) -> tuple[Settings, Path]:
    """The run's settings, and its FFTW plans (used here unless
    ``CURVAO_FFTW_WISDOM`` is set)."""
    wisdom = run_dir / "fftw-wisdom.json"
    if wisdom.exists() and "CURVAO_FFTW_WISDOM" not in os.environ:
        os.environ["CURVAO_FFTW_WISDOM"] = str(wisdom)
    return load_settings(run_dir / "config.yaml"), wisdom


def replay_in_process(
    run_dir: str | Path,
    tasks: int = 2,
    gains_per_task: int = 4,
    seed: int | None = None,
    sweep: str | Path | None = None,
) -> tuple[list[Replayed], bool]:
    """Rerun loops of a published sweep and return them with the published values.

    Parameters
    ----------
    run_dir : path
        Published run directory with ``config.yaml`` and ``sweep.zarr`` or sweep parts
        (and, where it was kept, ``fftw-wisdom.json``, used for the replay's transforms).
    tasks : int
        Sweep tasks (realisation, seeing, defocus) to replay, at random among the
        finished ones of the cheapest grid.
    gains_per_task : int
        Loops per task (>= 4: see the module notes), at random among its gains.
    seed : int, optional
        Seed of the random choice (None: a new choice every call).
    sweep : path, optional
        The published store to compare with (default ``run_dir/sweep.zarr``): the merged
        sweep or one part (``parts/sweep/realization_<r>/seeing_<i>.zarr``).

    Returns
    -------
    loops : list of Replayed
    exact : bool
        Whether bit-for-bit agreement is expected (same package tree and CPU model as the
        published run, its FFTW plans at hand).
    """

    run_dir = Path(run_dir)
    settings, wisdom = _run_setup(run_dir)
    sweep = open_store(run_dir / "sweep.zarr" if sweep is None else sweep).load()
    if gains_per_task < 4:
        raise ValueError(f"gains_per_task must be >= 4 (lockstep GEMM rows): {gains_per_task}")
    rng = np.random.default_rng(seed)
    candidates = _cheapest_tasks(settings, sweep)
    if not candidates:
        raise ValueError(f"{run_dir}/sweep.zarr: no finished task to replay")
    chosen = rng.choice(len(candidates), size=min(tasks, len(candidates)), replace=False)
    picks = [candidates[k] for k in chosen]
    ds = make_system_dataset(settings)
    base = System.from_dataset(ds, settings)
    # the store's own coordinates: a sweep part holds one seeing value of the grid
    seeing, defocus, gains = (sweep[c].values for c in ("seeing", "defocus", "gain"))
    abort = settings.sweep.abort_ratio
    out: list[Replayed] = []
    for a, i, j in picks:
        r = int(sweep["realization"].values[a])
        system = for_realization(base, r)
        entry = make_bank_entry(ds, settings, float(defocus[j]))
        cmat = np.asarray(entry["command_matrix"].values)
        n = min(max(gains_per_task, 4), gains.size)
        ks = np.sort(rng.choice(gains.size, size=n, replace=False))
        results = run_loops(
            system,
            cmat,
            float(seeing[i]),
            float(defocus[j]),
            gains[ks],
            abort_ratio=abort,
            realization=r,
        )
        for k, res in zip(ks, results, strict=True):
            row = loop_summary(res, settings.sweep.divergence_ratio)
            published = {n_: float(sweep[n_].values[a, i, j, k]) for n_ in COMPARED}
            out.append(
                Replayed(
                    r,
                    float(seeing[i]),
                    float(defocus[j]),
                    float(gains[k]),
                    published,
                    {n_: float(row[n_]) for n_ in COMPARED},
                )
            )
    return out, _exact(sweep, wisdom)


def _exact(store: xr.Dataset, wisdom: Path) -> bool:
    """Whether bit for bit is expected: the store's package tree and CPU model, and the
    run's FFTW plans at hand."""
    here = source_identity()
    return (
        store.attrs.get("package_tree") == here["package_tree"]
        and store.attrs.get("cpu_model") == here["cpu_model"]
        and wisdom.exists()
    )


def replay_k3_in_process(
    run_dir: str | Path, seed: int | None = None, k3: str | Path | None = None
) -> tuple[list[ReplayedSeries], bool]:
    """Rerun one loop of a published k3 stage and return it with the published series.

    Parameters
    ----------
    run_dir : path
        Published run directory with ``config.yaml`` and ``k3.zarr``.
    seed : int, optional
        Seed of the random choice of (realisation, seeing) among the loops run.
    k3 : path, optional
        The published store to compare with (default ``run_dir/k3.zarr``).

    Returns
    -------
    loops : list of ReplayedSeries
        One loop.
    exact : bool
        As :func:`replay_in_process`.
    """

    run_dir = Path(run_dir)
    settings, wisdom = _run_setup(run_dir)
    store = open_store(run_dir / "k3.zarr" if k3 is None else k3).load()
    l0 = np.asarray(store["l0"].values, dtype=float)
    g0 = np.asarray(store["g0"].values, dtype=float)
    run = np.isfinite(l0) & np.isfinite(g0)
    candidates = [
        (a, int(i)) for a in range(store.sizes["realization"]) for i in np.flatnonzero(run)
    ]
    if not candidates:
        raise ValueError(f"{run_dir}/k3.zarr: no k3 loop to replay")
    a, i = candidates[int(np.random.default_rng(seed).integers(len(candidates)))]
    r = int(store["realization"].values[a])
    seeing = float(store["seeing"].values[i])
    ds = make_system_dataset(settings)
    system = adaptive_system(System.from_dataset(ds, settings), realization=r)
    cmat = np.asarray(make_bank_entry(ds, settings, float(l0[i]))["command_matrix"].values)
    res = run_k3_loop(system, cmat, seeing, float(l0[i]), float(g0[i]), realization=r)
    replayed = {"mirror_variance": res.mirror_variance, "strehl": res.strehl_series}
    loop = ReplayedSeries(
        r,
        seeing,
        float(l0[i]),
        float(g0[i]),
        {k: [float(v) for v in store[k].values[a, i]] for k in K3_COMPARED},
        {k: [float(v) for v in np.asarray(replayed[k])] for k in K3_COMPARED},
    )
    return [loop], _exact(store, wisdom)


def verify(
    loops: list[Replayed] | list[ReplayedSeries], exact: bool, rtol: float = CROSS_MACHINE_RTOL
) -> str:
    """Raise ``AssertionError`` naming every replayed loop that disagrees with its published
    values: at all (``exact``), or by more than ``rtol``. Returns a one-line summary."""
    bad = [
        lp for lp in loops if (not lp.identical() if exact else lp.max_relative_difference() > rtol)
    ]
    if bad:
        lines = [f"  {lp.where()}" for lp in bad]
        what = "bit for bit" if exact else f"to {rtol:g} relative"
        raise AssertionError(
            f"{len(bad)} of {len(loops)} replayed loops differ from the published values "
            f"({what}):\n" + "\n".join(lines)
        )
    worst = max((lp.max_relative_difference() for lp in loops), default=0.0)
    return f"{len(loops)} loops replayed, " + (
        "all bit for bit" if exact else f"largest relative difference {worst:.2g}"
    )


def main(argv: list[str] | None = None) -> int:
    """``python -m curvao.release.replay RUN_DIR``: replay in this process, print the loops
    as JSON."""
    import argparse
    import dataclasses
    import json

    parser = argparse.ArgumentParser(prog="python -m curvao.release.replay")
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--tasks", type=int, default=2)
    parser.add_argument("--gains", type=int, default=4)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--sweep", type=Path, default=None)
    parser.add_argument("--k3", type=Path, default=None, help="replay a k3 loop of this store")
    args = parser.parse_args(argv)
    if args.k3 is not None:
        loops, exact = replay_k3_in_process(args.run_dir, args.seed, args.k3)
    else:
        loops, exact = replay_in_process(
            args.run_dir, args.tasks, args.gains, args.seed, args.sweep
        )
    print(json.dumps({"loops": [dataclasses.asdict(lp) for lp in loops], "exact": exact}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
