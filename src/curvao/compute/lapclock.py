"""Where a closed loop's time goes: a lap clock booked stage by stage.

:func:`curvao.control.loop.run_closed_loops` and
:meth:`curvao.wfs.curvature.CurvatureSensor.measure`
take a ``clock``. Each stage ends with ``clock.lap(name)``, which books the wall time
since the previous lap to ``name``; every second of the loop is therefore booked to
exactly one stage, and the stages add up to the loop's time. Without a clock the loop
uses :data:`NO_CLOCK`, whose laps do nothing (one method call per stage, well under
a microsecond per iteration).

Stage names used by the loop, in the order of one iteration:

``turbulence``
    The turbulent phase on the pupil and its rms (shared by all loops of a batch).
``mirror``
    The mirror phases of all loops (one matrix product per iteration).
``residual``
    Residual phase, its moments and the mirror variance.
``strehl``
    The instantaneous Strehl sums.
``field``, ``fft_forward``, ``split``, ``fft_inverse``, ``collect``
    The sensor: pupil field, forward transform, the two defocused spectra, both
    inverse transforms, the sub-aperture sums.
``signal``
    Curvature signal from the intensities (photon noise included).
``control``
    Integrator, delay line, clipping and the divergence check.
``other``
    Everything else: Python bookkeeping, ``progress`` and ``controller`` callbacks.

On a GPU (CuPy) the laps time the host, which queues work asynchronously: the split
between stages is then not meaningful, only their sum.
"""

from __future__ import annotations

import time

STAGES = (
    "turbulence",
    "mirror",
    "residual",
    "strehl",
    "field",
    "fft_forward",
    "split",
    "fft_inverse",
    "collect",
    "signal",
    "control",
    "other",
)
"""The loop's stage names, in the order of one iteration."""

FFT_STAGES = ("fft_forward", "fft_inverse")
"""The stages that are the transforms themselves."""


class StageClock:
    """Wall-clock seconds per stage, booked lap by lap.

    Attributes
    ----------
    seconds : dict of str to float
        Seconds [s] booked to each stage so far.
    """

    def __init__(self) -> None:
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def start(self) -> None:
        """Start the next lap now (time since the last lap is booked to nothing)."""
        self._last = time.perf_counter()

    def lap(self, name: str) -> None:
        """Book the seconds since the previous lap (or :meth:`start`) to ``name``."""
        now = time.perf_counter()
        self.seconds[name] = self.seconds.get(name, 0.0) + (now - self._last)
        self._last = now

    def take_off(self, name: str, seconds: float) -> None:
        """Take ``seconds`` [s] off stage ``name`` (not below zero): time booked there that
        was not the loop's, such as an FFT probe's bursts run as the ``progress``
        callback, which land in ``other``."""
        self.seconds[name] = max(self.seconds.get(name, 0.0) - seconds, 0.0)

    def total(self) -> float:
        """Seconds [s] booked to all stages."""
        return sum(self.seconds.values())

    def per_iteration(self, iterations: int) -> dict[str, float]:
        """Seconds [s] per iteration of each stage, in the order of :data:`STAGES`
        (stages of other names after them)."""
        if iterations <= 0:
            raise ValueError(f"iterations must be positive, got {iterations}")
        names = [s for s in STAGES if s in self.seconds]
        names += [s for s in self.seconds if s not in STAGES]
        return {s: self.seconds[s] / iterations for s in names}


class _NoClock:
    """A clock whose laps book nothing (the loop's default)."""

    def start(self) -> None:
        pass

    def lap(self, name: str) -> None:
        pass


NO_CLOCK = _NoClock()
"""The do-nothing clock."""
