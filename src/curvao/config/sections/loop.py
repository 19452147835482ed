"""The sections of the closed loop and its calibration: ``loop``, ``calibration``,
``bank``, ``imaging`` and ``realizations``."""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np
from pydantic import model_validator

from curvao.config.messages import ConfigError, _below, _not_allowed
from curvao.config.sections.base import Section, setting, stepped_range

if TYPE_CHECKING:
    from curvao.config.settings import Settings

__all__ = [
    "BankSettings",
    "CalibrationSettings",
    "ImagingSettings",
    "LoopSettings",
    "RealizationSettings",
]

BankDefocus = stepped_range(gt=0)


class LoopSettings(Section):
    """``loop``: the closed loop of the Sec. 3 sweep."""

    key: ClassVar[str] = "loop"

    rate_hz: float = setting(1000.0, "loop rate [Hz]", origin="Sec. 3", gt=0)
    delay_frames: int = setting(0, "read-out latency [frames]", origin="Table 1: latency 0 s", ge=0)
    discard_iterations: int = setting(
        50, "first iterations left out of the averages, < iterations", origin="Table 1", ge=0
    )
    iterations: int = setting(3000, "iterations of a loop", origin="Sec. 3: 3 s at 1 kHz", ge=1)
    science_wavelength_m: float = setting(
        1.65e-6, "imaging wavelength of the Strehl ratio [m]", origin="Table 1", gt=0, lt=1e-4
    )
    gain: float = setting(
        0.5,
        "integrator gain of a single loop (curvao loop, curvao.closed_loop); Sec. 3 scans "
        "g = 0.1 .. 1.0 (sweep.gain)",
        origin="our choice",
        gt=0,
        le=2,
    )

    @model_validator(mode="after")
    def _averages_keep_iterations(self) -> LoopSettings:
        if self.discard_iterations >= self.iterations:
            raise _not_allowed(
                "loop.discard_iterations",
                self.discard_iterations,
                f"< loop.iterations = {self.iterations!r}",
            )
        _below(
            "loop.delay_frames",
            self.delay_frames,
            "loop.iterations - loop.discard_iterations",
            self.iterations - self.discard_iterations,
            ", the iterations the averages keep",
        )
        return self


class CalibrationSettings(Section):
    """``calibration``: the interaction matrix and its inversion."""

    key: ClassVar[str] = "calibration"

    poke_rad: float = setting(
        0.1,
        "peak sensing-wavelength phase of a push-pull calibration poke [rad]",
        origin="our choice",
        gt=0,
    )
    max_condition: float = setting(
        15.0,
        "condition-number cap of every command matrix: singular modes weaker than "
        "1 / max_condition of the strongest are left out (measured in "
        "docs/reproduction.md, 'The reconstructor')",
        origin="YAO's mat.condition in its curvature examples",
        gt=1,
    )


class BankSettings(Section):
    """``bank``: the defocus distances of the command-matrix bank."""

    key: ClassVar[str] = "bank"

    defocus_m: BankDefocus = setting(
        {"start": 0.1, "stop": 3.0, "step": 0.1},
        "defocus distances of the command-matrix bank [m], start .. stop; each a whole "
        "number of millimetres, stop below the focal length",
        origin="Sec. 4: 30 command matrices",
    )

    def defocus_values(self) -> np.ndarray:
        """The bank's defocus distances [m], ascending."""
        return np.asarray(self.defocus_m, dtype=float)

    @model_validator(mode="after")
    def _whole_millimetres(self) -> BankSettings:
        for value in self.defocus_m:
            if abs(round(value, 3) - value) > 1e-9:
                raise ConfigError(
                    f"config key 'bank.defocus_m': defocus {float(value)!r} m is not allowed "
                    "(every defocus of the bank must be a whole number of millimetres, which "
                    "the 0.001 m file labels record exactly)"
                )
        return self

    def check(self, settings: Settings) -> None:
        """The bank ends before the focal length."""
        focal_length = settings.telescope.focal_length_m
        if self.defocus_m[-1] >= focal_length:
            raise _not_allowed(
                "bank.defocus_m.stop",
                self.defocus_m[-1],
                "< the focal length telescope.focal_ratio * telescope.diameter_m = "
                f"{focal_length:g} m",
            )


class ImagingSettings(Section):
    """``imaging``: the long-exposure image taken before a loop."""

    key: ClassVar[str] = "imaging"

    exposure_iterations: int = setting(
        500,
        "frames summed for the long-exposure image taken before a loop",
        origin="our choice (not given)",
        ge=1,
    )
    oversampling: float = setting(
        2, "image pixels per lambda/D (2 = Nyquist sampling)", origin="our choice", ge=1
    )


class RealizationSettings(Section):
    """``realizations``: how many independent realisations each stage runs.

    Each realisation has its own phase screens and noise streams, derived from the master
    seed (:mod:`curvao.seeds`); realisation 0 is the single-screen run.
    Results carry a ``realization`` dimension.
    """

    key: ClassVar[str] = "realizations"

    count: int = setting(
        4,
        "realisations R of the Sec. 3 sweep and its fits (l0, g0, k2: mean +- spread "
        "over R); realisation 0 runs the whole grid",
        origin="our choice",
        ge=1,
        le=64,
    )
    sweep_window: int = setting(
        2,
        "realisations > 0 run, per seeing, the defocus values within this many grid steps "
        "of realisation 0's optimum, widened while their own optimum is on the window's edge",
        origin="our choice",
        ge=1,
        le=100,
    )
    longexposure: int = setting(
        16,
        "realisations of the long-exposure theta50, >= count (the fits use one per sweep "
        "realisation)",
        origin="our choice",
        ge=1,
        le=256,
    )
    k3: int = setting(
        8, "realisations of the k3 loops (Sec. 4 screens)", origin="our choice", ge=1, le=256
    )
    adaptive: int = setting(
        8,
        "realisations of the Sec. 4 scenario runs (Figs. 3-6) and of the magnitude scan",
        origin="our choice",
        ge=1,
        le=64,
    )

    def of(self, stage: str) -> int:
        """Realisations of ``stage``: ``sweep`` (and the fits) reads ``count``; the
        ``longexposure``, ``k3`` and ``adaptive`` stages their own key."""
        if stage == "sweep":
            return self.count
        if stage not in ("longexposure", "k3", "adaptive"):
            raise ValueError(f"unknown stage {stage!r} for realisations")
        return int(getattr(self, stage))

    @model_validator(mode="after")
    def _one_theta50_per_sweep_realisation(self) -> RealizationSettings:
        if self.longexposure < self.count:
            raise _not_allowed(
                "realizations.longexposure",
                self.longexposure,
                f">= realizations.count = {self.count!r} (the fits use one theta50 per "
                "sweep realisation)",
            )
        return self

    def check(self, settings: Settings) -> None:
        """A screen file is one screen: one realisation."""
        if settings.atmosphere.screen_file and self.count > 1:
            raise _not_allowed(
                "realizations.count",
                self.count,
                "1 while atmosphere.screen_file is set (a file is one screen; realisations "
                "need generated screens)",
            )
