"""Why an adjusted Sec. 4 run can break down and never recover: the measurement behind the
Sec. 4 paragraphs of docs/reproduction.md.

Usage::

    python analyses/adaptive_breakdown_evidence.py RUN SCENARIO [SCENARIO ...]
        [--realizations 0 1 2 3] [--mode adjusted] [--k3 pooled|own|VALUE]
        [--refilter DEFOCUS=CONDITION ...] [--held-defocus L] [--system S] [--bank B]
        [--config F ...]

``RUN`` is a run directory with ``fits.zarr``, ``k3.zarr`` and ``adaptive.zarr``
(``published/paper`` or ``results``). Each (scenario, realisation) is run once more with
the run's gain and initial defocus (from ``adaptive.zarr``), on the realisation's Sec. 4
screen and photon-noise stream, exactly as the ``adaptive`` rule runs it, except for what
the options change:

* ``--k3 own`` takes each realisation's own Eq. 5 fit (``k3_realization``) instead of the
  pooled ``k3`` the rule uses; a number takes that value;
* ``--refilter 0.1=1000`` rebuilds the bank's command matrix at 0.1 m from its interaction
  matrix with another condition-number cap (``calibration.max_condition`` elsewhere);
* ``--held-defocus L`` (with ``--mode held``) holds the defocus at ``L`` m instead of the
  initial one.

It prints per run the final average Strehl (beside the stored one), the number of defocus
switches and, per seeing step (``adaptive.iterations_per_seeing``), the step's seeing,
mean defocus, mean Strehl, mean residual rms and, at the step's end, the fraction of the
mirror command vector (volts, Euclidean norm) that lies outside the range of the command
matrix at 1.0 m. No update of a command matrix at 0.2 m or more can remove that part of
the mirror's shape: they all leave out the same nearly unsensed mode.

The system and bank are those of the run (``--system``, ``--bank``; default
``results/system.zarr`` and ``results/bank.zarr``, which
``snakemake -j2 results/bank.zarr --configfile published/paper/config.yaml`` builds in
about ten minutes). One run of 14 steps takes 35-120 s on one core (AMD EPYC of
docs/performance.md).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _refilters(pairs: list[str]) -> dict[float, float]:
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        try:
            defocus, cap = round(float(key), 9), float(value)
        except ValueError:
            raise SystemExit(
                f"--refilter {pair!r}: expected DEFOCUS=CONDITION, e.g. 0.1=1000"
            ) from None
        if not sep or not cap > 1:
            raise SystemExit(f"--refilter {pair!r}: the condition-number cap must be > 1")
        out[defocus] = cap
    return out


def range_basis(cmat: np.ndarray) -> np.ndarray:
    """Orthonormal basis of the column space of ``cmat`` (volts x signals)."""
    u, s, _ = np.linalg.svd(np.asarray(cmat, dtype=float), full_matrices=False)
    return u[:, s > s[0] * 1e-9]


def outside_range(volts: np.ndarray, basis: np.ndarray) -> float:
    """Fraction of ``volts`` (norm) outside the span of ``basis`` (:func:`range_basis`)."""
    v = np.asarray(volts, dtype=float)
    norm = np.linalg.norm(v)
    return float(np.linalg.norm(v - basis @ (basis.T @ v)) / norm) if norm > 0 else 0.0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path, help="run directory with fits, k3 and adaptive stores")
    p.add_argument("scenarios", nargs="+", help="scenario names of adaptive.zarr")
    p.add_argument("--realizations", type=int, nargs="+", default=[0])
    p.add_argument("--mode", choices=("adjusted", "held"), default="adjusted")
    p.add_argument("--k3", default="pooled", help="pooled | own | a value")
    p.add_argument("--refilter", nargs="*", default=[], metavar="DEFOCUS=CONDITION")
    p.add_argument("--held-defocus", type=float, default=None)
    p.add_argument("--system", type=Path, default=REPO / "results" / "system.zarr")
    p.add_argument("--bank", type=Path, default=REPO / "results" / "bank.zarr")
    p.add_argument("--config", action="append", default=None)
    args = p.parse_args(argv)

    from curvao.config import load_settings
    from curvao.control.interaction import command_matrix
    from curvao.pipeline.adaptive import loops as section4
    from curvao.pipeline.adaptive.scenarios import ScenarioPlan, expand_scenarios, run_scenario
    from curvao.pipeline.adaptive.tasks import section4_inputs
    from curvao.store import open_store

    configs = args.config or [str(REPO / "config" / "config.yaml"), str(args.run / "config.yaml")]
    settings = load_settings(*configs)
    adaptive = open_store(args.run / "adaptive.zarr").load()
    k3ds = open_store(args.run / "k3.zarr").load()
    refilter = _refilters(args.refilter)
    scenarios = {sc.name: sc for sc in expand_scenarios(settings)}
    stored_names = [str(s) for s in adaptive["scenario"].values]
    for name in args.scenarios:
        if name not in scenarios or name not in stored_names:
            raise SystemExit(
                f"scenario {name!r}: not in {args.run / 'adaptive.zarr'} "
                f"(has {', '.join(stored_names)})"
            )
    if args.held_defocus is not None and args.mode != "held":
        raise SystemExit("--held-defocus needs --mode held")
    stored_realizations = [int(r) for r in adaptive["realization"].values]
    missing = sorted(set(args.realizations) - set(stored_realizations))
    if missing:
        raise SystemExit(
            f"--realizations {missing}: not in {args.run / 'adaptive.zarr'} "
            f"(has {stored_realizations})"
        )
    if args.k3 not in ("pooled", "own"):
        try:
            fixed_k3 = float(args.k3)
        except ValueError:
            raise SystemExit(f"--k3 {args.k3!r}: expected pooled, own or a number") from None
        if not np.isfinite(fixed_k3) or fixed_k3 <= 0:
            raise SystemExit(f"--k3 {args.k3!r}: must be a positive finite number")

    bank = open_store(args.bank)
    have = np.round(np.asarray(bank["defocus"].values, dtype=float), 9)
    want = np.round(np.asarray(settings.bank.defocus_values(), dtype=float), 9)
    if have.shape != want.shape or not np.array_equal(have, want):
        raise SystemExit(
            f"{args.bank}: its defocus values ({have.min():g}-{have.max():g} m, {have.size}) are "
            f"not the run's bank ({want.min():g}-{want.max():g} m, {want.size}); rebuild it with "
            f"snakemake -j2 results/bank.zarr --configfile {args.run / 'config.yaml'}"
        )
    for defocus in refilter:
        if not np.any(np.isclose(have, defocus)):
            raise SystemExit(f"--refilter {defocus:g}: not a defocus of {args.bank}")
    ctx = section4_inputs(str(args.system), str(args.bank), settings)
    matrices: dict[float, np.ndarray] = {}
    for defocus, cap in refilter.items():
        imat = np.asarray(bank["interaction_matrix"].sel(defocus=defocus, method="nearest"))
        # (nearest: the bank's coordinate is the float the bank wrote; checked above)
        cmat, _, kept = command_matrix(imat, cap)
        matrices[defocus] = cmat.astype(np.asarray(ctx.make(defocus)[1]).dtype)
        print(f"command matrix at {defocus} m rebuilt with condition cap {cap:g}: {kept} modes")

    def make(defocus):
        sensor, cmat = ctx.make(defocus)
        return sensor, matrices.get(round(float(defocus), 9), cmat)

    kept: dict = {}
    run_closed_loop = section4.run_closed_loop

    def keeping(*a, **k):  # the loop with its voltages kept, for the mode analysis
        kept["result"] = run_closed_loop(*a, **{**k, "keep_voltages": True})
        return kept["result"]

    section4.run_closed_loop = keeping
    reference = range_basis(ctx.make(1.0)[1])
    per = settings.adaptive.iterations_per_seeing
    modes = [str(m) for m in adaptive["mode"].values]
    for name in args.scenarios:
        c = stored_names.index(name)
        for r in args.realizations:
            a = stored_realizations.index(r)
            if args.k3 == "pooled":
                k3 = float(k3ds["k3"])
            elif args.k3 == "own":
                k3 = float(k3ds["k3_realization"].sel(realization=r))
            else:
                k3 = fixed_k3
            initial = float(adaptive["initial_defocus"].values[a, c])
            if args.held_defocus is not None:
                initial = args.held_defocus
            plan = ScenarioPlan(
                float(adaptive["gain"].values[c]), float("nan"), initial, initial, float("nan")
            )
            t0 = time.perf_counter()
            out = run_scenario(
                ctx.system_of(r), scenarios[name], args.mode, plan, k3, make, ctx.bank_defocus, r
            )
            volts = np.asarray(kept["result"].voltages)
            stored = float(adaptive["strehl_final"].values[a, c, modes.index(args.mode)])
            print(
                f"\n{name}, realisation {r}, {args.mode}, gain {plan.gain:g}, initial defocus "
                f"{initial:g} m, k3 {k3:.3f}: final average Strehl "
                f"{out['strehl_running'][-1]:.3f} (stored run: {stored:.3f}), "
                f"{out['switches']} switches, {time.perf_counter() - t0:.0f} s"
            )

            def steps(x):
                return np.asarray(x, dtype=float).reshape(-1, per).mean(axis=1)

            rows = {
                "seeing [arcsec]": steps(out["seeing"]),
                "defocus [m]": steps(out["defocus"]),
                "Strehl": steps(out["strehl"]),
                "residual rms [rad]": steps(out["residual_rms"]),
                "outside range(C(1.0 m))": [
                    outside_range(volts[t], reference) for t in range(per - 1, volts.shape[0], per)
                ],
            }
            for label, values in rows.items():
                print(f"  {label:24s}" + " ".join(f"{v:6.3g}" for v in values))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
