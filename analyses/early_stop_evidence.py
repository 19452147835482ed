"""How diverging sweep loops behave when nothing stops them: evidence for ``sweep.abort_ratio``.

Usage::

    python analyses/early_stop_evidence.py 0.1:0.8 0.2:0.8 [DEFOCUS:SEEING ...] [--config F]

For each (defocus [m], seeing [arcsec]) it runs the sweep task's 10 gains in lockstep to
the end with no early stop, and prints one JSON line per loop: its long-exposure Strehl,
the residual / open-loop rms ratio over the last 300 iterations, and for three stopping
rules (ratio above 10 for 10 iterations, the default; above 3 for 50; above 2 for 100)
the iteration at which the rule would stop the loop and the smallest ratio after it (a
loop that recovers would show a small value there). About 400 s per pair at l = 0.1 m.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse
import json
from pathlib import Path

import numpy as np

from curvao.config import load_settings
from curvao.control.bank import make_bank_entry
from curvao.pipeline.runner.loop_runs import run_loops
from curvao.system import System, make_system_dataset

REPO = Path(__file__).resolve().parents[1]
RULES = {"10x10": (10.0, 10), "3x50": (3.0, 50), "2x100": (2.0, 100)}


def first_stop(ratio: np.ndarray, limit: float, length: int) -> int | None:
    """First iteration after which ``ratio > limit`` has held for ``length`` iterations."""
    run = 0
    for t, above in enumerate(ratio > limit):
        run = run + 1 if above else 0
        if run >= length:
            return t + 1
    return None


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("pairs", nargs="+", help="DEFOCUS:SEEING, e.g. 0.1:0.8")
    p.add_argument("--config", action="append", help="config files (default: config.yaml)")
    args = p.parse_args()
    settings = load_settings(*(args.config or [REPO / "config" / "config.yaml"]))
    system = System.from_dataset(make_system_dataset(settings), settings)
    gains = settings.sweep.axes()[2]
    for pair in args.pairs:
        defocus, seeing = (float(v) for v in pair.split(":"))
        cmat = make_bank_entry(system, settings, defocus)["command_matrix"].values
        for g, res in zip(gains, run_loops(system, cmat, seeing, defocus, gains), strict=True):
            ratio = res.residual_rms / res.turbulence_rms
            row = {
                "defocus_m": defocus,
                "seeing_arcsec": seeing,
                "gain": float(g),
                "strehl": float(res.strehl),
                "final_ratio": float(ratio[-300:].mean()),
            }
            for name, (limit, length) in RULES.items():
                t = first_stop(ratio, limit, length)
                row[f"stop_{name}"] = t
                row[f"min_ratio_after_{name}"] = None if t is None else float(ratio[t:].min())
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
