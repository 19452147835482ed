"""Sec. 4: the seeing estimated from the mirror voltages, and the in-loop defocus controller.

The mirror phase ``phi = 2 k I V`` (sensing wavelength) follows the corrected
part of the turbulence. Its spatial variance, averaged over a window of
iterations, measures the seeing; Eq. 5 of the paper turns it into a defocus,

    l0 = k3 lambda_S (f / D)^2 sqrt(N) sigma_phi^(6/5),

which the controller snaps to the nearest command matrix of the bank.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from curvao.control.bank import snap
from curvao.wfs.curvature import CurvatureSensor


def mirror_phase(voltages: np.ndarray, phase_per_volt: np.ndarray) -> np.ndarray:
    """Mirror phase on the pupil pixels ``2 k I V`` [rad].

    Parameters
    ----------
    voltages : ndarray, shape (..., n_act)
        Applied voltages [V].
    phase_per_volt : ndarray, shape (n_act, n_pupil)
        ``2 k I`` per actuator [rad V^-1] (see :meth:`curvao.system.System.phase_per_volt`).
    """
    return np.asarray(voltages) @ np.asarray(phase_per_volt)


def phase_variance(phase: np.ndarray) -> np.ndarray:
    """Piston-removed spatial variance over the pupil pixels (last axis) [rad^2]."""
    return np.var(phase, axis=-1)


#: Definitions of the mirror-phase variance sigma_phi^2 that Eq. 5 reads
#: (``adaptive.phase_variance``, :func:`variance_form`).
PHASE_VARIANCES = ("grid", "pupil", "higher_order")


def variance_form(
    phase_per_volt: np.ndarray,
    definition: str,
    grid_points: int,
    pupil_xy: np.ndarray | None = None,
) -> np.ndarray:
    """The mirror-phase variance as a quadratic form of the voltages, ``sigma^2 = V^T Q V``.

    Parameters
    ----------
    phase_per_volt : ndarray, shape (n_act, n_pupil)
        Mirror phase per volt on the pupil pixels, ``2 k I`` [rad V^-1]; zero elsewhere
        on the influence functions' grid.
    definition : {"grid", "pupil"}
        ``"grid"``: the paper's Sec. 4 definition, the sum of ``phi^2`` over the ``M x M``
        points of the influence functions' grid divided by ``M^2``, piston kept;
        ``"pupil"``: the variance of ``phi`` over the pupil pixels, piston removed
        (what :func:`phase_variance` gives of the phase); ``"higher_order"``: the same
        with tip and tilt removed too (least squares over the pupil pixels), the part of
        the variance that one screen's tip-tilt does not dominate (Noll's
        ``0.134 (D / r0)^(5/3)`` on a disc for Kolmogorov turbulence, against 1.03 with
        the tilts).
    grid_points : int
        ``M^2``, the points of the influence functions' grid (``dm.influence_pixels``
        squared).
    pupil_xy : ndarray, shape (2, n_pupil), optional
        Coordinates of the pupil pixels [m] (any origin); needed by ``"higher_order"``.

    Returns
    -------
    ndarray, shape (n_act, n_act)
        ``Q`` [rad^2 V^-2], symmetric and positive semi-definite.
    """
    a = np.asarray(phase_per_volt, dtype=np.float64)
    if definition == "grid":
        return a @ a.T / float(grid_points)
    if definition == "pupil":
        n = a.shape[1]
        total = a.sum(axis=1)
        return a @ a.T / n - np.outer(total, total) / float(n) ** 2
    if definition == "higher_order":
        if pupil_xy is None:
            raise ValueError("the higher-order variance needs the pupil pixels' coordinates")
        n = a.shape[1]
        basis = np.vstack([np.ones(n), np.asarray(pupil_xy, dtype=np.float64)])  # (3, n)
        if basis.shape != (3, n):
            raise ValueError(f"pupil_xy must have shape (2, {n}), got {np.shape(pupil_xy)}")
        # A (1 - P) A^T / n with P the projection onto piston, tip and tilt
        ab = a @ basis.T
        return (a @ a.T - ab @ np.linalg.solve(basis @ basis.T, ab.T)) / n
    raise ValueError(
        f"phase variance definition {definition!r}: allowed are {', '.join(PHASE_VARIANCES)}"
    )


def windowed_mean(series: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at every ``t >= window``: ``mean(series[t-window:t])``.

    Returns
    -------
    ndarray, shape (len(series) - window + 1,)
        Element ``k`` is the mean over ``series[k : k + window]`` (known at ``t = k + window``).
    """
    series = np.asarray(series, dtype=float)
    if window < 1 or window > series.size:
        raise ValueError(f"window {window} must lie in [1, {series.size}]")
    c = np.concatenate([[0.0], np.cumsum(series)])
    return (c[window:] - c[:-window]) / window


def eq5_abscissa(
    variance_rad2, wavelength_s_m: float, focal_ratio: float, n_sub: int
) -> np.ndarray:
    """``lambda_S (f/D)^2 sqrt(N) sigma^(6/5)`` [m] of Eq. 5 (``sigma^2`` = phase variance)."""
    var = np.asarray(variance_rad2, dtype=float)
    return wavelength_s_m * focal_ratio**2 * np.sqrt(n_sub) * var ** (3.0 / 5.0)


@dataclass
class DefocusController:
    """Adjusts the defocus during the loop from the mirror-phase variance (paper Sec. 4).

    From iteration ``start`` on, every ``period`` iterations, the mirror-phase
    variance averaged over the last ``window`` iterations gives a defocus through
    Eq. 5, snapped to the bank within ``bounds``; when it differs from the
    current one the loop switches to that sensor and command matrix.

    Attributes
    ----------
    bank_defocus : sequence of float
        Defocus values with a command matrix [m].
    k3 : float
        Eq. 5 coefficient.
    wavelength_s_m, focal_ratio, n_sub
        Sensing wavelength [m], f/D, number of sub-apertures.
    make : callable
        ``make(defocus) -> (sensor, cmat)`` for a bank defocus.
    start, period, window : int
        Schedule [iterations] (paper: 300, 4, 100).
    bounds : (float, float)
        Allowed defocus range [m] (paper: 0.1 .. 3.0 m).
    initial : float
        Defocus at the start [m].
    """

    bank_defocus: Sequence[float]
    k3: float
    wavelength_s_m: float
    focal_ratio: float
    n_sub: int
    make: Callable[[float], tuple[CurvatureSensor, np.ndarray]]
    initial: float
    start: int = 300
    period: int = 4
    window: int = 100
    bounds: tuple[float, float] = (0.1, 3.0)
    history: list[tuple[int, float]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.window > self.start:
            raise ValueError(f"window ({self.window}) must not exceed start ({self.start})")
        if self.period < 1:
            raise ValueError(f"period must be >= 1, got {self.period}")
        self.current = float(self.initial)
        self.history = [(0, self.current)]

    def due(self, t: int) -> bool:
        """Whether the controller acts before iteration ``t``."""
        return t >= self.start and (t - self.start) % self.period == 0

    def proposal(self, variance_history: np.ndarray) -> float:
        """Snapped Eq. 5 defocus from the last ``window`` variances [m]."""
        var = float(np.mean(variance_history[-self.window :]))
        raw = self.k3 * float(eq5_abscissa(var, self.wavelength_s_m, self.focal_ratio, self.n_sub))
        return float(snap(raw, self.bank_defocus, self.bounds))

    def __call__(
        self, t: int, variance_history: np.ndarray
    ) -> tuple[CurvatureSensor, np.ndarray] | None:
        """Loop hook (see :func:`curvao.control.loop.run_closed_loop`)."""
        if not self.due(t):
            return None
        new = self.proposal(variance_history)
        if abs(new - self.current) < 1e-9:
            return None
        self.current = new
        self.history.append((t, new))
        return self.make(new)

    def defocus_series(self, iterations: int) -> np.ndarray:
        """Defocus in use at every iteration [m]."""
        out = np.empty(iterations)
        for (t0, value), nxt in zip(
            self.history, [*self.history[1:], (iterations, None)], strict=True
        ):
            out[t0 : nxt[0]] = value
        return out
