"""Why k3 scatters between realisations: the k3 loops' mirror-phase variance against the
variance of the turbulence they correct, with and without its tip-tilt, and k3 at the
ensemble mean of that variance.

Usage::

    python analyses/k3_scatter_evidence.py K3_STORE [--config F ...] [--every 5]
                                             [--ensemble N]

For each realisation of a k3 store (``results/k3.zarr``) and the smallest and largest
seeing, it rebuilds that realisation's Sec. 4 screen from the configuration and prints,
beside the stored mean mirror-phase variance, the spatial variance of the uncorrected
phase over the pupil with the piston removed and with piston and tip-tilt removed,
averaged over the frames the k3 estimates use (``adaptive.k3.start - window`` to
``adaptive.k3.iterations``, every ``--every``-th). All variances in rad^2 at the sensing
wavelength. A few seconds per realisation; no loop is run.

Each variance is also given in units of ``(D / r0)^(5/3)`` (r0 at the sensing
wavelength), in which Noll (1976, JOSA 66, 207) gives 1.03 with the piston removed and
0.134 with tip-tilt removed too, on an unobstructed disc.

``--ensemble N`` (0: off) adds the same turbulence averages over the Sec. 4 screens of
``N`` further realisations (numbers ``realizations.k3 .. + N - 1`` of
:mod:`curvao.seeds`, which no loop of the store used), no loop run: their
means are the ensemble's tip-tilt ``TT`` and higher-order (piston and tip-tilt removed)
``HO`` variances. The turbulence of a screen scales exactly as ``r0^(-5/3)`` with the
seeing, and per seeing the k3 loops' mirror variance is fitted, over the store's
realisations, as ``a TT + b HO`` (the mirror follows the tip-tilt fully and part of the
rest). The mirror variance the loops would average over many screens is then ``a TT_ens +
b HO_ens``, and the script refits k3 on it: k3 without the tip-tilt luck of the store's
few screens. Its error combines the fit's with ``3/5`` of the relative standard error of
the ensemble's mirror variance (k3 scales as the variance to the power -3/5). A second
refit takes the mirror variance as a fixed fraction of the turbulence per seeing instead,
which needs no split into ``TT`` and ``HO`` (with two realisations of nearly the same
tip-tilt, ``a`` and ``b`` are poorly determined), and the spread of the k3 that a
calibration on a single screen of the ensemble would give.
``--ensemble-subharmonics K`` makes the ensemble's screens with ``K`` subharmonic levels
instead of ``atmosphere.subharmonics`` (0: a plain FFT screen, as YAO's
``create_phase_screens``, which has less tip-tilt), the loops' ``a`` and ``b`` kept.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import xarray as xr

from curvao.config import load_settings
from curvao.pipeline.adaptive.k3 import fit_k3
from curvao.pipeline.adaptive.loops import adaptive_system
from curvao.pipeline.runner.loop_runs import turbulence_sequence
from curvao.system import System, make_system_dataset
from curvao.units import seeing_to_r0

REPO = Path(__file__).resolve().parents[1]


def kolmogorov_unit(settings, seeing_arcsec) -> np.ndarray:
    """``(D / r0)^(5/3)`` with r0 at the sensing wavelength for a seeing at 0.5 um."""
    r0 = seeing_to_r0(np.asarray(seeing_arcsec, dtype=float), settings.wfs.wavelength_m)
    return (settings.telescope.diameter_m / r0) ** (5 / 3)


def turbulence_variances(
    base: System, realization: int, seeing: float, frames: Iterable[int]
) -> tuple[float, float]:
    """Frame-averaged pupil variance of a realisation's turbulence [rad^2]: piston removed,
    and piston and tip-tilt removed."""
    n = base.pupil.shape[0]
    yy, xx = np.mgrid[:n, :n]
    y, x = yy[base.pupil].astype(float), xx[base.pupil].astype(float)
    plane = np.stack([np.ones_like(x), x - x.mean(), y - y.mean()], axis=1)
    fit = np.linalg.pinv(plane)
    turbulence = turbulence_sequence(adaptive_system(base, realization=realization), seeing)
    piston, tilt = [], []
    for t in frames:
        phase = turbulence(t).astype(float)
        piston.append(np.var(phase))
        tilt.append(np.var(phase - plane @ (fit @ phase)))
    return float(np.mean(piston)), float(np.mean(tilt))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("k3_store", type=Path, help="a k3 store, e.g. results/k3.zarr")
    p.add_argument("--config", action="append", help="config files (default: config.yaml)")
    p.add_argument("--every", type=int, default=5, help="use every n-th frame")
    p.add_argument(
        "--ensemble", type=int, default=0, help="further realisations for the ensemble mean"
    )
    p.add_argument(
        "--ensemble-subharmonics",
        type=int,
        default=None,
        help="subharmonic levels of the ensemble's screens (default: the configuration's)",
    )
    args = p.parse_args()
    if args.every < 1 or args.ensemble < 0 or (args.ensemble_subharmonics or 0) < 0:
        p.error("--every must be >= 1, --ensemble and --ensemble-subharmonics >= 0")
    if args.ensemble == 1:
        p.error("--ensemble needs at least 2 realisations for its error")
    settings = load_settings(*(args.config or [REPO / "config" / "config.yaml"]))
    base = System.from_dataset(make_system_dataset(settings), settings)
    k3 = xr.open_zarr(args.k3_store).load()
    k3s = settings.adaptive.k3
    frames = range(k3s.start - k3s.window, k3s.iterations, args.every)
    seeing = k3.seeing.values.astype(float)
    unit = kolmogorov_unit(settings, seeing)
    realizations = [int(r) for r in k3.realization.values]
    print("rad^2 at the sensing wavelength; turbulence over the k3 estimates' frames;")
    print("[in brackets: per (D/r0)^(5/3)]")
    turb0 = {}
    for s in (0, seeing.size - 1):
        for r in realizations:
            piston, tilt = turbulence_variances(base, r, float(seeing[s]), frames)
            if s == 0:
                turb0[r] = (piston, tilt)
            mirror = float(k3.variance_mean.sel(realization=r).values[s])
            print(
                f'{seeing[s]:.2f}" realisation {r}: mirror {mirror:8.2f} [{mirror / unit[s]:.3f}]; '
                f"turbulence piston removed {piston:8.2f} [{piston / unit[s]:.3f}], piston and "
                f"tip-tilt removed {tilt:8.2f} [{tilt / unit[s]:.3f}]"
            )
    if args.ensemble == 0:
        return 0

    # the store's turbulence at every seeing from the smallest seeing's (exact r0 scaling)
    scale = unit / unit[0]
    tt = np.array([turb0[r][0] - turb0[r][1] for r in realizations])
    ho = np.array([turb0[r][1] for r in realizations])
    mirror = k3.variance_mean.values.astype(float)  # (realization, seeing)
    coef = []
    for s in range(seeing.size):
        design = np.stack([tt * scale[s], ho * scale[s]], axis=1)
        ok = np.isfinite(mirror[:, s])
        coef.append(np.linalg.lstsq(design[ok], mirror[ok, s], rcond=None)[0])
    coef = np.array(coef)  # (seeing, 2)
    ens_settings = settings
    if args.ensemble_subharmonics is not None:
        atm = dataclasses.replace(settings.atmosphere, subharmonics=args.ensemble_subharmonics)
        ens_settings = dataclasses.replace(settings, atmosphere=atm)
    ens_base = dataclasses.replace(base, settings=ens_settings)
    first = int(settings.realizations.k3)
    ens = np.array(
        [
            turbulence_variances(ens_base, first + i, float(seeing[0]), frames)
            for i in range(args.ensemble)
        ]
    )
    ens_tt, ens_ho = (ens[:, 0] - ens[:, 1]) / unit[0], ens[:, 1] / unit[0]
    # per screen, the mirror variance at the smallest seeing the fitted a, b predict
    predicted = coef[0, 0] * ens_tt + coef[0, 1] * ens_ho
    sub = ens_settings.atmosphere.subharmonics
    mean_m = coef[:, 0] * ens_tt.mean() + coef[:, 1] * ens_ho.mean()
    rel = predicted.std(ddof=1) / np.sqrt(predicted.size) / predicted.mean()
    l0 = k3.l0.values.astype(float)
    lam_s, ratio = settings.wfs.wavelength_m, settings.telescope.focal_ratio
    n_sub = settings.wfs.n_subapertures
    k3_ens, fit_err, _ = fit_k3(mean_m * unit, l0, lam_s, ratio, n_sub)
    err = k3_ens * np.hypot(fit_err / k3_ens, 0.6 * rel)
    print("\nper (D/r0)^(5/3) at the smallest seeing, mean +- standard error:")
    print(
        f"  store's {len(realizations)} realisations: tip-tilt {np.round(tt / unit[0], 3).tolist()}"
        f" (mean {tt.mean() / unit[0]:.3f}), higher order {ho.mean() / unit[0]:.3f}"
    )
    print(
        f"  {len(ens)} further realisations, {sub} subharmonic level(s): tip-tilt "
        f"{ens_tt.mean():.3f} +- {ens_tt.std(ddof=1) / np.sqrt(len(ens)):.3f} "
        f"(sd {ens_tt.std(ddof=1):.3f}), higher order {ens_ho.mean():.3f} +- "
        f"{ens_ho.std(ddof=1) / np.sqrt(len(ens)):.3f}"
    )
    print(
        "mirror = a TT + b HO per seeing: a "
        f"{np.round(coef[:, 0], 3).tolist()}, b {np.round(coef[:, 1], 3).tolist()}"
    )
    print(
        "mirror variance per (D/r0)^(5/3): store "
        f"{np.nanmean(mirror / unit, axis=0).round(3).tolist()}; ensemble "
        f"{mean_m.round(3).tolist()}"
    )
    print(
        f"k3: stored {float(k3.k3):.3f} +- {float(k3.k3_uncertainty):.3f}; at the ensemble "
        f"mean variance {k3_ens:.3f} +- {err:.3f}"
    )
    # cross-check without the split into TT and HO (which two nearly equal screens cannot
    # constrain): the mirror variance a fixed fraction rho of the turbulence per seeing
    turb = (tt + ho)[:, None] * scale[None, :]
    rho = np.nanmean(mirror, axis=0) / turb.mean(axis=0)
    total = ens_tt + ens_ho
    k3_rho, fit_rho, _ = fit_k3(rho * total.mean() * unit, l0, lam_s, ratio, n_sub)
    rel_rho = total.std(ddof=1) / np.sqrt(total.size) / total.mean()
    err_rho = k3_rho * np.hypot(fit_rho / k3_rho, 0.6 * rel_rho)
    print(
        f"  with mirror = rho x turbulence (rho {np.round(rho, 3).tolist()}): "
        f"{k3_rho:.3f} +- {err_rho:.3f}"
    )
    # what a calibration on one screen of the ensemble gives (the fit through the origin
    # scales as the variance to the power -3/5)
    one = k3_rho * (total.mean() / total) ** 0.6
    lo, mid, hi = np.percentile(one, [16, 50, 84])
    print(f"  k3 from one screen: median {mid:.3f}, 16-84 % {lo:.3f} - {hi:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
