"""Replay published loops with the code at hand and compare them with the published values.

A published run directory (:mod:`curvao.publish`) holds its configuration and its sweep.
:func:`replay_sweep` picks sweep tasks at random among the cheapest Fresnel grid,
rebuilds the system and those command matrices from the configuration (seconds), reruns
a few of each task's loops (several gains of one task run in lockstep, as the sweep runs
them; every loop of a lockstep batch gets the bits it gets in any other batch of at least
four loops, since the mirror product's GEMM computes each row alike), and compares each
loop's Strehl, residual rms and mirror-phase variance with the published ones.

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

from .config import load_config, sweep_axes, validate_config
from .origin import source_identity

__all__ = ["CROSS_MACHINE_RTOL", "Replayed", "replay_in_process", "replay_sweep", "verify"]

#: Relative tolerance of a replay that cannot be bit for bit (other CPU, other FFT plans):
#: ten times the largest difference (4.8e-5) measured between the two FFT back ends on 16
#: loops of the paper's system (benchmarks/replay_tolerance.py; docs/publishing.md).
CROSS_MACHINE_RTOL = 5e-4

COMPARED = ("strehl", "residual_rms", "dm_phase_variance")
REPO_CONFIG = Path(__file__).resolve().parents[2] / "config" / "config.yaml"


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


def _cheapest_tasks(cfg: dict, sweep: xr.Dataset) -> list[tuple[int, int, int]]:
    from .system import fresnel_grids

    grids = fresnel_grids(cfg)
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
    import json
    import subprocess
    import sys

    from .store import open_store

    run_dir = Path(run_dir)
    sweep = Path(sweep) if sweep is not None else run_dir / "sweep.zarr"
    backend = str(open_store(sweep).attrs.get("fft_backend", ""))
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
    cmd = [
        sys.executable, "-m", "curvao.replay", str(run_dir), "--tasks", str(tasks),
        "--gains", str(gains_per_task), "--sweep", str(sweep),
    ] + ([] if seed is None else ["--seed", str(seed)])  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, check=False)
    if proc.returncode:
        raise RuntimeError(f"replay of {run_dir} failed:\n{proc.stderr[-4000:]}")
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    return [Replayed(**lp) for lp in doc["loops"]], bool(doc["exact"])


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
        Published run directory with ``config.yaml`` and ``sweep.zarr`` (and, where it was
        kept, ``fftw-wisdom.json``, used for the replay's transforms).
    tasks : int
        Sweep tasks (realisation, seeing, defocus) to replay, at random among the
        finished ones of the cheapest grid.
    gains_per_task : int
        Loops per task (>= 4: see the module notes), at random among its gains.
    seed : int, optional
        Seed of the random choice (None: a new choice every call).
    sweep : path, optional
        The published store to compare with (default ``run_dir/sweep.zarr``).

    Returns
    -------
    loops : list of Replayed
    exact : bool
        Whether bit-for-bit agreement is expected (same package tree and CPU model as the
        published run, its FFTW plans at hand).
    """
    from .bank import make_bank_entry
    from .simulate import run_loops
    from .store import open_store
    from .sweep import loop_summary
    from .system import System, for_realization, make_system_dataset

    run_dir = Path(run_dir)
    wisdom = run_dir / "fftw-wisdom.json"
    if wisdom.exists() and "CURVAO_FFTW_WISDOM" not in os.environ:
        os.environ["CURVAO_FFTW_WISDOM"] = str(wisdom)
    cfg = validate_config(load_config(REPO_CONFIG, run_dir / "config.yaml"))
    sweep = open_store(run_dir / "sweep.zarr" if sweep is None else sweep).load()
    if gains_per_task < 4:
        raise ValueError(f"gains_per_task must be >= 4 (lockstep GEMM rows): {gains_per_task}")
    rng = np.random.default_rng(seed)
    candidates = _cheapest_tasks(cfg, sweep)
    if not candidates:
        raise ValueError(f"{run_dir}/sweep.zarr: no finished task to replay")
    chosen = rng.choice(len(candidates), size=min(tasks, len(candidates)), replace=False)
    picks = [candidates[k] for k in chosen]
    ds = make_system_dataset(cfg)
    base = System.from_dataset(ds, cfg)
    seeing, defocus, gains = sweep_axes(cfg)
    abort = cfg["sweep"].get("abort_ratio")
    out: list[Replayed] = []
    for a, i, j in picks:
        r = int(sweep["realization"].values[a])
        system = for_realization(base, r)
        cmat = np.asarray(make_bank_entry(ds, cfg, float(defocus[j]))["command_matrix"].values)
        n = min(max(gains_per_task, 4), gains.size)
        ks = np.sort(rng.choice(gains.size, size=n, replace=False))
        results = run_loops(
            system,
            cmat,
            float(seeing[i]),
            float(defocus[j]),
            gains[ks],
            abort_ratio=None if abort is None else float(abort),
            realization=r,
        )
        for k, res in zip(ks, results, strict=True):
            row = loop_summary(res, float(cfg["sweep"]["divergence_ratio"]))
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
    here = source_identity()
    exact = (
        sweep.attrs.get("package_tree") == here["package_tree"]
        and sweep.attrs.get("cpu_model") == here["cpu_model"]
        and wisdom.exists()
    )
    return out, exact


def verify(loops: list[Replayed], exact: bool, rtol: float = CROSS_MACHINE_RTOL) -> str:
    """Raise ``AssertionError`` naming every replayed loop that disagrees with its published
    values: at all (``exact``), or by more than ``rtol``. Returns a one-line summary."""
    bad = [
        lp for lp in loops if (not lp.identical() if exact else lp.max_relative_difference() > rtol)
    ]
    if bad:
        lines = [
            f'  realisation {lp.realization}, seeing {lp.seeing:g}", l {lp.defocus:g} m, '
            f"g {lp.gain:g}: published {lp.published}, replayed {lp.replayed}"
            for lp in bad
        ]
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
    """``python -m curvao.replay RUN_DIR``: replay in this process, print the loops as JSON."""
    import argparse
    import dataclasses
    import json

    parser = argparse.ArgumentParser(prog="python -m curvao.replay")
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--tasks", type=int, default=2)
    parser.add_argument("--gains", type=int, default=4)
    parser.add_argument("--seed", type=int, default=None)
    parser.add_argument("--sweep", type=Path, default=None)
    args = parser.parse_args(argv)
    loops, exact = replay_in_process(args.run_dir, args.tasks, args.gains, args.seed, args.sweep)
    print(json.dumps({"loops": [dataclasses.asdict(lp) for lp in loops], "exact": exact}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
