"""The random streams: one key per stream and realisation, all derived from the master seed.

A result that depends on the phase screen (the Strehl of a loop, theta50 of a long
exposure, k3) is a random variable: between two Kolmogorov screens of the same seeing the
same loop moves by ~0.08 in Strehl. curvao therefore repeats each stage over ``R``
independent *realisations* and stores them along a ``realization`` dimension.

Realisation ``r`` has its own phase screens and photon-noise streams, all derived from the
master ``seed``: the random-number key of a stream is its key for realisation 0 followed
by ``r`` where ``r > 0`` (:func:`stream_key`). Realisation 0 therefore keeps the numbers of
a single-realisation run, bit for bit. The keys of realisation 0, after the master seed:

=============================  ==========================================================
stream                         key
=============================  ==========================================================
Sec. 3 phase screen            ``[seed, 0]`` (:func:`curvao.system.sec3_screen`)
Sec. 4 phase screen            ``[seed, 1]`` (``adaptive_screen``, see below)
random seeing sequences        ``[seed, 2, seed_offset]``
scenario-run photon noise      ``[seed, 3, crc32(run name), crc32(mode)]`` (:func:`scenario_seed`)
k3-loop photon noise           ``[seed, 4, seeing, defocus, gain]`` (:func:`k3_loop_seed`)
sweep-loop photon noise        ``[seed, seeing, defocus, gain]`` (:func:`loop_seed`)
=============================  ==========================================================

Seeing [arcsec], defocus [m] and gain enter as integers, ``round(1000 x value)``. The
Sec. 4 screen is drawn by :func:`curvao.pipeline.adaptive.loops.adaptive_screen`.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

__all__ = [
    "k3_loop_seed",
    "loop_seed",
    "scenario_seed",
    "stream_key",
    "stream_seed",
]


def stream_key(key: Sequence[int], realization: int) -> list[int]:
    """Random-number key of a stream in realisation ``realization``.

    ``key`` is the stream's key in realisation 0 (e.g. ``[seed, 0]`` for the Sec. 3
    screen); realisation ``r > 0`` appends ``r``, so realisation 0 keeps its numbers.
    """
    r = int(realization)
    if r < 0:
        raise ValueError(f"realisation must be >= 0, got {r}")
    return [int(k) for k in key] + ([r] if r > 0 else [])


def stream_seed(key: Sequence[int], realization: int) -> np.random.SeedSequence:
    """:class:`numpy.random.SeedSequence` of :func:`stream_key`."""
    return np.random.SeedSequence(stream_key(key, realization))


def _milli(*values: float) -> list[int]:
    return [round(float(v) * 1000) for v in values]


def loop_seed(
    seed: int, seeing: float, defocus: float, gain: float, realization: int = 0
) -> np.random.SeedSequence:
    """Photon-noise seed of one sweep loop (seeing [arcsec], defocus [m], gain)."""
    return stream_seed([int(seed), *_milli(seeing, defocus, gain)], realization)


def k3_loop_seed(
    seed: int, seeing: float, defocus: float, gain: float, realization: int = 0
) -> np.random.SeedSequence:
    """Photon-noise seed of one k3 loop (seeing [arcsec], defocus [m], gain)."""
    return stream_seed([int(seed), 4, *_milli(seeing, defocus, gain)], realization)


def scenario_seed(seed: int, name: str, mode: str, realization: int = 0) -> np.random.SeedSequence:
    """Photon-noise seed of one Sec. 4 scenario run (run name, mode)."""
    key = [int(seed), 3, zlib.crc32(name.encode()), zlib.crc32(mode.encode())]
    return stream_seed(key, realization)
