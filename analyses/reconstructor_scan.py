"""Closed-loop Strehl against the reconstructor's regularisation, at constant seeing.

The measurement behind the default ``calibration.max_condition`` (docs/reproduction.md,
"The reconstructor"). For every defocus ``l`` and seeing of the scan, the paper's system
is calibrated once (noise-free push-pull interaction matrix, as the ``bank`` rule does);
each regularisation then gives a command matrix, and closed loops at several gains run in
lockstep on the Sec. 3 screen of each realisation, with photon noise, exactly as a sweep
task (:func:`curvao.pipeline.runner.loop_runs.run_loops`).

Regularisations:

* ``cond:C`` -- truncated SVD with a condition-number cap ``C``
  (:func:`curvao.control.interaction.command_matrix`; ``C = 1000`` is a relative
  threshold of 1e-3, the cap of ``published/paper``, ``C = 15`` YAO's ``mat.condition``
  in its curvature examples);
* ``tikhonov:A`` -- ``(D^T D + (A s_max)^2 I)^-1 D^T``, a damped least-squares inverse
  with the damping ``A`` relative to the largest singular value ``s_max``.

Usage::

    python analyses/reconstructor_scan.py OUT.json [--iterations 1000]
        [--realizations 0 1] [--defocus 0.1 0.2 0.6] [--seeing 0.2 0.8 1.4]
        [--gains 0.3 0.5 0.7 1.0] [--regularisations cond:5 cond:15 ...]
    python analyses/reconstructor_scan.py OUT.json --report FIGURE.png

Results are appended to ``OUT.json`` (one JSON object per line) as each loop batch
finishes; a rerun skips what is there, so the scan resumes after an interruption.
``--report`` runs nothing: it prints the Markdown table of the best-gain Strehl (mean +-
sd over the realisations) and the modes kept, and draws the figure. Two distinct
regularisations that keep the same matrix (e.g. every cap above the
condition number of all modes) are run once and reported for both.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

DEFAULT_REGS = (
    "cond:5",
    "cond:10",
    "cond:15",
    "cond:30",
    "cond:100",
    "cond:1000",
    "tikhonov:0.03",
    "tikhonov:0.1",
)


def regularised_inverse(imat: np.ndarray, reg: str) -> tuple[np.ndarray, int]:
    """Command matrix [V] of ``imat`` under ``reg`` and its number of fully kept modes."""
    from curvao.control.interaction import command_matrix

    kind, _, value = reg.partition(":")
    if kind == "cond":
        cmat, _, kept = command_matrix(imat, float(value))
        return cmat, kept
    if kind == "tikhonov":
        u, sv, vt = np.linalg.svd(imat, full_matrices=False)
        damp = float(value) * sv[0]
        filt = sv / (sv**2 + damp**2)
        return (vt.T * filt) @ u.T, int(np.sum(sv > damp))
    raise SystemExit(f"unknown regularisation {reg!r}: use cond:C or tikhonov:A")


def _label(reg: str) -> str:
    kind, _, value = reg.partition(":")
    return f"cap {float(value):g}" if kind == "cond" else f"Tikhonov {float(value):g}"


def report(rows: list[dict], figure: Path) -> str:
    """Markdown table of the scan and its figure (Strehl against the regularisation)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from curvao.plots.sweep_figures import save_figure

    regs = list(dict.fromkeys(r["reg"] for r in rows))
    regs.sort(key=lambda g: (g.partition(":")[0] != "cond", float(g.partition(":")[2])))
    defocus = sorted({r["defocus"] for r in rows})
    seeing = sorted({r["seeing"] for r in rows})
    best: dict[tuple, list[float]] = {}
    kept: dict[tuple, int] = {}
    for r in rows:
        best.setdefault((r["defocus"], r["seeing"], r["reg"]), []).append(max(r["strehl"]))
        kept[(r["defocus"], r["reg"])] = r["modes_kept"]
    n_real = sorted({r["realization"] for r in rows})

    def cell(key):
        v = best.get(key)
        if not v:
            return "-"
        return f"{np.mean(v):.3f} +- {np.std(v, ddof=1):.3f}" if len(v) > 1 else f"{v[0]:.3f}"

    head = '| l [m] | seeing ["] | ' + " | ".join(_label(g) for g in regs) + " |"
    lines = [head, "| --- | --- | " + " | ".join("---" for _ in regs) + " |"]
    for l_m in defocus:
        modes = " | ".join(str(kept.get((l_m, g), "-")) for g in regs)
        lines.append(f"| {l_m:g} | modes kept | {modes} |")
        for th in seeing:
            lines.append(
                f"| {l_m:g} | {th:g} | " + " | ".join(cell((l_m, th, g)) for g in regs) + " |"
            )
    fig = Figure(figsize=(4.0 * len(defocus), 3.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(1, len(defocus), sharey=True))
    x = np.arange(len(regs))
    for ax, l_m in zip(axes, defocus, strict=True):
        for th in seeing:
            vals = [best.get((l_m, th, g), [np.nan]) for g in regs]
            mean = np.array([np.mean(v) for v in vals])
            sd = np.array([np.std(v, ddof=1) if len(v) > 1 else 0.0 for v in vals])
            ax.errorbar(x, mean, yerr=sd, marker="o", capsize=3, label=f'{th:g}"')
        ax.set_xticks(x, [_label(g) for g in regs], rotation=45, ha="right", fontsize=8)
        ax.set_title(f"l = {l_m:g} m", fontsize=10)
        ax.set_ylim(0.0, 1.0)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("Strehl at 1.65 um, best gain")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, title="seeing at 0.5 um", loc="outside right center", fontsize=8)
    fig.suptitle(
        "Closed-loop Strehl against the reconstructor's regularisation "
        f"(mean +- sd over realisations {', '.join(map(str, n_real))})",
        fontsize=10,
    )
    with tempfile.TemporaryDirectory() as tmp:  # the PNG only
        save_figure(fig, figure, Path(tmp) / "scan.pdf")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--iterations", type=int, default=1000)
    p.add_argument("--realizations", type=int, nargs="+", default=[0, 1])
    p.add_argument("--defocus", type=float, nargs="+", default=[0.1, 0.2, 0.6])
    p.add_argument("--seeing", type=float, nargs="+", default=[0.2, 0.8, 1.4])
    p.add_argument("--gains", type=float, nargs="+", default=[0.3, 0.5, 0.7, 1.0])
    p.add_argument("--regularisations", nargs="+", default=list(DEFAULT_REGS))
    p.add_argument("--config", nargs="*", default=["config/config.yaml"])
    p.add_argument("--report", type=Path, default=None, metavar="FIGURE.png")
    args = p.parse_args()
    if args.report is not None:
        if not args.out.exists():
            p.error(f"{args.out}: no scan results to report")
        rows = [json.loads(line) for line in args.out.read_text().splitlines() if line]
        print(report(rows, args.report))
        return
    for reg in args.regularisations:
        kind, _, value = reg.partition(":")
        if kind not in ("cond", "tikhonov"):
            p.error(f"unknown regularisation {reg!r}: use cond:C or tikhonov:A")
        try:
            float(value)
        except ValueError:
            p.error(f"regularisation {reg!r}: {value!r} is not a number")

    from curvao.config.loading import load_settings
    from curvao.control.interaction import interaction_matrix
    from curvao.pipeline.runner.loop_runs import run_loops
    from curvao.system import System, for_realization, make_system_dataset

    settings = load_settings(*args.config)
    base = System.from_dataset(make_system_dataset(settings), settings)
    done = set()
    if args.out.exists():
        for line in args.out.read_text().splitlines():
            row = json.loads(line)
            done.add((row["realization"], row["defocus"], row["seeing"], row["reg"]))
    with args.out.open("a") as out:
        for defocus in args.defocus:
            sensor = base.sensor(defocus)
            imat, _ = interaction_matrix(
                sensor.signal, base.phase_per_volt(), settings.calibration.poke_rad
            )
            sv = np.linalg.svd(imat, compute_uv=False)
            mats = {reg: regularised_inverse(imat, reg) for reg in args.regularisations}
            for r in args.realizations:
                system = for_realization(base, r)
                for seeing in args.seeing:
                    cache: dict[bytes, dict] = {}
                    for reg in args.regularisations:
                        if (r, defocus, seeing, reg) in done:
                            continue
                        cmat, kept = mats[reg]
                        key = cmat.tobytes()
                        if key not in cache:
                            t0 = time.perf_counter()
                            res = run_loops(
                                system,
                                cmat,
                                seeing,
                                defocus,
                                args.gains,
                                iterations=args.iterations,
                                sensor=sensor,
                                realization=r,
                                abort_ratio=settings.sweep.abort_ratio,
                            )
                            cache[key] = {
                                "strehl": [float(x.strehl) for x in res],
                                "residual_rms": [
                                    float(np.nanmean(x.residual_rms[x.discard :])) for x in res
                                ],
                                "aborted": [x.aborted_at is not None for x in res],
                                "wall_s": time.perf_counter() - t0,
                            }
                        gains_cmd = float(np.abs(np.linalg.svd(cmat, compute_uv=False)).max())
                        row = {
                            "realization": r,
                            "defocus": defocus,
                            "seeing": seeing,
                            "reg": reg,
                            "modes_kept": kept,
                            "gains": args.gains,
                            "condition_kept": float(sv[0] / sv[kept - 1]) if kept else None,
                            "command_gain": gains_cmd * float(sv[0]),
                            **cache[key],
                        }
                        out.write(json.dumps(row) + "\n")
                        out.flush()
                        print(
                            f"r={r} l={defocus} seeing={seeing} {reg:14s} kept={kept:2d} "
                            f"Strehl {max(row['strehl']):.3f} "
                            f"({row['wall_s']:.0f} s)",
                            flush=True,
                        )


if __name__ == "__main__":
    main()
