"""Benchmark of the closed loop and the sweep: ``python -m curvao.bench --json``.

Prints one JSON object. Everything is measured in this run, on this machine:

``iter_per_s``
    Iterations per second of one closed loop (:func:`curvao.pipeline.runner.loop_runs.run_loop`) at
    the
    paper's size: 220 px pupil, 80 sub-apertures, l = 0.6 m, 0.8" seeing, photon noise,
    one core.
``fft_seconds_per_iter``
    The transforms one iteration needs (one forward, two inverse, on the sensor's grid),
    timed alone on the sensor's own work arrays, in short bursts between the loop's
    iterations (:class:`curvao.compute.fft.FFTProbe`): a machine whose speed drifts over
    minutes then gives a ratio of two times from the same minutes.
    ``fft_seconds_per_iter_range`` is the fastest and the slowest burst, a measure of
    that drift within the run.
``overhead_ratio``
    Iteration time (the bursts left out) / ``fft_seconds_per_iter``.
``lockstep_loop_iter_per_s``, ``lockstep_overhead_ratio``
    The same per loop iteration of one sweep task (10 gains in lockstep sharing the
    turbulence and one mirror product, :func:`curvao.pipeline.runner.loop_runs.run_loops`), one
    core,
    against its own bursts (``lockstep_fft_seconds_per_iter``).
``stage_seconds_per_iter``, ``lockstep_stage_seconds_per_loop_iter``
    Where those iterations' time went, stage by stage in the loop itself
    (:class:`curvao.compute.lapclock.StageClock`; the stage names are in
    :mod:`curvao.compute.lapclock`),
    the bursts left out. ``fft_forward`` + ``fft_inverse`` are the transforms as the
    loop meets them, with the caches the other stages leave; their sum over
    ``fft_seconds_per_iter`` is ``fft_in_loop_ratio``.
``mirror_seconds_alone``, ``overhead_floor_ratio``
    One mirror product of the single loop (the 80-row influence matrix times one voltage
    vector, :func:`curvao.control.loop.mirror_phases`), timed alone right after the loop with
    the matrix warm in the cache (median of 200); and ``fft_in_loop_ratio`` +
    ``mirror_seconds_alone`` / ``fft_seconds_per_iter``, the ``overhead_ratio`` the
    loop would have if every other stage (field, split, sums, noise, integrator,
    turbulence, Strehl) took no time at all: a lower bound for this mirror model.
``baseline_iter_per_s``, ``baseline_ratio``
    The same loop written the straightforward way (:func:`baseline_loop`) on the same
    inputs, and ``iter_per_s`` over it. ``baseline_max_strehl_difference`` checks that
    both compute the same physics: noise-free, they are run side by side and their
    instantaneous Strehl series compared.
``sweep_loop_iter_per_s``, ``sweep_parallel_efficiency``
    Loop iterations per second of the sweep's dask tasks
    (:func:`curvao.pipeline.sweep.tasks.worker_task`)
    on a small real sweep, with one worker and with one worker per core; the efficiency
    is the many-worker throughput over (workers x one-worker throughput).
``peak_rss_mb``
    Peak resident memory of this process and of its (finished) worker processes.

``--device gpu`` runs ``iter_per_s`` and ``fft_seconds_per_iter`` with CuPy arrays
(``pip install -e ".[gpu]"``); the project itself never needs a GPU.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse
import dataclasses
import json
import platform
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from curvao.compute.lapclock import FFT_STAGES, StageClock

if TYPE_CHECKING:
    from curvao.config.settings import Settings


def _default_settings() -> Settings:
    from curvao.config.loading import load_settings

    return load_settings()


def baseline_loop(system, cmat, seeing, defocus, gain, iterations):
    """The loop written straightforwardly in NumPy: the reference for speed and numbers.

    complex128 fields, ``np.exp``, the mirror shape summed over the whole Fresnel grid,
    a fresh ``np.fft`` call per transform (no plans, no shared forward transform),
    sub-aperture sums by ``np.bincount`` and the Strehl read off a science-image FFT
    every iteration. No photon noise.

    Returns
    -------
    iter_per_s : float
    strehl : ndarray, shape (iterations,)
        Instantaneous Strehl at the imaging wavelength.
    """
    from curvao.optics.pupil import crop, embed
    from curvao.pipeline.runner.loop_runs import turbulence_sequence

    sensor = system.sensor(defocus)
    n = sensor.n
    ratio = system.sensing_wavelength / system.science_wavelength
    big_pupil = embed(system.pupil, n)
    infl_full = np.zeros((system.n_act, n, n))
    infl_full[:, big_pupil] = system.phase_per_volt()
    h = sensor.transfer.astype(np.complex128)
    labels = np.full(n * n, -1)
    labels[sensor.collect_index] = sensor.collect_label
    sel = labels >= 0
    turb = turbulence_sequence(system, seeing)
    volts = np.zeros(system.n_act)
    m = system.pupil.shape[0]
    pupil = system.pupil
    strehl = np.empty(iterations)
    t0 = time.perf_counter()
    for t in range(iterations):
        phi = np.zeros((n, n))
        phi[big_pupil] = turb(t)
        phi += np.tensordot(volts, infl_full, axes=1)
        field = big_pupil * np.exp(1j * phi)
        planes = [np.abs(np.fft.ifft2(np.fft.fft2(field) * hh)) ** 2 for hh in (h, np.conj(h))]
        i1 = np.bincount(labels[sel], weights=planes[0].ravel()[sel], minlength=system.n_act)
        i2 = np.bincount(labels[sel], weights=planes[1].ravel()[sel], minlength=system.n_act)
        s = (i1 - i2) / (i1 + i2)
        volts = volts - gain * (cmat @ s)
        sci = np.zeros((2 * m, 2 * m), dtype=complex)
        sci[:m, :m] = pupil * np.exp(1j * crop(phi, m) * ratio)
        image = np.abs(np.fft.fft2(sci)) ** 2
        strehl[t] = image[0, 0] / pupil.sum() ** 2
    return iterations / (time.perf_counter() - t0), strehl


def _loop_inputs(settings: Settings, defocus: float, device: str):
    from curvao.control.bank import make_bank_entry
    from curvao.system import System, make_system_dataset

    system = System.from_dataset(make_system_dataset(settings), settings, device=device)
    cmat = make_bank_entry(system, settings, defocus)["command_matrix"].values
    return system, cmat


def bench_loop(args) -> dict:
    """Single-loop figures (see the module docstring)."""
    from curvao.compute.fft import FFTProbe
    from curvao.pipeline.runner.loop_runs import run_loop

    settings = _default_settings()
    system, cmat = _loop_inputs(settings, args.defocus, args.device)
    sensor = system.sensor(args.defocus)
    run_loop(system, cmat, args.seeing, args.defocus, args.gain, iterations=20, sensor=sensor)
    probe = FFTProbe(sensor.fft_engine, every=max(args.iterations // 10, 1))
    clock = StageClock()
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
        progress=probe,
        clock=clock,
    )
    per_iter = (time.perf_counter() - t0 - probe.spent) / args.iterations
    fft_s = probe.seconds()
    clock.take_off("other", probe.spent)
    stages = clock.per_iteration(args.iterations)
    mirror_s = lockstep = None
    if args.device == "cpu":
        mirror_s = mirror_seconds_alone(system.phase_per_volt())
        lockstep, lock_fft, lock_stages = _lockstep_seconds(
            system, cmat, sensor, settings.sweep.axes()[2], args
        )
    out = {
        "device": args.device,
        "pupil_pixels": settings.telescope.pupil_pixels,
        "subapertures": int(system.n_act),
        "defocus_m": args.defocus,
        "seeing_arcsec": args.seeing,
        "gain": args.gain,
        "fresnel_grid": int(sensor.n),
        "fft_backend": sensor.fft_engine.backend,
        "iterations": args.iterations,
        "iter_per_s": 1.0 / per_iter,
        "fft_seconds_per_iter": fft_s,
        "fft_seconds_per_iter_range": probe.spread(),
        "overhead_ratio": per_iter / fft_s,
        "stage_seconds_per_iter": stages,
        "fft_in_loop_ratio": sum(stages.get(k, 0.0) for k in FFT_STAGES) / fft_s,
        "strehl": res.strehl,
    }
    if mirror_s is not None:
        out.update(
            mirror_seconds_alone=mirror_s,
            overhead_floor_ratio=out["fft_in_loop_ratio"] + mirror_s / fft_s,
        )
    if lockstep is not None:
        out.update(
            lockstep_loop_iter_per_s=1.0 / lockstep,
            lockstep_fft_seconds_per_iter=lock_fft,
            lockstep_overhead_ratio=lockstep / lock_fft,
            lockstep_stage_seconds_per_loop_iter=lock_stages,
        )
    if args.device == "cpu" and args.baseline_iterations > 0:
        n_base = args.baseline_iterations
        base_rate, base_strehl = baseline_loop(
            system, cmat, args.seeing, args.defocus, args.gain, n_base
        )
        # a benchmark variant: the same system with photon noise off (the baseline has none)
        quiet_source = settings.source.model_copy(update={"photon_noise": False})
        quiet_settings = settings.model_copy(update={"source": quiet_source})
        quiet = dataclasses.replace(system, settings=quiet_settings)
        ours = run_loop(quiet, cmat, args.seeing, args.defocus, args.gain, iterations=n_base)
        out.update(
            baseline_iter_per_s=base_rate,
            baseline_ratio=out["iter_per_s"] / base_rate,
            baseline_max_strehl_difference=float(np.abs(ours.strehl_series - base_strehl).max()),
        )
    return out


def mirror_seconds_alone(phase_per_volt: np.ndarray, repeats: int = 200) -> float:
    """Seconds of one single-loop mirror product, timed alone with the matrix warm.

    Parameters
    ----------
    phase_per_volt : ndarray, shape (n_act, n_pupil)
        Influence matrix [rad V^-1] (cast to float32 as the loop does).
    repeats : int
        Timed products; the median is returned.

    Returns
    -------
    float
        Median time of :func:`curvao.control.loop.mirror_phases` for one loop [s].
    """
    from curvao.control.loop import mirror_phases

    ppv = np.asarray(phase_per_volt, dtype=np.float32)
    volts = np.random.default_rng(0).standard_normal((1, ppv.shape[0]))
    out = np.empty((4, ppv.shape[1]), dtype=np.float32)
    mirror_phases(volts, ppv, out)
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        mirror_phases(volts, ppv, out)
        times[i] = time.perf_counter() - t0
    return float(np.median(times))


def _lockstep_seconds(system, cmat, sensor, gains, args) -> tuple[float, float, dict]:
    """Seconds per loop iteration of one sweep task: the sweep's gains (0.1 .. 1.0 by
    default) in lockstep (:func:`curvao.pipeline.runner.loop_runs.run_loops`, as the sweep runs
    them), one
    core, this process; one iteration's transforms timed between its iterations; and
    the stages' seconds per loop iteration."""
    from curvao.compute.fft import FFTProbe
    from curvao.pipeline.runner.loop_runs import run_loops

    n_it = max(args.iterations // 5, 20)
    run_loops(system, cmat, args.seeing, args.defocus, gains, iterations=10, sensor=sensor)
    probe = FFTProbe(sensor.fft_engine, every=max(n_it // 10, 1))
    clock = StageClock()
    t0 = time.perf_counter()
    run_loops(
        system,
        cmat,
        args.seeing,
        args.defocus,
        gains,
        iterations=n_it,
        sensor=sensor,
        progress=probe,
        clock=clock,
    )
    elapsed = time.perf_counter() - t0 - probe.spent
    clock.take_off("other", probe.spent)
    stages = clock.per_iteration(n_it * gains.size)
    return elapsed / (n_it * gains.size), probe.seconds(), stages


def _sweep_settings(iterations: int) -> Settings:
    from curvao.config.loading import load_settings

    overrides = {
        "loop": {"iterations": iterations, "discard_iterations": 50},
        "bank": {"defocus_m": {"start": 0.6, "stop": 0.7, "step": 0.1}},
        "sweep": {
            "seeing_arcsec": {"start": 0.6, "stop": 0.8, "num": 2},
            "defocus_m": {"start": 0.6, "stop": 0.7, "step": 0.1},
            "gain": {"start": 0.1, "stop": 1.0, "step": 0.1},  # as the paper's sweep
            "scheduler_address": None,
        },
    }
    return load_settings(overrides=overrides)


def _warm_worker(system_path: str, bank_path: str, settings: Settings) -> int:
    """Load the stores and plan the sensors' FFTs in a worker before the clock starts."""
    from curvao.pipeline.sweep.tasks import sweep_inputs

    system = sweep_inputs(system_path, bank_path, settings).system
    for d in settings.sweep.axes()[1]:
        system.sensor(float(d))
    return os.getpid()


def bench_sweep(args) -> dict:
    """Loop iterations per second of the sweep's tasks, one worker and all workers."""
    from curvao.pipeline.runner.cluster import make_client
    from curvao.pipeline.runner.tasks import write_system_and_bank
    from curvao.pipeline.sweep.tasks import worker_task

    settings = _sweep_settings(args.sweep_iterations)
    seeing, defocus, gains = settings.sweep.axes()
    tasks = [(i, j) for i in range(seeing.size) for j in range(defocus.size)]
    loop_iters = len(tasks) * gains.size * settings.loop.iterations
    rates = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        write_system_and_bank(settings, root)
        paths = (str(root / "system.zarr"), str(root / "bank.zarr"))
        for workers in sorted({1, args.workers}):
            client, cluster = make_client(workers)
            try:
                client.run(_warm_worker, *paths, settings)
                t0 = time.perf_counter()
                futures = [  # realisation 0, every (seeing, defocus)
                    client.submit(worker_task, *paths, settings, 0, i, j, pure=False)
                    for i, j in tasks
                ]
                client.gather(futures)
                rates[workers] = loop_iters / (time.perf_counter() - t0)
            finally:
                client.close()
                cluster.close()
    return {
        "sweep_tasks": len(tasks),
        "sweep_loops": len(tasks) * int(gains.size),
        "sweep_iterations_per_loop": settings.loop.iterations,
        "sweep_workers": args.workers,
        "sweep_loop_iter_per_s": rates[args.workers],
        "sweep_loop_iter_per_s_one_worker": rates[1],
        "sweep_parallel_efficiency": rates[args.workers] / (args.workers * rates[1]),
    }


def _machine() -> dict:
    import scipy

    from curvao.compute import fft

    info = {
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "fft_backend": fft.backend_name(),
    }
    if info["fft_backend"] == "fftw":
        info["fftw_planner"] = fft.planner()
        info["fftw_wisdom"] = str(fft.wisdom_file())
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu_model"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return info


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m curvao.bench", description=__doc__.splitlines()[0])
    p.add_argument("--json", action="store_true", help="print only the JSON object")
    p.add_argument("--output", help="also write the JSON object to this file")
    p.add_argument("--device", choices=["cpu", "gpu"], default="cpu")
    p.add_argument("--iterations", type=int, default=1000, help="loop iterations timed")
    p.add_argument("--baseline-iterations", type=int, default=100)
    p.add_argument("--defocus", type=float, default=0.6, help="[m]")
    p.add_argument("--seeing", type=float, default=0.8, help="[arcsec at 0.5 um]")
    p.add_argument("--gain", type=float, default=0.5)
    p.add_argument("--sweep-iterations", type=int, default=300, help="per loop; 0: skip")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = p.parse_args(argv)
    say = (lambda *_: None) if args.json else (lambda msg: print(msg, file=sys.stderr))
    import curvao

    out = {"benchmark": "curvao closed loop and sweep", "curvao_version": curvao.__version__}
    say("timing one closed loop ...")
    out.update(bench_loop(args))
    if args.sweep_iterations > 0 and args.device == "cpu":
        say("timing a small sweep with 1 and all workers ...")
        out.update(bench_sweep(args))
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
    out["peak_rss_mb"] = max(own, kids) / 1024.0
    out["machine"] = _machine()
    text = json.dumps(out, indent=2)
    print(text)
    if args.output:
        Path(args.output).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
