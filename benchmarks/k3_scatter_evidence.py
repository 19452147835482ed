"""Why k3 scatters between realisations: the k3 loops' mirror-phase variance against the
variance of the turbulence they correct, with and without its tip-tilt.

Usage::

    python benchmarks/k3_scatter_evidence.py K3_STORE [--config F ...] [--every 5]

For each realisation of a k3 store (``results/k3.zarr``) and the smallest and largest
seeing, it rebuilds that realisation's Sec. 4 screen from the configuration and prints,
beside the stored mean mirror-phase variance, the spatial variance of the uncorrected
phase over the pupil with the piston removed and with piston and tip-tilt removed,
averaged over the frames the k3 estimates use (``adaptive.k3.start - window`` to
``adaptive.k3.iterations``, every ``--every``-th). All variances in rad^2 at the sensing
wavelength. A few seconds per realisation; no loop is run.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import xarray as xr

from curvao.config import load_settings
from curvao.pipeline.loop_runs import turbulence_sequence
from curvao.pipeline.section4 import adaptive_system
from curvao.system import System, make_system_dataset

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("k3_store", type=Path, help="a k3 store, e.g. results/k3.zarr")
    p.add_argument("--config", action="append", help="config files (default: config.yaml)")
    p.add_argument("--every", type=int, default=5, help="use every n-th frame")
    args = p.parse_args()
    settings = load_settings(*(args.config or [REPO / "config" / "config.yaml"]))
    base = System.from_dataset(make_system_dataset(settings), settings)
    k3 = xr.open_zarr(args.k3_store).load()
    n = settings.dm.influence_pixels
    yy, xx = np.mgrid[:n, :n]
    y, x = yy[base.pupil].astype(float), xx[base.pupil].astype(float)
    plane = np.stack([np.ones_like(x), x - x.mean(), y - y.mean()], axis=1)
    fit = np.linalg.pinv(plane)
    k3s = settings.adaptive.k3
    frames = range(k3s.start - k3s.window, k3s.iterations, args.every)
    print("rad^2 at the sensing wavelength; turbulence over the k3 estimates' frames")
    for seeing in (float(k3.seeing.values[0]), float(k3.seeing.values[-1])):
        for r in k3.realization.values:
            turbulence = turbulence_sequence(adaptive_system(base, realization=int(r)), seeing)
            piston, tilt = [], []
            for t in frames:
                phase = turbulence(t).astype(float)
                piston.append(np.var(phase))
                tilt.append(np.var(phase - plane @ (fit @ phase)))
            mirror = float(k3.variance_mean.sel(realization=r, seeing=seeing))
            print(
                f'{seeing:.2f}" realisation {int(r)}: mirror {mirror:8.2f}; turbulence '
                f"piston removed {np.mean(piston):8.2f}, piston and tip-tilt removed "
                f"{np.mean(tilt):8.2f}"
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
