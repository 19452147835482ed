"""Seeing sequences for the Sec. 4 runs (Figs. 3-6): schedules, random draws, recorded files.

During a Sec. 4 run the phase screen is rescaled to a new seeing value every *step*
(1000 iterations at 200 Hz, i.e. 5 s; a 70 s run has 14 steps). This module builds the
sequence of per-step seeing values and expands it to one value per iteration. It does not
touch the screen itself.

All seeing values are the FWHM at 0.5 um in arcseconds (the paper's convention, see
:mod:`curvao.units`); times are in seconds.

Sources of a sequence
---------------------
- :func:`rising_sequence` / :func:`stepped_sequence`: the rising schedule of Fig. 4.
- :func:`random_sequence`: seeing drawn uniformly at random (Figs. 5 and 6), seeded.
- :func:`curvao.atmosphere.seeing_files.read_seeing_file` + :func:`resample_to_steps`: a
  recorded seeing file (Fig. 3), either the Mauna Kea Weather Center DIMM/MASS text format or a CSV
  file.

The Fig. 4 schedule (a choice)
------------------------------
The paper is not self-consistent here. Its Fig. 4 caption says the seeing "is incremented
by 0.05'' every 1000th iteration" during a 70 s sequence, at 200 Hz: that is 14 steps,
spanning 0.2'' .. 0.2'' + 13 x 0.05'' = 0.85''. Its text says the seeing "increases
continuously from 0.2'' to 1.4''", and Table 1 gives [0.2'', 1.4''] for Sec. 4. Two of
the three statements agree on the range, and the discussion of Fig. 4 (the held defocus
breaks down, the adjusted loop ends near Strehl 0.45, which Fig. 2 places near 1.0''-1.4'')
needs the larger one. The default is therefore :func:`rising_sequence` with 14 steps evenly
spaced from 0.2'' to 1.4'' inclusive (increment 1.2''/13 = 0.0923''). The literal caption
reading is available as ``stepped_sequence(0.2, 0.05, 14)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = [
    "PAPER_ITERATIONS_PER_STEP",
    "PAPER_N_STEPS",
    "PAPER_STEP_S",
    "random_sequence",
    "resample_to_steps",
    "rising_sequence",
    "step_seeing",
    "stepped_sequence",
]

PAPER_ITERATIONS_PER_STEP = 1000
"""Iterations between two seeing changes in Sec. 4."""

PAPER_STEP_S = 5.0
"""Duration of one seeing step in Sec. 4 [s]: 1000 iterations at 200 Hz."""

PAPER_N_STEPS = 14
"""Seeing steps in a 70 s Sec. 4 sequence (70 s / 5 s)."""


# --------------------------------------------------------------------------------------
# schedules and random draws
# --------------------------------------------------------------------------------------


def _check_n_steps(n_steps: int) -> int:
    if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    return int(n_steps)


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{name} must be a finite positive seeing [arcsec], got {value!r}")
    return value


def rising_sequence(
    start_arcsec: float = 0.2, stop_arcsec: float = 1.4, n_steps: int = PAPER_N_STEPS
) -> np.ndarray:
    """Seeing rising linearly from ``start_arcsec`` to ``stop_arcsec`` in ``n_steps`` steps.

    This is the default Fig. 4 schedule (see the module docstring for why): with the
    defaults, 14 values from 0.2'' to 1.4'' inclusive, 1.2''/13 = 0.0923'' apart.

    Parameters
    ----------
    start_arcsec, stop_arcsec : float
        Seeing of the first and of the last step [arcsec at 0.5 um], both > 0. The
        sequence may also fall (``stop < start``).
    n_steps : int
        Number of steps (>= 1; with 1 step the sequence is ``[start_arcsec]``).

    Returns
    -------
    ndarray, shape (n_steps,)
        Seeing per step [arcsec].
    """
    n = _check_n_steps(n_steps)
    start = _check_positive("start_arcsec", start_arcsec)
    stop = _check_positive("stop_arcsec", stop_arcsec)
    if n == 1:
        return np.array([start])
    return np.linspace(start, stop, n)


def stepped_sequence(
    start_arcsec: float = 0.2, increment_arcsec: float = 0.05, n_steps: int = PAPER_N_STEPS
) -> np.ndarray:
    """Seeing ``start + k * increment`` for step ``k = 0 .. n_steps - 1``.

    With the defaults this is the literal reading of the Fig. 4 caption ("incremented by
    0.05'' every 1000th iteration" over 14 steps): 0.2'' .. 0.85''.

    Parameters
    ----------
    start_arcsec : float
        Seeing of the first step [arcsec at 0.5 um], > 0.
    increment_arcsec : float
        Change from one step to the next [arcsec]; may be negative as long as every value
        stays positive.
    n_steps : int
        Number of steps (>= 1).

    Returns
    -------
    ndarray, shape (n_steps,)
        Seeing per step [arcsec].
    """
    n = _check_n_steps(n_steps)
    start = _check_positive("start_arcsec", start_arcsec)
    increment = float(increment_arcsec)
    if not math.isfinite(increment):
        raise ValueError(f"increment_arcsec must be finite, got {increment_arcsec!r}")
    values = start + increment * np.arange(n)
    if np.any(values <= 0.0):
        raise ValueError(
            f"stepped_sequence({start}, {increment}, {n}) reaches a non-positive seeing "
            f"({values.min():.4g} arcsec)"
        )
    return values


def random_sequence(
    n_steps: int,
    low_arcsec: float = 0.1,
    high_arcsec: float = 1.8,
    rng: int | np.random.Generator | None = None,
    initial_arcsec: float | None = None,
) -> np.ndarray:
    """Seeing drawn independently and uniformly in ``[low, high)`` for every step.

    Figs. 5 and 6 use 0.1'' .. 1.8'' (Table 1, right column). The draws are made for all
    ``n_steps`` steps and then, if ``initial_arcsec`` is given, the first value is replaced
    by it; so for the same seed the steps after the first are the same with and without a
    fixed initial value (Fig. 5 starts at 0.15'').

    Parameters
    ----------
    n_steps : int
        Number of steps (>= 1).
    low_arcsec, high_arcsec : float
        Bounds of the uniform distribution [arcsec at 0.5 um], ``0 < low <= high``.
    rng : int, numpy.random.Generator or None
        Seed or generator (passed to :func:`numpy.random.default_rng`). An int seed gives a
        reproducible sequence; ``None`` gives a fresh, unreproducible one.
    initial_arcsec : float, optional
        Fixed seeing of the first step [arcsec], > 0 (it need not lie in ``[low, high]``).

    Returns
    -------
    ndarray, shape (n_steps,)
        Seeing per step [arcsec].
    """
    n = _check_n_steps(n_steps)
    low = _check_positive("low_arcsec", low_arcsec)
    high = _check_positive("high_arcsec", high_arcsec)
    if high < low:
        raise ValueError(f"high_arcsec ({high}) must not be below low_arcsec ({low})")
    generator = np.random.default_rng(rng)
    values = generator.uniform(low, high, size=n)
    if initial_arcsec is not None:
        values[0] = _check_positive("initial_arcsec", initial_arcsec)
    return values


# --------------------------------------------------------------------------------------
# mapping onto the simulation's steps
# --------------------------------------------------------------------------------------


def resample_to_steps(
    time_s: Sequence[float] | np.ndarray,
    seeing_arcsec: Sequence[float] | np.ndarray,
    n_steps: int = PAPER_N_STEPS,
    step_s: float = PAPER_STEP_S,
    mode: str = "time",
) -> np.ndarray:
    """Map a recorded seeing sequence onto the simulation's seeing steps.

    ``mode="time"``
        Real-time replay: step ``k`` starts at ``t_k = time_s[0] + k * step_s`` (the
        recording's clock runs 1:1 with the simulation's) and takes the recorded value in
        force then, i.e. the last sample with ``time_s <= t_k`` (previous-sample hold; no
        interpolation, no averaging). The recording must reach the start of the last step,
        ``(n_steps - 1) * step_s <= time_s[-1] - time_s[0]``; a shorter recording is an
        error (it is not repeated or extended, so a replay never invents seeing). With
        monitors sampling every ~2 min and 5 s steps, a 70 s run usually sees one or two
        recorded values: use ``"index"`` to see a night's variations.
    ``mode="index"``
        Compressed replay: step ``k`` takes sample ``k``, ignoring the clock (a night of
        DIMM samples becomes one value per 5 s step). Needs at least ``n_steps`` samples;
        later samples are unused.

    Parameters
    ----------
    time_s : array_like, shape (n,)
        Sample times [s], strictly increasing (any origin), as from
        :func:`~curvao.atmosphere.seeing_files.read_seeing_file`.
    seeing_arcsec : array_like, shape (n,)
        Seeing of each sample [arcsec], > 0.
    n_steps : int
        Number of simulation steps (>= 1).
    step_s : float
        Duration of one step [s] (1000 iterations / 200 Hz = 5 s in the paper); used by
        ``"time"`` only.
    mode : {"time", "index"}
        See above.

    Returns
    -------
    ndarray, shape (n_steps,)
        Seeing per step [arcsec].
    """
    n = _check_n_steps(n_steps)
    t = np.asarray(time_s, dtype=float)
    s = np.asarray(seeing_arcsec, dtype=float)
    if t.ndim != 1 or s.shape != t.shape or t.size == 0:
        raise ValueError(
            f"time_s and seeing_arcsec must be non-empty 1-D arrays of one length, got shapes "
            f"{t.shape} and {s.shape}"
        )
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0.0)):
        raise ValueError("time_s must be finite and strictly increasing")
    if not (np.all(np.isfinite(s)) and np.all(s > 0.0)):
        raise ValueError("seeing_arcsec must be finite and positive")
    if mode == "index":
        if t.size < n:
            raise ValueError(
                f"the recording has {t.size} samples, fewer than the {n} steps asked for "
                f"(mode='index' takes one sample per step)"
            )
        return s[:n].copy()
    if mode != "time":
        raise ValueError(f"mode must be 'time' or 'index', got {mode!r}")
    step = float(step_s)
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f"step_s must be a positive duration [s], got {step_s!r}")
    starts = t[0] + step * np.arange(n)
    span = t[-1] - t[0]
    if starts[-1] - t[0] > span * (1.0 + 1e-12):
        raise ValueError(
            f"the recording lasts {span:g} s, shorter than the {starts[-1] - t[0]:g} s up to "
            f"the start of the last of {n} steps of {step:g} s (mode='time' replays it 1:1 "
            f"and does not repeat it; use mode='index', fewer steps or a longer recording)"
        )
    index = np.searchsorted(t, starts, side="right") - 1
    return s[index]


def step_seeing(
    sequence: Sequence[float] | np.ndarray, iterations_per_step: int, n_iterations: int
) -> np.ndarray:
    """Seeing for every loop iteration from the per-step sequence (piecewise constant).

    Iteration ``i`` (0-based) gets ``sequence[i // iterations_per_step]``.

    Parameters
    ----------
    sequence : array_like, shape (n_steps,)
        Seeing per step [arcsec].
    iterations_per_step : int
        Iterations per step (1000 in the paper), >= 1.
    n_iterations : int
        Number of iterations wanted, ``0 <= n_iterations <= n_steps * iterations_per_step``.

    Returns
    -------
    ndarray, shape (n_iterations,)
        Seeing per iteration [arcsec].
    """
    seq = np.asarray(sequence, dtype=float)
    if seq.ndim != 1 or seq.size == 0:
        raise ValueError(f"sequence must be a non-empty 1-D array, got shape {seq.shape}")
    per = iterations_per_step
    if isinstance(per, bool) or int(per) != per or per < 1:
        raise ValueError(f"iterations_per_step must be a positive integer, got {per!r}")
    if isinstance(n_iterations, bool) or int(n_iterations) != n_iterations or n_iterations < 0:
        raise ValueError(f"n_iterations must be a non-negative integer, got {n_iterations!r}")
    per, total = int(per), int(n_iterations)
    if total > seq.size * per:
        raise ValueError(
            f"{total} iterations need {math.ceil(total / per)} steps of {per} iterations, "
            f"the sequence has {seq.size}"
        )
    return seq[np.arange(total) // per]
