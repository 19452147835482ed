"""The Sec. 4 sections: ``adaptive`` (the controller, the k3 loops, the scenarios) and
``magnitude_scan``."""

from __future__ import annotations

import re
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from curvao.atmosphere import seeing_files, seeing_sequences
from curvao.config.messages import ConfigError, _below, _not_allowed
from curvao.config.sections.base import Section, entries_by_name, existing_file, setting
from curvao.config.sections.system import screen_columns

if TYPE_CHECKING:
    from curvao.config.settings import Settings

__all__ = [
    "AdaptiveSettings",
    "ControllerSettings",
    "K3Settings",
    "MagnitudeScanSettings",
    "ScenarioSettings",
]

Seeing = Annotated[float, Field(ge=0.01, le=5)]
Magnitude = Annotated[float, Field(ge=-5, le=30)]
ZeroPointPer = Literal["m2", "aperture"]
Side16 = Annotated[int, Field(ge=16)]
Positive = Annotated[float, Field(gt=0)]

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
_KIND_KEYS: dict[str, tuple[str, ...]] = {
    "rising": ("start_arcsec", "stop_arcsec"),
    "random": ("low_arcsec", "high_arcsec", "seed_offset"),
    "file": ("path", "format", "mode"),
}


# ---------------------------------------------------------------------------------------
# adaptive
# ---------------------------------------------------------------------------------------


class ControllerSettings(Section):
    """``adaptive.controller``: the in-loop defocus adjustment
    (:class:`curvao.control.defocus_control.DefocusController`): from iteration start,
    every period iterations, Eq. 5 on the mirror-phase variance averaged over the last
    window iterations, snapped to the bank within bounds_m."""

    key: ClassVar[str] = "adaptive.controller"

    start: int = setting(
        300, "first adjustment before this iteration, >= window", origin="Sec. 4", ge=1
    )
    period: int = setting(
        4, "iterations between two adjustments", origin="Sec. 4: every 4th iteration", ge=1
    )
    window: int = setting(
        100,
        "iterations averaged in the mirror-phase variance",
        origin="Sec. 4: the last 100 iterations (0.5 s)",
        ge=1,
    )
    bounds_m: tuple[Positive, Positive] = setting(
        [0.1, 3.0],
        "the defocus is snapped to the bank within [low, high] [m]",
        origin="Sec. 4",
    )

    @model_validator(mode="after")
    def _window_and_bounds(self) -> ControllerSettings:
        key = "adaptive.controller"
        _below(f"{key}.window", self.window, f"{key}.start", self.start, strict=False)
        lo, hi = self.bounds_m
        if lo >= hi:
            raise _not_allowed(
                f"{key}.bounds_m", list(self.bounds_m), "[low, high] with low < high"
            )
        return self


class K3Settings(Section):
    """``adaptive.k3``: the loops that calibrate Eq. 5, one per seeing of the sweep at
    its (l0, g0); the windowed mirror-phase variance at iterations start .. iterations - 1."""

    key: ClassVar[str] = "adaptive.k3"

    iterations: int = setting(500, "iterations of each loop, > start", origin="Sec. 4", ge=1)
    start: int = setting(
        300,
        "first iteration whose windowed variance is used, >= window",
        origin="Sec. 4 (200 estimates per seeing)",
        ge=1,
    )
    window: int = setting(100, "iterations in each windowed variance", origin="Sec. 4", ge=1)

    @model_validator(mode="after")
    def _window_within_run(self) -> K3Settings:
        key = "adaptive.k3"
        _below(f"{key}.window", self.window, f"{key}.start", self.start, strict=False)
        _below(f"{key}.start", self.start, f"{key}.iterations", self.iterations)
        return self


def _scenario_schema(schema: dict) -> None:
    # The name is the entry's key, not one of its keys; each sequence needs its own keys.
    schema["properties"].pop("name", None)
    schema["required"] = ["sequence", "steps", "initial_seeing_arcsec", "magnitudes", "figure"]
    schema["allOf"] = [
        {
            "if": {"properties": {"sequence": {"const": kind}}, "required": ["sequence"]},
            "then": {"required": list(keys)},
        }
        for kind, keys in _KIND_KEYS.items()
    ]


class ScenarioSettings(BaseModel):
    """One entry of ``adaptive.scenarios``: a seeing sequence and the runs made of it.

    Only the parameters of its ``sequence`` are set: ``start_arcsec`` and
    ``stop_arcsec`` (rising); ``low_arcsec``, ``high_arcsec`` and ``seed_offset``
    (random); ``path``, ``format`` and ``mode`` (file).
    """

    model_config = ConfigDict(frozen=True, extra="forbid", json_schema_extra=_scenario_schema)

    name: str = Field(description="the scenario's key in adaptive.scenarios")
    sequence: Literal["rising", "random", "file"] = Field(
        description="kind of seeing sequence (curvao.atmosphere.seeing_sequences)"
    )
    steps: Annotated[int, Field(ge=1)] = Field(
        description="seeing values, each adaptive.iterations_per_seeing iterations long"
    )
    initial_seeing_arcsec: Seeing | None = Field(
        description="seeing of the long-exposure image that sets the initial defocus by "
        "Eq. 4 [arcsec]; it replaces the first step's seeing; null: the first step's seeing"
    )
    magnitudes: tuple[Magnitude, ...] = Field(
        min_length=1,
        json_schema_extra={"uniqueItems": True},
        description="star magnitudes: one adjusted and one held run per magnitude",
    )
    figure: Literal[4, 5, 6] | None = Field(
        description="the paper figure drawn from this scenario (4, 5 or 6), or null"
    )
    zero_point_per: ZeroPointPer | None = Field(
        None,
        description="this scenario's reading of source.zero_point, replacing the source's: "
        "m2 (Table 1) or aperture (YAO); null or absent: the source's",
    )
    start_arcsec: Seeing = Field(None, description="rising: seeing of the first step [arcsec]")
    stop_arcsec: Seeing = Field(None, description="rising: seeing of the last step [arcsec]")
    low_arcsec: Seeing = Field(
        None, description="random: lower bound of the uniform draws [arcsec]"
    )
    high_arcsec: Seeing = Field(
        None, description="random: upper bound of the uniform draws [arcsec]"
    )
    seed_offset: Annotated[int, Field(ge=0)] = Field(
        None,
        description="random: the draws come from numpy.random.default_rng([seed, 2, seed_offset])",
    )
    path: Annotated[str, StringConstraints(min_length=1)] = Field(
        None,
        description="file: the recorded seeing file, relative to the directory Snakemake "
        "runs in, or absolute",
    )
    format: Literal["auto", "mkwc", "csv"] = Field(
        None, description="file: its format (curvao.atmosphere.seeing_files.read_seeing_file)"
    )
    mode: Literal["time", "index"] = Field(
        None,
        description="file: index = sample k to step k; time = a 1:1 replay "
        "(curvao.atmosphere.seeing_sequences.resample_to_steps)",
    )

    @property
    def key(self) -> str:
        """The scenario's dotted key."""
        return f"adaptive.scenarios.{self.name}"

    @model_validator(mode="after")
    def _name_and_sequence_keys(self) -> ScenarioSettings:
        if not _NAME.fullmatch(self.name):
            raise ConfigError(
                f"config key '{self.key}': scenario name {self.name!r} is not allowed (must "
                "start with a letter and hold only letters, digits, '_' and '-')"
            )
        own = _KIND_KEYS[self.sequence]
        for k in (k for keys in _KIND_KEYS.values() for k in keys if k not in own):
            if k in self.model_fields_set:
                raise ConfigError(
                    f"config key '{self.key}.{k}': not used by sequence {self.sequence!r} "
                    f"(its keys: {', '.join(own)}); remove it"
                )
        if self.sequence == "random" and self.low_arcsec > self.high_arcsec:
            raise _not_allowed(
                f"{self.key}.low_arcsec",
                self.low_arcsec,
                f"<= {self.key}.high_arcsec = {self.high_arcsec!r}",
            )
        return self


_FIGURE_RUNS = {"steps": 14, "magnitudes": [5.0]}  # 70 s / 5 s; Table 1's star
_FIG5_DRAWS = {"sequence": "random", "low_arcsec": 0.1, "high_arcsec": 1.8}  # Table 1 (Sec. 4)

DEFAULT_SCENARIOS: dict[str, dict] = {
    "rising": {
        "sequence": "rising",
        "start_arcsec": 0.2,
        "stop_arcsec": 1.4,
        **_FIGURE_RUNS,
        "initial_seeing_arcsec": 0.2,
        "figure": 4,
    },
    "random": {
        **_FIG5_DRAWS,
        **_FIGURE_RUNS,
        "seed_offset": 0,
        "initial_seeing_arcsec": 0.15,
        "figure": 5,
    },
    "faint": {
        **_FIG5_DRAWS,
        "steps": 14,
        "seed_offset": 0,
        "initial_seeing_arcsec": 1.6,
        "magnitudes": [5.0, 9.0, 11.0],
        "figure": 6,
    },
    "faint_aperture": {
        **_FIG5_DRAWS,
        "steps": 14,
        "seed_offset": 0,
        "initial_seeing_arcsec": 1.6,
        "magnitudes": [5.0, 9.0, 11.0],
        "figure": None,
        "zero_point_per": "aperture",
    },
}
"""The default scenarios, in the order the default file writes their keys."""

SCENARIO_NOTES: dict[str, str] = {
    "rising": "Fig. 4: seeing rising from 0.2 to 1.4 arcsec (Sec. 4 text and Table 1; the "
    "caption's 0.05 arcsec steps would reach 0.85), the long-exposure image at 0.2 arcsec",
    "random": "Fig. 5: seeing drawn at random in 0.1 .. 1.8 arcsec every 5 s, from "
    "rng([seed, 2, seed_offset]) (our choice), the long-exposure image at 0.15 arcsec",
    "faint": "Fig. 6: the draws of Fig. 5 (our choice: only the first step differs), the "
    "initial defocus set at 1.6 arcsec, magnitudes 5, 9, 11",
    "faint_aperture": "Fig. 6 with YAO's photon budget, the zero point per telescope "
    "aperture (2.5e7 photons per frame at magnitude 5 and 1 kHz), which leaves photon "
    "noise negligible even at magnitude 11 (our addition)",
}
"""One line on each default scenario, for the default file and the reference page."""

RECORDED_EXAMPLE = {
    "sequence": "file",
    "path": "data/dimm.dat",
    "format": "auto",
    "mode": "index",
    "steps": 14,
    "initial_seeing_arcsec": None,
    "magnitudes": [5.0],
    "figure": None,
}
"""A ``sequence: file`` scenario (no recording ships with curvao), written commented out
in the default file."""

Scenarios = entries_by_name(ScenarioSettings, minProperties=1)


class AdaptiveSettings(Section):
    """``adaptive``: Sec. 4, the defocus adjusted during the loop (the k3 calibration of
    Eq. 5, the in-loop controller, the scenarios of Figs. 3-6)."""

    key: ClassVar[str] = "adaptive"

    rate_hz: float = setting(
        200.0,
        "loop rate of the Sec. 4 runs [Hz]; the wind moves 2 m/s / 200 Hz = 0.28 px per frame",
        origin="Table 1 (Sec. 4)",
        gt=0,
    )
    screen_pixels: tuple[Side16, Side16] = setting(
        [256, 4352],
        "the Sec. 4 phase screen as [rows, columns] [px], generated in this stage from "
        "rng([seed, 1]), apart from the Sec. 3 screen; the loops start at column 0. A 70 s "
        "run moves the 237 px window by 3898 px and needs 4136 columns, and the "
        "subharmonic screen is not periodic (curvao.atmosphere.phase_screens): "
        "4352 = 17 x 256, square FFT cells",
        origin="our choice (Table 1 gives 4096 x 256 for Sec. 4)",
    )
    iterations_per_seeing: int = setting(
        1000,
        "iterations between two seeing changes (the screen is rescaled to the next seeing)",
        origin="Sec. 4: every 5 s",
        ge=1,
    )
    phase_variance: Literal["grid", "pupil", "higher_order"] = setting(
        "grid",
        "the mirror-phase variance sigma_phi^2 of Eq. 5 that k3 and the controller read: "
        "grid = the paper's, the sum of phi^2 over the M x M influence-function grid "
        "divided by M^2, piston kept; pupil = the variance over the pupil pixels, piston "
        "removed; higher_order = the same with tip and tilt removed too (not the paper's; "
        "calibrate k3 with it) (curvao.control.defocus_control.variance_form)",
        origin="Sec. 4",
    )
    controller: ControllerSettings = Field(
        default_factory=ControllerSettings,
        description="the in-loop defocus adjustment "
        "(curvao.control.defocus_control.DefocusController)",
    )
    k3: K3Settings = Field(
        default_factory=K3Settings,
        description="the calibration of Eq. 5: one loop per seeing of the sweep at its (l0, g0)",
    )
    scenarios: Scenarios = setting(
        DEFAULT_SCENARIOS,
        "the Sec. 4 runs by name (a letter, then letters, digits, '_' or '-'); each runs "
        "with the defocus adjusted and held at its initial value",
    )

    @property
    def step_s(self) -> float:
        """Duration of one seeing step [s]."""
        return self.iterations_per_seeing / self.rate_hz

    def scenario(self, name: str) -> ScenarioSettings:
        """The configured scenario ``name``."""
        for spec in self.scenarios:
            if spec.name == name:
                return spec
        known = ", ".join(s.name for s in self.scenarios)
        raise KeyError(f"no scenario {name!r} in adaptive.scenarios (configured: {known})")

    @model_validator(mode="after")
    def _one_scenario_per_figure(self) -> AdaptiveSettings:
        figures: dict[int, str] = {}
        for spec in self.scenarios:
            if spec.figure is None:
                continue
            if spec.figure in figures:
                raise _not_allowed(
                    f"{spec.key}.figure",
                    spec.figure,
                    f"another figure than scenario {figures[spec.figure]!r} draws",
                )
            figures[spec.figure] = spec.name
        _below(
            "adaptive.controller.window",
            self.controller.window,
            "adaptive.iterations_per_seeing",
            self.iterations_per_seeing,
            ", so that the variance estimate can see a single seeing step",
            strict=False,
        )
        return self

    def check(self, settings: Settings) -> None:
        """Against the other sections: the bounds hold a bank defocus; the screen holds
        the influence-function grid and the longest run; the loop's delay and discarded
        iterations are shorter than the k3 loops and the shortest run, which the
        controller must act in."""
        lo, hi = self.controller.bounds_m
        bank = settings.bank.defocus_values()
        if not np.any((bank >= lo - 1e-9) & (bank <= hi + 1e-9)):
            raise _not_allowed(
                "adaptive.controller.bounds_m",
                list(self.controller.bounds_m),
                f"a range holding a bank defocus (bank.defocus_m gives {bank.tolist()})",
            )
        rows, cols = self.screen_pixels
        n_if = settings.dm.influence_pixels
        if rows < n_if:
            raise _not_allowed(
                "adaptive.screen_pixels[0]", rows, f">= dm.influence_pixels = {n_if}"
            )
        lengths = {s.key: s.steps * self.iterations_per_seeing for s in self.scenarios}
        longest = max(self.k3.iterations, *lengths.values())
        needed = screen_columns(
            settings.telescope.pixel_size_m,
            settings.atmosphere.wind_speed_m_s,
            self.rate_hz,
            n_if,
            longest,
        )
        if cols < needed:
            raise _not_allowed(
                "adaptive.screen_pixels[1]",
                cols,
                f">= {needed}: the longest run ({longest} iterations at {self.rate_hz!r} Hz) "
                "moves the pupil window that far, and the screen does not wrap smoothly",
            )
        shortest_key = min(lengths, key=lengths.get)
        self._check_runs(settings, lengths[shortest_key], shortest_key)

    def _check_runs(self, settings: Settings, shortest: int, shortest_key: str) -> None:
        loop, ctl, k3 = settings.loop, self.controller, self.k3
        delay, discard = loop.delay_frames, loop.discard_iterations
        k3_kept = "adaptive.k3.iterations - adaptive.k3.start"
        k3_why = ", the iterations whose mirror variance the k3 fit uses"
        _below("loop.delay_frames", delay, k3_kept, k3.iterations - k3.start, k3_why)
        _below("loop.discard_iterations", discard, "adaptive.k3.iterations", k3.iterations)
        run = f"{shortest_key}.steps * adaptive.iterations_per_seeing"
        _below("loop.discard_iterations", discard, run, shortest, ", the shortest run")
        _below("loop.delay_frames", delay, f"{run} - loop.discard_iterations", shortest - discard)
        never = ": the controller would never act in that run"
        _below("adaptive.controller.start", ctl.start, run, shortest, never)

    def check_files(self, settings: Settings, base: Path) -> None:
        """Every recorded seeing file is read in full and mapped onto its steps."""
        for spec in self.scenarios:
            if spec.sequence != "file":
                continue
            path = existing_file(f"{spec.key}.path", spec.path, base)
            try:
                t, s = seeing_files.read_seeing_file(path, spec.format)
            except seeing_files.SeeingFileError as err:
                raise ConfigError(f"config key '{spec.key}.path': {err}") from None
            except OSError as err:
                raise ConfigError(
                    f"config key '{spec.key}.path': {str(path)!r} cannot be read "
                    f"({err.strerror or err})"
                ) from None
            try:
                seeing_sequences.resample_to_steps(t, s, spec.steps, self.step_s, spec.mode)
            except ValueError as err:
                raise ConfigError(f"config key '{spec.key}': {path}: {err}") from None


# ---------------------------------------------------------------------------------------
# magnitude_scan
# ---------------------------------------------------------------------------------------


class MagnitudeScanSettings(Section):
    """``magnitude_scan``: Fig. 6 over more magnitudes
    (:mod:`curvao.pipeline.adaptive.magnitude_scan`):
    one scenario run adjusted and held for every star magnitude and zero-point reading,
    realizations.adaptive times; the average Strehl gained by adjusting as a function of
    the photons per sub-aperture. null: no scan."""

    key: ClassVar[str] = "magnitude_scan"

    scenario: Annotated[str, StringConstraints(min_length=1)] = setting(
        "faint",
        "the scenario of adaptive.scenarios to scan (its seeing sequence, steps and "
        "initial seeing)",
        origin="Fig. 6",
    )
    magnitudes: tuple[Magnitude, ...] = setting(
        [5.0, 9.0, 11.0, 13.0, 15.0, 16.0, 17.0, 18.0],
        "star magnitudes of the scan",
        origin="our choice: the paper's 5, 9, 11 and on to 10 star photons per sub-aperture "
        "and frame (per aperture, magnitude 18)",
        min_length=1,
        unique=True,
    )
    zero_points: tuple[ZeroPointPer, ...] = setting(
        ["m2", "aperture"],
        "readings of source.zero_point to scan: m2 (per m^2, Table 1), aperture (per "
        "telescope aperture, YAO); 16 run pairs x realizations.adaptive: 256 runs of 14000 "
        "iterations by default",
        min_length=1,
        unique=True,
    )

    def check_scan(self, settings: Settings) -> None:
        """The scenario is configured; photon noise is on (without it every magnitude
        gives the same loop). Checked by the stages that run the scan
        (:func:`curvao.pipeline.adaptive.magnitude_scan.check_magnitude_scan`), not by every reader
        of the configuration: a library user may turn the noise off."""
        names = [spec.name for spec in settings.adaptive.scenarios]
        if self.scenario not in names:
            raise ConfigError(
                f"config key 'magnitude_scan.scenario': {self.scenario!r} is not allowed "
                f"(must be a scenario of adaptive.scenarios: {', '.join(map(repr, names))})"
            )
        if not settings.source.photon_noise:
            raise ConfigError(
                "config key 'magnitude_scan': a scan is not allowed while source.photon_noise "
                "is false (every magnitude would give the same loop); set magnitude_scan to null"
            )
