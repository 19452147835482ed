"""How much a closed loop's summary moves when its transforms round differently.

Runs the same four sweep loops (gains 0.3, 0.5, 0.7, 0.9, in lockstep) at seeing 0.4" and
1.0", defocus 0.9 m and 1.5 m, 3000 iterations, on the paper's system, once with each
FFT back end, and prints the largest relative difference of the Strehl, the residual rms
and the mirror-phase variance between the two. The back ends (pyFFTW, scipy.fft) differ
in rounding as two machines do; the result sets curvao.release.replay.CROSS_MACHINE_RTOL.

    python analyses/replay_tolerance.py          (about 25 min on two cores)
"""

import os
import subprocess
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

import json
import tempfile
from pathlib import Path

CASES = [(0.4, 0.9), (1.0, 0.9), (0.4, 1.5), (1.0, 1.5)]
GAINS = [0.3, 0.5, 0.7, 0.9]
COMPARED = ("strehl", "residual_rms", "dm_phase_variance")


def run_one(out: str) -> None:
    import numpy as np

    from curvao.config import load_settings
    from curvao.control.bank import make_bank_entry
    from curvao.pipeline.runner.loop_runs import run_loops
    from curvao.pipeline.sweep.tasks import loop_summary
    from curvao.system import System, make_system_dataset

    settings = load_settings(Path(__file__).resolve().parents[1] / "config" / "config.yaml")
    ds = make_system_dataset(settings)
    system = System.from_dataset(ds, settings)
    result = {}
    for seeing, defocus in CASES:
        cmat = np.asarray(make_bank_entry(ds, settings, defocus)["command_matrix"].values)
        loops = run_loops(system, cmat, seeing, defocus, GAINS, abort_ratio=10.0)
        result[f"{seeing} {defocus}"] = [
            {k: float(v) for k, v in loop_summary(r, 1.0).items()} for r in loops
        ]
    Path(out).write_text(json.dumps(result))


if __name__ == "__main__":
    if len(sys.argv) == 2:
        run_one(sys.argv[1])
        raise SystemExit(0)
    with tempfile.TemporaryDirectory() as tmp:
        paths = {b: str(Path(tmp) / f"{b}.json") for b in ("fftw", "scipy")}
        procs = [
            subprocess.Popen(
                [sys.executable, __file__, path], env={**os.environ, "CURVAO_FFT": backend}
            )
            for backend, path in paths.items()
        ]
        if any(p.wait() for p in procs):
            raise SystemExit("a run failed")
        a, b = (json.loads(Path(paths[k]).read_text()) for k in ("fftw", "scipy"))
    worst = 0.0
    for case in a:
        for gain, ra, rb in zip(GAINS, a[case], b[case], strict=True):
            diff = {k: abs(ra[k] - rb[k]) / abs(ra[k]) for k in COMPARED}
            worst = max(worst, *diff.values())
            print(case, gain, " ".join(f"{k} {v:.1e}" for k, v in diff.items()))
    print(json.dumps({"largest_relative_difference": worst}))
