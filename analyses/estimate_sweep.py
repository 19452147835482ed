"""Estimate the wall time of a configuration's Sec. 3 sweep from measured loop speeds.

Usage::

    python analyses/estimate_sweep.py [--config config/config.yaml ...] [--iterations 300]
        [--workers 2]

For every defocus of the sweep it times one sweep task shortened to ``--iterations``
(all gains in lockstep, one core, 0.8" seeing, photon noise as configured, diverged loops
stopped as configured) on the automatic Fresnel grid, then multiplies by the number of
tasks and iterations the sweep runs at that defocus and divides by the number of
workers. One iteration's transforms are timed in bursts between the loops' iterations
(:class:`curvao.compute.fft.FFTProbe`, as in ``curvao.bench``), so every line also gives the
loops' overhead over their FFTs and the total gives the FFT floor of the sweep, both from
the same minutes. A
measured run is better: ``analyses/sweep_timing.yaml``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import json
import sys
import time
from pathlib import Path

from curvao.compute.fft import FFTProbe
from curvao.config import load_settings
from curvao.control.bank import make_bank_entry
from curvao.pipeline.runner.loop_runs import run_loops
from curvao.system import System, make_system_dataset

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", action="append", help="config files (default: config.yaml)")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", help="also write the result to this file")
    args = p.parse_args()
    settings = load_settings(*(args.config or [REPO / "config" / "config.yaml"]))
    system = System.from_dataset(make_system_dataset(settings), settings)
    seeing, defocus, gains = settings.sweep.axes()
    n_it = settings.loop.iterations
    rows = []
    total = floor = 0.0
    for d in defocus:
        d = float(d)
        cmat = make_bank_entry(system, settings, d)["command_matrix"].values
        sensor = system.sensor(d)
        kw = dict(sensor=sensor, abort_ratio=settings.sweep.abort_ratio)
        run_loops(system, cmat, 0.8, d, gains, iterations=20, **kw)
        probe = FFTProbe(sensor.fft_engine, every=max(args.iterations // 10, 1))
        t0 = time.perf_counter()
        run_loops(system, cmat, 0.8, d, gains, iterations=args.iterations, progress=probe, **kw)
        per_it = (time.perf_counter() - t0 - probe.spent) / args.iterations / gains.size
        fft_s = probe.seconds()
        loop_its = n_it * seeing.size * gains.size
        core_s = per_it * loop_its
        total += core_s
        floor += fft_s * loop_its
        rows.append(
            {
                "defocus_m": d,
                "grid": sensor.n,
                "iter_per_s": 1 / per_it,
                "fft_ms": 1e3 * fft_s,
                "overhead_ratio": per_it / fft_s,
                "core_hours": core_s / 3600,
            }
        )
        print(
            f"l = {d:.2f} m  grid {sensor.n:4d} px  {1 / per_it:6.1f} it/s  "
            f"FFTs {1e3 * fft_s:5.2f} ms ({per_it / fft_s:.2f}x)  {core_s / 3600:6.2f} core-h",
            flush=True,
        )
    out = {
        "loops": int(seeing.size * defocus.size * gains.size),
        "iterations_per_loop": n_it,
        "core_hours": total / 3600,
        "fft_floor_core_hours": floor / 3600,
        "workers": args.workers,
        "wall_hours": total / 3600 / args.workers,
        "per_defocus": rows,
    }
    print(json.dumps({k: v for k, v in out.items() if k != "per_defocus"}))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
