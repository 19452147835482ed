"""Closed AO loop: turbulence -> mirror -> curvature sensor -> integrator.

Each iteration ``t``:

1. the turbulent phase ``phi_t`` (screen shifted by ``t`` frames of wind) and
   the mirror phase ``2 k I V`` add up to the residual phase;
2. the sensor measures the residual (photon noise optional);
3. the integrator updates the voltages ``V <- V - g C s``; with a read-out delay
   of ``d`` frames a measurement acts ``d`` frames later than without;
4. the instantaneous on-axis Strehl at the imaging wavelength
   ``|<exp(i phi lambda_S / lambda_I)>_P|^2`` is recorded. Its time average
   after the discarded iterations is the on-axis intensity of the long-exposure
   PSF relative to the diffraction-limited peak, i.e. the long-exposure Strehl,
   without an FFT per iteration.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from curvao.compute import kernels
from curvao.compute.lapclock import NO_CLOCK, StageClock
from curvao.wfs.curvature import CurvatureSensor, normalised_difference
from curvao.wfs.photons import PhotonNoise, noisy_signal


@dataclass
class LoopResult:
    """Outcome of one closed loop.

    Attributes
    ----------
    strehl : float
        Long-exposure Strehl at the imaging wavelength (mean of
        ``strehl_series`` after the discarded iterations).
    strehl_series : ndarray, shape (iterations,)
        Instantaneous on-axis Strehl at the imaging wavelength.
    residual_rms : ndarray, shape (iterations,)
        Piston-removed residual phase rms over the pupil [rad at the sensing wavelength].
    turbulence_rms : ndarray, shape (iterations,)
        Piston-removed uncorrected phase rms [rad at the sensing wavelength].
    mirror_variance : ndarray, shape (iterations,)
        Variance of the mirror phase ``2 k I V`` [rad^2 at the sensing wavelength]:
        the phase estimate from the voltages (paper Sec. 4), ``V^T Q V`` when the loop
        is given a ``variance_form`` ``Q``, else piston-removed over the pupil.
    voltages : ndarray, shape (iterations, n_act) or None
        Voltages applied during each iteration [V].
    discard : int
        Number of initial iterations excluded from ``strehl``.
    aborted_at : int or None
        Iteration at which a diverged loop was stopped (see ``abort_ratio``).
    """

    strehl: float
    strehl_series: np.ndarray
    residual_rms: np.ndarray
    turbulence_rms: np.ndarray
    mirror_variance: np.ndarray
    voltages: np.ndarray | None
    discard: int
    aborted_at: int | None = None


def strehl_on_axis(
    phase: np.ndarray, wavelength_ratio: float, phase_max: float | None = None
) -> float:
    """Instantaneous on-axis Strehl ``|<exp(i r phi)>|^2`` over the pupil pixels.

    Parameters
    ----------
    phase : ndarray, shape (n_pupil,)
        Phase [rad at the sensing wavelength].
    wavelength_ratio : float
        ``lambda_S / lambda_I`` (phase scaling to the imaging wavelength).
    phase_max : float, optional
        ``max |phase|``, or an upper bound of it, if known (computed otherwise).
    """
    if isinstance(phase, np.ndarray) and phase.dtype == np.float32:
        if phase_max is None:
            phase_max = kernels.max_abs(phase)
        if phase_max * wavelength_ratio <= kernels.SINCOS_LIMIT:
            c, s = kernels.strehl_sums(phase, wavelength_ratio)
            return (c / phase.size) ** 2 + (s / phase.size) ** 2
    p = phase * np.float32(wavelength_ratio)
    return float(np.mean(np.cos(p)) ** 2 + np.mean(np.sin(p)) ** 2)


def variance(x: np.ndarray) -> float:
    """Spatial variance of a float32 vector: mean removed, then one dot product.

    Two passes instead of ``np.var``'s four, accumulated by BLAS in float32; against
    ``np.var`` in float64 the relative difference is ~1e-6 for the loop's phases.
    """
    d = x - x.mean()
    return float(d @ d) / x.size


def mirror_phases(volts: np.ndarray, phase_per_volt: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Mirror phases of several loops, ``volts @ phase_per_volt``, into ``out``.

    OpenBLAS's single-precision GEMM is fastest for row counts that are multiples of 4
    (measured at the paper's size, 80 x 37380: 10 rows 1.6 ms, 12 rows 1.3 ms, a single
    row's GEMV 0.22 ms, 2 rows 0.9 ms), so the voltages are padded with zero rows to the
    next multiple of 4, and up to 3 rows are done one GEMV each.

    Parameters
    ----------
    volts : ndarray, shape (m, n_act)
        Voltages [V].
    phase_per_volt : float32 ndarray, shape (n_act, n_pupil)
        [rad V^-1].
    out : float32 ndarray, shape (>= m rounded up to 4, n_pupil)
        Work array.

    Returns
    -------
    ndarray, shape (m, n_pupil)
        A view of ``out``.
    """
    m = volts.shape[0]
    if m < 4:
        for row in range(m):
            np.matmul(volts[row].astype(np.float32), phase_per_volt, out=out[row])
        return out[:m]
    rows = -(-m // 4) * 4
    v = np.zeros((rows, volts.shape[1]), dtype=np.float32)
    v[:m] = volts
    np.matmul(v, phase_per_volt, out=out[:rows])
    return out[:m]


def run_closed_loop(
    sensor: CurvatureSensor,
    cmat: np.ndarray,
    phase_per_volt: np.ndarray,
    turbulence: Callable[[int], np.ndarray],
    gain: float,
    iterations: int,
    discard: int = 0,
    delay_frames: int = 0,
    wavelength_ratio: float = 1.0,
    noise: PhotonNoise | None = None,
    rng: np.random.Generator | None = None,
    voltage_limit: float = np.inf,
    keep_voltages: bool = True,
    progress: Callable[[int, int], None] | None = None,
    controller: Callable[[int, np.ndarray], tuple[CurvatureSensor, np.ndarray] | None]
    | None = None,
    abort_ratio: float | None = None,
    abort_after: int = 10,
    clock: StageClock | None = None,
    variance_form: np.ndarray | None = None,
) -> LoopResult:
    """Run one closed loop with an integrator.

    Parameters
    ----------
    sensor : CurvatureSensor
        Sensor at the loop's defocus.
    cmat : ndarray, shape (n_act, n_sub)
        Command matrix [V].
    phase_per_volt : ndarray, shape (n_act, n_pupil)
        Mirror phase per volt on the pupil pixels [rad V^-1].
    turbulence : callable
        ``turbulence(t)`` returns the uncorrected phase on the pupil pixels at
        iteration ``t`` [rad at the sensing wavelength].
    gain : float
        Integrator gain.
    iterations : int
        Number of loop iterations.
    discard : int
        Initial iterations excluded from the long-exposure Strehl.
    delay_frames : int
        Extra read-out latency [frames] (0 in the paper).
    wavelength_ratio : float
        ``lambda_S / lambda_I``.
    noise : PhotonNoise or None
        Photon budget; ``None`` gives a noise-free sensor.
    rng : numpy.random.Generator, optional
        Source of photon noise (required when ``noise`` is given).
    voltage_limit : float
        Commands are clipped to ``[-voltage_limit, voltage_limit]`` [V].
    keep_voltages : bool
        Keep the voltage history.
    progress : callable, optional
        Called as ``progress(t, iterations)`` after each iteration.
    controller : callable, optional
        Called as ``controller(t, mirror_variance[:t])`` before iteration ``t``;
        it may return a new ``(sensor, cmat)`` pair (e.g. another defocus of
        the bank), used from iteration ``t`` on. The voltages are kept.
    abort_ratio : float, optional
        Stop early once the residual rms has exceeded ``abort_ratio`` times the
        uncorrected rms for ``abort_after`` consecutive iterations (a diverged
        loop: the mirror adds far more aberration than it removes). The
        remaining iterations are given the mean instantaneous Strehl of those
        last ``abort_after`` iterations (~0) and NaN rms values; ``aborted_at``
        records the iteration. ``None`` (default) always runs to the end.
    clock : StageClock, optional
        Books the loop's wall time stage by stage (:mod:`curvao.compute.lapclock`); the
        numbers are the same with and without it.
    variance_form : ndarray, shape (n_act, n_act), optional
        Records ``mirror_variance[t] = V_t^T Q V_t`` of the voltages ``V_t`` applied at
        iteration ``t`` [rad^2], a definition of the mirror-phase variance as a quadratic
        form (:func:`curvao.control.defocus_control.variance_form`), which the
        ``controller`` then reads. ``None``: the piston-removed variance of the mirror
        phase over the pupil pixels.

    Returns
    -------
    LoopResult
    """
    return run_closed_loops(
        sensor,
        cmat,
        phase_per_volt,
        turbulence,
        [gain],
        iterations,
        discard=discard,
        delay_frames=delay_frames,
        wavelength_ratio=wavelength_ratio,
        noise=noise,
        rngs=None if rng is None else [rng],
        voltage_limit=voltage_limit,
        keep_voltages=keep_voltages,
        progress=progress,
        controller=controller,
        abort_ratio=abort_ratio,
        abort_after=abort_after,
        clock=clock,
        variance_form=variance_form,
    )[0]


def run_closed_loops(
    sensor: CurvatureSensor,
    cmat: np.ndarray,
    phase_per_volt: np.ndarray,
    turbulence: Callable[[int], np.ndarray],
    gains,
    iterations: int,
    discard: int = 0,
    delay_frames: int = 0,
    wavelength_ratio: float = 1.0,
    noise: PhotonNoise | None = None,
    rngs: list[np.random.Generator] | None = None,
    voltage_limit: float = np.inf,
    keep_voltages: bool = True,
    progress: Callable[[int, int], None] | None = None,
    controller: Callable[[int, np.ndarray], tuple[CurvatureSensor, np.ndarray] | None]
    | None = None,
    abort_ratio: float | None = None,
    abort_after: int = 10,
    clock: StageClock | None = None,
    variance_form: np.ndarray | None = None,
) -> list[LoopResult]:
    """Closed loops at several gains that see the same turbulence, run in lockstep.

    Each loop is exactly :func:`run_closed_loop` at its gain, with its own noise
    generator (``rngs[k]``); what they share is computed once per iteration: the
    turbulent phase and its rms, and the mirror phases of all loops as one
    matrix product (the influence matrix, 12 MB at the paper's size, is then read
    once per iteration instead of once per loop). A loop that diverges
    (``abort_ratio``) leaves the batch; on the CPU the mirror product keeps its row
    (BLAS rounds each row the same way only for a fixed row count), so the other loops'
    numbers are bit for bit those of a run without the early stop. Parameters as
    :func:`run_closed_loop`; ``controller`` needs a single gain.

    Returns
    -------
    list of LoopResult, one per gain
    """
    gains = [float(g) for g in gains]
    n_loop = len(gains)
    if n_loop == 0:
        raise ValueError("at least one gain is needed")
    if not 0 <= discard < iterations:
        raise ValueError(f"discard ({discard}) must lie in [0, iterations={iterations})")
    if noise is not None and (rngs is None or len(rngs) != n_loop):
        raise ValueError("photon noise needs one random generator per loop")
    if controller is not None and n_loop != 1:
        raise ValueError("a controller drives a single loop; pass one gain")
    n_act = cmat.shape[0]
    xp = getattr(sensor, "xp", np)  # NumPy, or CuPy for a sensor on the GPU
    ppv = xp.asarray(phase_per_volt, dtype=np.float32)
    # The compiled path (CPU): the mirror products into a work array, then per loop one
    # pass for the residual and its moments, the Strehl sums, and the sensor's
    # allocation-free step. Otherwise the array-module code (CuPy), with temporaries.
    compiled = xp is np and bool(getattr(sensor, "compiled", False))
    n_pix = ppv.shape[1]
    if compiled:
        mirror_work = np.empty((-(-n_loop // 4) * 4, n_pix), dtype=np.float32)
        residual = np.empty(n_pix, dtype=np.float32)
        planes = np.empty((2, sensor.n_sub))
    cm = np.asarray(cmat, dtype=np.float64)
    form = None if variance_form is None else np.asarray(variance_form, dtype=np.float64)
    volts = np.zeros((n_loop, n_act))
    pending = [deque(np.zeros(n_act) for _ in range(delay_frames)) for _ in range(n_loop)]
    strehl = np.empty((n_loop, iterations))
    res_rms = np.empty((n_loop, iterations))
    turb_rms = np.empty((n_loop, iterations))
    mirror_var = np.empty((n_loop, iterations))
    history = np.empty((n_loop, iterations, n_act), dtype=np.float32) if keep_voltages else None
    aborted_at: list[int | None] = [None] * n_loop
    runaway = np.zeros(n_loop, dtype=int)
    active = list(range(n_loop))
    clock = NO_CLOCK if clock is None else clock
    clock.start()
    for t in range(iterations):
        if controller is not None:
            switch = controller(t, mirror_var[0, :t])
            if switch is not None:
                sensor, cm = switch[0], np.asarray(switch[1], dtype=np.float64)
        clock.lap("other")
        if compiled:
            phi_turb = np.asarray(turbulence(t), dtype=np.float32)
            turb_sd = np.sqrt(kernels.mean_variance(phi_turb)[1])
            clock.lap("turbulence")
            # every loop's row, also of the loops that left: BLAS rounds a row
            # differently for other row counts, and a loop that stops early must not
            # change the numbers of the others
            mirrors = mirror_phases(volts, ppv, mirror_work)
        else:
            phi_turb = xp.asarray(turbulence(t))
            turb_sd = np.sqrt(variance(phi_turb))
            clock.lap("turbulence")
            mirrors = xp.asarray(volts[active].astype(np.float32)) @ ppv
        clock.lap("mirror")
        for row, k in enumerate(active):
            if compiled:
                m_var, r_mean, r_var = kernels.residual_moments(phi_turb, mirrors[k], residual)
                mirror_var[k, t] = m_var
                res_rms[k, t] = np.sqrt(r_var)
                # an upper bound of max |residual|, for the sine/cosine's range check
                top = abs(r_mean) + np.sqrt(r_var * n_pix)
                if top > kernels.SINCOS_LIMIT:
                    top = kernels.max_abs(residual)
                clock.lap("residual")
                strehl[k, t] = strehl_on_axis(residual, wavelength_ratio, top)
                clock.lap("strehl")
                sensor.measure(residual, planes, phase_max=top, clock=clock)
            else:
                residual = phi_turb + mirrors[row]
                mirror_var[k, t] = variance(mirrors[row])
                res_rms[k, t] = np.sqrt(variance(residual))
                clock.lap("residual")
                strehl[k, t] = strehl_on_axis(residual, wavelength_ratio)
                clock.lap("strehl")
                if noise is not None:
                    planes = sensor.intensities(residual, clock=clock)
            if form is not None:
                mirror_var[k, t] = float(volts[k] @ form @ volts[k])
            if history is not None:
                history[k, t] = volts[k]
            turb_rms[k, t] = turb_sd
            if noise is None:
                s = normalised_difference(planes) if compiled else sensor.signal(residual)
            else:
                s = noisy_signal(
                    planes, sensor.n_pupil, noise.star_photons, noise.sky_photons, rngs[k]
                )
            clock.lap("signal")
            update = -gains[k] * (cm @ s)
            if delay_frames:
                pending[k].append(update)
                update = pending[k].popleft()
            volts[k] = np.clip(volts[k] + update, -voltage_limit, voltage_limit)
            if abort_ratio is not None:
                runaway[k] = runaway[k] + 1 if res_rms[k, t] > abort_ratio * turb_sd else 0
                if runaway[k] >= abort_after and t + 1 < iterations:
                    aborted_at[k] = t + 1
                    strehl[k, t + 1 :] = np.mean(strehl[k, t + 1 - abort_after : t + 1])
                    for series in (res_rms, turb_rms, mirror_var):
                        series[k, t + 1 :] = np.nan
                    if history is not None:
                        history[k, t + 1 :] = np.nan
            clock.lap("control")
        active = [k for k in active if aborted_at[k] is None]
        if progress is not None:
            progress(t + 1, iterations)
        if not active:
            break
    if progress is not None and t + 1 < iterations:
        progress(iterations, iterations)
    clock.lap("other")
    return [
        LoopResult(
            strehl=float(np.mean(strehl[k, discard:])),  # aborted tail: filled above
            strehl_series=strehl[k],
            residual_rms=res_rms[k],
            turbulence_rms=turb_rms[k],
            mirror_variance=mirror_var[k],
            voltages=None if history is None else history[k],
            discard=discard,
            aborted_at=aborted_at[k],
        )
        for k in range(n_loop)
    ]
