"""Benchmark: iterations per second of one closed loop at the paper's size.

Usage::

    python benchmarks/bench_loop.py [--iterations 1000] [--defocus 0.6] [--json out.json]

Measures, in one process on one core (BLAS/FFT threads pinned to 1):

* ``iter_per_s``: closed-loop iterations per second of :func:`curvao.simulate.run_loop`
  (220 px pupil, 80 sub-apertures, l = 0.6 m, 0.8" seeing, photon noise on);
* ``fft_share``: the fraction of the loop time spent inside the sensor's FFTs;
* ``baseline_iter_per_s``: the same physics computed the straightforward way
  (complex128, ``np.exp``, mirror shape summed over the whole Fresnel grid, a
  per-iteration science-image FFT, no shared forward FFT), the way a first
  implementation or YAO does it, timed in the same run for comparison.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import scipy.fft as sfft

import curvao
from curvao import wfs
from curvao.bank import make_bank_entry
from curvao.config import load_config
from curvao.pupil import crop, embed
from curvao.simulate import run_loop, turbulence_sequence
from curvao.system import System, make_system_dataset

REPO = Path(__file__).resolve().parents[1]


class FFTTimer:
    """Wraps scipy.fft.fft2/ifft2 as seen by curvao.wfs and accumulates their time."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._orig = wfs.sfft

    def __enter__(self):
        timer = self
        orig = self._orig

        class Timed:
            @staticmethod
            def fft2(*a, **k):
                t = time.perf_counter()
                r = orig.fft2(*a, **k)
                timer.seconds += time.perf_counter() - t
                return r

            @staticmethod
            def ifft2(*a, **k):
                t = time.perf_counter()
                r = orig.ifft2(*a, **k)
                timer.seconds += time.perf_counter() - t
                return r

            fftfreq = staticmethod(orig.fftfreq)

        wfs.sfft = Timed
        return self

    def __exit__(self, *exc):
        wfs.sfft = self._orig


def baseline_loop(system: System, cmat, seeing, defocus, gain, iterations) -> float:
    """Straightforward implementation of the same loop; returns iterations per second."""
    sensor = system.sensor(defocus)
    n = sensor.n
    lam_s, lam_i = system.sensing_wavelength, system.science_wavelength
    # full-grid influence functions (what summing 80 maps over the grid costs)
    infl_full = np.zeros((system.n_act, n, n))
    big_pupil = embed(system.pupil, n)
    infl_full[:, big_pupil] = system.influence_pupil
    k = 2 * np.pi / lam_s
    h = sensor.transfer.astype(np.complex128)
    labels = np.full(n * n, -1)
    labels[sensor.collect_index] = sensor.collect_label
    sel = labels >= 0
    turb = turbulence_sequence(system, seeing)
    volts = np.zeros(system.n_act)
    strehls = []
    img_n = 2 * system.pupil.shape[0]
    t0 = time.perf_counter()
    for t in range(iterations):
        phi = np.zeros((n, n))
        phi[big_pupil] = turb(t)
        phi += 2 * k * np.tensordot(volts, infl_full, axes=1)
        field = big_pupil * np.exp(1j * phi)
        planes = []
        for hh in (h, np.conj(h)):
            planes.append(np.abs(np.fft.ifft2(np.fft.fft2(field) * hh)) ** 2)
        i1 = np.bincount(labels[sel], weights=planes[0].ravel()[sel], minlength=80)
        i2 = np.bincount(labels[sel], weights=planes[1].ravel()[sel], minlength=80)
        s = (i1 - i2) / (i1 + i2)
        volts = volts - gain * (cmat @ s)
        # per-iteration science image at the imaging wavelength, Strehl from its peak
        sci = np.zeros((img_n, img_n), dtype=complex)
        m = system.pupil.shape[0]
        sci[:m, :m] = system.pupil * np.exp(1j * crop(phi, m) * lam_s / lam_i)
        image = np.abs(np.fft.fft2(sci)) ** 2
        strehls.append(image[0, 0] / system.pupil.sum() ** 2)
    return iterations / (time.perf_counter() - t0)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--baseline-iterations", type=int, default=100)
    p.add_argument("--defocus", type=float, default=0.6)
    p.add_argument("--seeing", type=float, default=0.8)
    p.add_argument("--gain", type=float, default=0.5)
    p.add_argument("--json", help="also write the result to this file")
    args = p.parse_args()

    cfg = load_config(REPO / "config" / "config.yaml")
    system = System.from_dataset(make_system_dataset(cfg), cfg)
    cmat = make_bank_entry(system, cfg, args.defocus)["command_matrix"].values
    sensor = system.sensor(args.defocus)
    run_loop(system, cmat, args.seeing, args.defocus, args.gain, iterations=20, sensor=sensor)
    with FFTTimer() as timer:
        t0 = time.perf_counter()
        res = run_loop(
            system,
            cmat,
            args.seeing,
            args.defocus,
            args.gain,
            iterations=args.iterations,
            sensor=sensor,
            keep_voltages=False,
        )
        wall = time.perf_counter() - t0
    base = baseline_loop(
        system, cmat, args.seeing, args.defocus, args.gain, args.baseline_iterations
    )
    out = {
        "benchmark": "closed loop, paper size",
        "curvao_version": curvao.__version__,
        "pupil_pixels": int(cfg["telescope"]["pupil_pixels"]),
        "subapertures": system.n_act,
        "defocus_m": args.defocus,
        "seeing_arcsec": args.seeing,
        "fresnel_grid": sensor.n,
        "iterations": args.iterations,
        "wall_s": wall,
        "iter_per_s": args.iterations / wall,
        "fft_share": timer.seconds / wall,
        "fft_ms_per_iteration": 1e3 * timer.seconds / args.iterations,
        "baseline_iter_per_s": base,
        "speedup_vs_baseline": (args.iterations / wall) / base,
        "strehl": res.strehl,
        "machine": {
            "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0],
            "numpy": np.__version__,
            "scipy_fft_backend": sfft.__name__,
        },
        "threads": 1,
    }
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
