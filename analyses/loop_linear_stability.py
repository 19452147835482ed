"""Is a loop with weak modes linearly unstable? The integrator's gain limit of the
linearised loop about its corrected state, per condition-number cap.

For each defocus and seeing: the uncorrected phase of the Sec. 3 screen at iteration 0,
minus its least-squares fit by the mirror (the fitting residual, what a perfect loop
leaves), is the operating point. The sensor's response to each actuator about it is
measured push-pull with the calibration's poke (``D_r``, noise-free, as the bank's
interaction matrix ``D`` is about a flat wavefront). With the command matrix ``C`` of
``D`` at a cap, the integrator ``V <- V - g C s`` is linearly stable about that point
when every non-zero eigenvalue ``lambda`` of ``C D_r`` has ``|1 - g lambda| < 1``, i.e.
for ``g < min 2 Re(lambda) / |lambda|^2``: that limit is printed per cap, with the
fitting residual's rms and the mirror phase its sensor signal commands (aliasing).

Usage::

    python analyses/loop_linear_stability.py [--defocus 0.1 0.2] [--seeing 0.05 0.2]
        [--caps 5 10 15 30 100 1000] [--config config/config.yaml ...]

(About 20 s per defocus and seeing on one core.)
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np


def gain_limit(loop_matrix: np.ndarray) -> float:
    """Largest integrator gain for which ``V <- V - g M V`` is stable (zero modes left out)."""
    lam = np.linalg.eigvals(loop_matrix)
    lam = lam[np.abs(lam) > 1e-6]
    return float(np.min(2.0 * lam.real / np.abs(lam) ** 2))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--defocus", type=float, nargs="+", default=[0.1, 0.2])
    p.add_argument("--seeing", type=float, nargs="+", default=[0.05, 0.2])
    p.add_argument("--caps", type=float, nargs="+", default=[5, 10, 15, 30, 100, 1000])
    p.add_argument("--config", nargs="*", default=["config/config.yaml"])
    args = p.parse_args()

    from curvao.config.loading import load_settings
    from curvao.control.interaction import command_matrix, interaction_matrix
    from curvao.pipeline.runner.loop_runs import turbulence_sequence
    from curvao.system import System, make_system_dataset

    settings = load_settings(*args.config)
    system = System.from_dataset(make_system_dataset(settings), settings)
    ppv = system.phase_per_volt()
    poke = settings.calibration.poke_rad
    print(
        '| l [m] | seeing ["] | fitting residual [rad] | cap | modes | gain limit '
        "| aliased mirror phase [rad] |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for defocus in args.defocus:
        sensor = system.sensor(defocus)
        imat, volts = interaction_matrix(sensor.signal, ppv, poke)
        pokes = ppv * volts[:, None]
        for seeing in args.seeing:
            phase = turbulence_sequence(system, seeing)(0).astype(np.float64)
            fit = np.linalg.lstsq(ppv.T, phase, rcond=None)[0]
            residual = phase - ppv.T @ fit
            residual -= residual.mean()
            plus, minus = sensor.signal(residual + pokes), sensor.signal(residual - pokes)
            response = ((plus - minus) / (2.0 * volts[:, None])).T
            signal = sensor.signal(residual)
            for cap in args.caps:
                cmat, _, kept = command_matrix(imat, cap)
                aliased = float(np.std(ppv.T @ (cmat @ signal)))
                print(
                    f"| {defocus:g} | {seeing:g} | {residual.std():.2f} | {cap:g} | {kept} | "
                    f"{gain_limit(cmat @ response):.2f} | {aliased:.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
