"""How the Strehl falls with the defocus at good seeing, over independent screens and
under variants of the sensor: the measurement behind the 0.2" rows of docs/reproduction.md.

Usage::

    python analyses/defocus_fall_evidence.py [--seeing 0.2] [--defocus 0.2 0.6 1.1]
        [--gains 0.7 0.8 0.9 1.0] [--realizations 4] [--workers 2]
        [--variant NAME KEY=VALUE [KEY=VALUE ...]] ... [--config F ...] [--json OUT]

A variant is the configuration with some keys changed (dotted keys, YAML values), e.g.
``--variant collect1.2 wfs.outer_collection_radius=1.2``; the configuration itself is
always run, as ``default``. For every variant, realisation and defocus the script runs the
gains in lockstep on the realisation's screen and photon-noise stream, as the sweep does,
and keeps the best gain's Strehl. It prints, per variant, the mean +- sd over the
realisations at each defocus and the fall S(first defocus) - S(l), paired by realisation.
Where the published sweep (``--published``, default ``published/paper``) holds one of the
default variant's loops, the script prints the largest relative difference from it (zero
with the published FFTW plans on the published kind of CPU; see docs/publishing.md).

Cost with the default arguments: about 140 core-s of loops per variant and realisation
(559 core-s for four realisations on the AMD EPYC machine of docs/performance.md; the
0.2 m loops run on 640 px Fresnel grids), plus the FFTW planning of a first run.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import json
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
_CACHE: dict = {}


def dotted_overrides(pairs: list[str]) -> dict:
    """``["wfs.rings=[5, 15, 25, 35]", ...]`` as a nested mapping of YAML values."""
    out: dict = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key:
            raise SystemExit(f"variant setting {pair!r}: expected KEY=VALUE")
        node = out
        *parents, leaf = key.split(".")
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = yaml.safe_load(text)
    return out


def _inputs(configs: tuple[str, ...], overrides_json: str, defocus: float):
    """The variant's system and its command matrix at ``defocus``, cached per process."""
    from curvao.config import load_settings
    from curvao.control.bank import make_bank_entry
    from curvao.system import System, make_system_dataset

    key = (configs, overrides_json)
    if key not in _CACHE:
        settings = load_settings(*configs, overrides=json.loads(overrides_json))
        _CACHE[key] = (System.from_dataset(make_system_dataset(settings), settings), {})
    system, cmats = _CACHE[key]
    if defocus not in cmats:
        entry = make_bank_entry(system, system.settings, defocus)
        cmats[defocus] = np.asarray(entry["command_matrix"].values)
    return system, cmats[defocus]


def run_point(configs, overrides_json, realization, seeing, defocus, gains) -> dict:
    """The loops of one (variant, realisation, defocus) at every gain, in lockstep."""
    from curvao.pipeline.runner.loop_runs import run_loops
    from curvao.system import for_realization

    system, cmat = _inputs(configs, overrides_json, defocus)
    t0 = time.perf_counter()
    results = run_loops(
        for_realization(system, realization), cmat, seeing, defocus, gains,
        realization=realization,
    )  # fmt: skip
    return {
        "strehl": [float(r.strehl) for r in results],
        "wall_s": time.perf_counter() - t0,
    }


def published_strehl(published: Path, seeing: float) -> dict:
    """``{(realization, defocus, gain): strehl}`` of the published sweep parts at ``seeing``."""
    import xarray as xr

    out = {}
    for part in sorted(published.glob("parts/sweep/realization_*/seeing_*.zarr")):
        ds = xr.open_zarr(part)
        if not np.any(np.isclose(ds.seeing.values, seeing)):
            continue
        sel = ds.sel(seeing=seeing, method="nearest")
        done = np.asarray(sel.done.values)
        strehl = np.asarray(sel.strehl.values)
        for i, r in enumerate(ds.realization.values):
            for j, d in enumerate(ds.defocus.values):
                if done[i, j]:
                    for k, g in enumerate(ds.gain.values):
                        out[(int(r), round(float(d), 6), round(float(g), 6))] = strehl[i, j, k]
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeing", type=float, default=0.2, help="seeing at 0.5 um [arcsec]")
    p.add_argument("--defocus", type=float, nargs="+", default=[0.2, 0.6, 1.1], help="[m]")
    p.add_argument("--gains", type=float, nargs="+", default=[0.7, 0.8, 0.9, 1.0])
    p.add_argument("--realizations", type=int, default=4)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--variant", nargs="+", action="append", default=[], metavar="ARG",
                   help="NAME KEY=VALUE [KEY=VALUE ...]")  # fmt: skip
    p.add_argument("--config", action="append", help="config files (default: config.yaml)")
    p.add_argument("--published", type=Path, default=REPO / "published" / "paper")
    p.add_argument("--json", type=Path, help="write every loop's Strehl here")
    args = p.parse_args()
    if len(args.gains) < 4:
        p.error("--gains: at least 4, so that each loop gets the bits of the sweep's batch")
    configs = tuple(str(c) for c in (args.config or [REPO / "config" / "config.yaml"]))
    variants = {"default": {}}
    for name, *pairs in args.variant:
        variants[name] = dotted_overrides(pairs)
    from curvao.config import load_settings

    for overrides in variants.values():  # refuse a bad variant before any loop runs
        load_settings(*configs, overrides=overrides)

    jobs = {}
    with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as ex:
        for name, overrides in variants.items():
            for r in range(args.realizations):
                for d in args.defocus:
                    point = (configs, json.dumps(overrides, sort_keys=True), r, args.seeing, d)
                    jobs[(name, r, d)] = ex.submit(run_point, *point, args.gains)
        rows = {key: job.result() for key, job in jobs.items()}

    best = {key: max(row["strehl"]) for key, row in rows.items()}
    print(f'Strehl at {args.seeing}" (best of gains {args.gains}), mean +- sd over '
          f"{args.realizations} realisations; fall from l = {args.defocus[0]} m, "
          "paired")  # fmt: skip
    for name in variants:
        s = np.array([[best[(name, r, d)] for d in args.defocus] for r in range(args.realizations)])
        cells = [f"l={d}: {m:.3f} +- {sd:.3f}" for d, m, sd in
                 zip(args.defocus, s.mean(0), s.std(0, ddof=1), strict=True)]  # fmt: skip
        fall = s[:, :1] - s[:, 1:]
        falls = [f"fall to {d}: {m:.3f} +- {sd:.3f}" for d, m, sd in
                 zip(args.defocus[1:], fall.mean(0), fall.std(0, ddof=1), strict=True)]  # fmt: skip
        print(f"{name:>12}  " + "  ".join(cells + falls))

    published = published_strehl(args.published, args.seeing) if args.published.is_dir() else {}
    diffs = []
    for (name, r, d), row in rows.items():
        for g, value in zip(args.gains, row["strehl"], strict=True):
            ref = published.get((r, round(d, 6), round(g, 6)))
            if name == "default" and ref is not None:
                diffs.append(abs(value - ref) / abs(ref))
    if diffs:
        print(f"{len(diffs)} loops also in {args.published}: largest relative difference "
              f"{max(diffs):.2e}")  # fmt: skip
    wall = sum(row["wall_s"] for row in rows.values())
    print(f"{len(rows)} lockstep batches, {wall:.0f} core-s of loops")
    if args.json:
        out = [{"variant": n, "realization": r, "defocus": d, "gains": args.gains, **row}
               for (n, r, d), row in rows.items()]  # fmt: skip
        args.json.write_text(json.dumps({"seeing": args.seeing, "variants": variants,
                                         "loops": out}, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
