"""Typed, frozen settings: the validated configuration, parsed once.

The configuration is read and checked as a nested mapping (:mod:`curvao.config.loading`,
:mod:`curvao.config.validate`); :func:`parse_settings` then turns it into one
:class:`Settings` of frozen dataclasses, one per section, with every value converted to
its type and unit (as the key names say) and every grid expanded to its values. All
below the edges (rule scripts, command line, publishing and replay) takes settings.

A :class:`Settings` also carries the hashes of the configuration it was parsed from (of
the whole and of each stage's sections, :mod:`curvao.config.hashing`): the stores'
provenance and the pipeline's cache keys. A derived object (``dataclasses.replace``)
keeps its parent's hashes, so it must not make a stored product.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from curvao.config.axes import stepped_values, sweep_axes
from curvao.config.hashing import STAGE_SECTIONS, file_digest, named_files, stage_hash
from curvao.config.validate import validate_config

__all__ = [
    "AdaptiveSettings",
    "AtmosphereSettings",
    "BankSettings",
    "CalibrationSettings",
    "ControllerSettings",
    "ImagingSettings",
    "K3Settings",
    "LoopSettings",
    "MagnitudeScanSettings",
    "MirrorSettings",
    "RealizationSettings",
    "ScenarioSettings",
    "SensorSettings",
    "Settings",
    "SourceSettings",
    "SweepSettings",
    "TelescopeSettings",
    "TlsFiles",
    "parse_settings",
]

_frozen = dataclass(frozen=True)


def _floats(values) -> tuple[float, ...]:
    return tuple(float(v) for v in values)


def _optional_float(value) -> float | None:
    return None if value is None else float(value)


@_frozen
class TelescopeSettings:
    """``telescope``: the primary mirror and its sampling."""

    diameter_m: float
    obstruction_m: float
    pupil_pixels: int
    focal_ratio: float

    @property
    def pixel_size_m(self) -> float:
        """Pupil pixel size [m]."""
        return self.diameter_m / self.pupil_pixels

    @property
    def focal_length_m(self) -> float:
        """Focal length of the beam the defocus distances are given in [m]."""
        return self.focal_ratio * self.diameter_m


@_frozen
class SensorSettings:
    """``wfs``: the curvature sensor."""

    wavelength_m: float
    rings: tuple[int, ...]
    outer_collection_radius: float
    grid: int | str
    """Fresnel grid [px], or ``"auto"`` (:func:`curvao.wfs.fresnel.sensor_grid_size`)."""
    field_stop_arcsec: float

    @property
    def n_subapertures(self) -> int:
        """Number of sub-apertures (= actuators)."""
        return int(sum(self.rings))


@_frozen
class MirrorSettings:
    """``dm``: the bimorph mirror."""

    influence_pixels: int
    outer_radius: float
    min_curvature_radius_m: float
    laplacian_per_volt: float


@_frozen
class SourceSettings:
    """``source``: the guide star, the sky and the photon budget."""

    magnitude: float
    sky_magnitude: float
    zero_point: float
    zero_point_per: str
    throughput: float
    photon_noise: bool


@_frozen
class AtmosphereSettings:
    """``atmosphere``: the turbulent layer and the Sec. 3 phase screen."""

    wind_speed_m_s: float
    layer_height_m: float
    outer_scale_m: float | None
    screen_pixels: tuple[int, int]
    subharmonics: int
    screen_file: str | None


@_frozen
class LoopSettings:
    """``loop``: the closed loop of the Sec. 3 sweep."""

    rate_hz: float
    delay_frames: int
    discard_iterations: int
    iterations: int
    science_wavelength_m: float
    gain: float


@_frozen
class CalibrationSettings:
    """``calibration``: the interaction matrix and its inversion."""

    poke_rad: float
    max_condition: float


@_frozen
class BankSettings:
    """``bank``: the defocus distances of the command-matrix bank."""

    defocus_m: tuple[float, ...]

    def defocus_values(self) -> np.ndarray:
        """The bank's defocus distances [m], ascending."""
        return np.asarray(self.defocus_m, dtype=float)


@_frozen
class ImagingSettings:
    """``imaging``: the long-exposure image taken before a loop."""

    exposure_iterations: int
    oversampling: float


@_frozen
class RealizationSettings:
    """``realizations``: how many independent realisations each stage runs."""

    count: int
    sweep_window: int
    longexposure: int
    k3: int
    adaptive: int

    def of(self, stage: str) -> int:
        """Realisations of ``stage``: ``sweep`` (and the fits) reads ``count``; the
        ``longexposure``, ``k3`` and ``adaptive`` stages their own key."""
        if stage == "sweep":
            return self.count
        if stage not in ("longexposure", "k3", "adaptive"):
            raise ValueError(f"unknown stage {stage!r} for realisations")
        return int(getattr(self, stage))


@_frozen
class TlsFiles:
    """``sweep.security``: the client's TLS files (PEM) for a ``tls://`` scheduler."""

    ca_file: str
    cert_file: str
    key_file: str


@_frozen
class SweepSettings:
    """``sweep``: the Sec. 3 grid of closed loops and where it runs."""

    seeing_arcsec: tuple[float, ...]
    defocus_m: tuple[float, ...]
    gain: tuple[float, ...]
    scheduler_address: str | None
    security: TlsFiles | None
    split: str
    divergence_ratio: float
    abort_ratio: float | None

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Seeing [arcsec at 0.5 um], defocus [m] and gain values of the sweep."""
        return (
            np.asarray(self.seeing_arcsec, dtype=float),
            np.asarray(self.defocus_m, dtype=float),
            np.asarray(self.gain, dtype=float),
        )


@_frozen
class ControllerSettings:
    """``adaptive.controller``: the in-loop defocus adjustment."""

    start: int
    period: int
    window: int
    bounds_m: tuple[float, float]


@_frozen
class K3Settings:
    """``adaptive.k3``: the loops that calibrate Eq. 5."""

    iterations: int
    start: int
    window: int


@_frozen
class ScenarioSettings:
    """One entry of ``adaptive.scenarios``: a seeing sequence and the runs made of it.

    Only the parameters of its ``sequence`` are set: ``start_arcsec`` and
    ``stop_arcsec`` (rising); ``low_arcsec``, ``high_arcsec`` and ``seed_offset``
    (random); ``path``, ``format`` and ``mode`` (file).
    """

    name: str
    sequence: str
    steps: int
    initial_seeing_arcsec: float | None
    magnitudes: tuple[float, ...]
    figure: int | None
    zero_point_per: str | None = None
    start_arcsec: float | None = None
    stop_arcsec: float | None = None
    low_arcsec: float | None = None
    high_arcsec: float | None = None
    seed_offset: int | None = None
    path: str | None = None
    format: str | None = None
    mode: str | None = None


@_frozen
class AdaptiveSettings:
    """``adaptive``: the Sec. 4 loops with the defocus adjusted during the run."""

    rate_hz: float
    screen_pixels: tuple[int, int]
    iterations_per_seeing: int
    phase_variance: str
    controller: ControllerSettings
    k3: K3Settings
    scenarios: tuple[ScenarioSettings, ...]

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


@_frozen
class MagnitudeScanSettings:
    """``magnitude_scan``: one Sec. 4 scenario over star magnitudes and zero points."""

    scenario: str
    magnitudes: tuple[float, ...]
    zero_points: tuple[str, ...]


@dataclass(frozen=True)
class Settings:
    """The whole validated configuration, typed and frozen.

    Built by :func:`parse_settings` (from files: :func:`curvao.config.loading.load_settings`);
    one attribute per section of ``config/config.yaml``.

    Attributes
    ----------
    config_hash : str
        Hash of the whole configuration (:func:`curvao.config.hashing.config_hash`).
    stage_hashes : mapping of str to str
        Hash of the sections each stage depends on, by stage
        (:data:`curvao.config.hashing.STAGE_SECTIONS`), with the content of the files
        they name.
    input_files : mapping of str to dict
        The files the configuration names, by dotted key: ``path`` and ``sha256`` of the
        content (:func:`curvao.config.hashing.file_digest`).
    """

    seed: int
    telescope: TelescopeSettings
    wfs: SensorSettings
    dm: MirrorSettings
    source: SourceSettings
    atmosphere: AtmosphereSettings
    loop: LoopSettings
    calibration: CalibrationSettings
    bank: BankSettings
    imaging: ImagingSettings
    realizations: RealizationSettings
    sweep: SweepSettings
    adaptive: AdaptiveSettings
    magnitude_scan: MagnitudeScanSettings | None
    config_hash: str = dataclasses.field(repr=False)
    stage_hashes: dict[str, str] = dataclasses.field(repr=False, compare=False)
    input_files: dict[str, dict[str, str]] = dataclasses.field(
        default_factory=dict, repr=False, compare=False
    )

    def stage_hash(self, stage: str) -> str:
        """Hash of the configuration sections ``stage`` depends on (``"all"``: the whole)."""
        if stage == "all":
            return self.config_hash
        try:
            return self.stage_hashes[stage]
        except KeyError:
            raise ValueError(
                f"unknown stage {stage!r} (known: {', '.join(self.stage_hashes)}, all)"
            ) from None


def _scenario(name: str, spec: Mapping) -> ScenarioSettings:
    kind = str(spec["sequence"])
    extra: dict = {}
    if kind == "rising":
        extra = {
            "start_arcsec": float(spec["start_arcsec"]),
            "stop_arcsec": float(spec["stop_arcsec"]),
        }
    elif kind == "random":
        extra = {
            "low_arcsec": float(spec["low_arcsec"]),
            "high_arcsec": float(spec["high_arcsec"]),
            "seed_offset": int(spec["seed_offset"]),
        }
    elif kind == "file":
        extra = {
            "path": str(spec["path"]),
            "format": str(spec["format"]),
            "mode": str(spec["mode"]),
        }
    zp = spec.get("zero_point_per")
    return ScenarioSettings(
        name=str(name),
        sequence=kind,
        steps=int(spec["steps"]),
        initial_seeing_arcsec=_optional_float(spec["initial_seeing_arcsec"]),
        magnitudes=_floats(spec["magnitudes"]),
        figure=None if spec["figure"] is None else int(spec["figure"]),
        zero_point_per=None if zp is None else str(zp),
        **extra,
    )


def parse_settings(
    cfg: Mapping, *, validate: bool = True, base_dir: str | Path | None = None
) -> Settings:
    """Turn a configuration mapping into :class:`Settings`.

    Parameters
    ----------
    cfg : mapping
        The merged configuration (from :func:`curvao.config.load_config`, or Snakemake's
        ``config``).
    validate : bool
        Check it first with :func:`curvao.config.validate_config` (default). Pass False
        only for a mapping that has just been validated.
    base_dir : str or Path, optional
        Directory relative file paths start from, for the validation (default: the
        current directory).

    Raises
    ------
    ConfigError
        If ``validate`` and the configuration is invalid.
    """
    if validate:
        validate_config(cfg, base_dir)
    tel, wfs, dm, src, atm = (cfg[k] for k in ("telescope", "wfs", "dm", "source", "atmosphere"))
    loop, sw, ad, rz = (cfg[k] for k in ("loop", "sweep", "adaptive", "realizations"))
    seeing, sweep_defocus, gains = sweep_axes(cfg)
    security = sw["security"]
    scan = cfg["magnitude_scan"]
    ctl, k3 = ad["controller"], ad["k3"]
    return Settings(
        seed=int(cfg["seed"]),
        telescope=TelescopeSettings(
            diameter_m=float(tel["diameter_m"]),
            obstruction_m=float(tel["obstruction_m"]),
            pupil_pixels=int(tel["pupil_pixels"]),
            focal_ratio=float(tel["focal_ratio"]),
        ),
        wfs=SensorSettings(
            wavelength_m=float(wfs["wavelength_m"]),
            rings=tuple(int(k) for k in wfs["rings"]),
            outer_collection_radius=float(wfs["outer_collection_radius"]),
            grid=wfs["grid"] if wfs["grid"] == "auto" else int(wfs["grid"]),
            field_stop_arcsec=float(wfs["field_stop_arcsec"]),
        ),
        dm=MirrorSettings(
            influence_pixels=int(dm["influence_pixels"]),
            outer_radius=float(dm["outer_radius"]),
            min_curvature_radius_m=float(dm["min_curvature_radius_m"]),
            laplacian_per_volt=float(dm["laplacian_per_volt"]),
        ),
        source=SourceSettings(
            magnitude=float(src["magnitude"]),
            sky_magnitude=float(src["sky_magnitude"]),
            zero_point=float(src["zero_point"]),
            zero_point_per=str(src["zero_point_per"]),
            throughput=float(src["throughput"]),
            photon_noise=bool(src["photon_noise"]),
        ),
        atmosphere=AtmosphereSettings(
            wind_speed_m_s=float(atm["wind_speed_m_s"]),
            layer_height_m=float(atm["layer_height_m"]),
            outer_scale_m=_optional_float(atm["outer_scale_m"]),
            screen_pixels=(int(atm["screen_pixels"][0]), int(atm["screen_pixels"][1])),
            subharmonics=int(atm["subharmonics"]),
            screen_file=None if not atm["screen_file"] else str(atm["screen_file"]),
        ),
        loop=LoopSettings(
            rate_hz=float(loop["rate_hz"]),
            delay_frames=int(loop["delay_frames"]),
            discard_iterations=int(loop["discard_iterations"]),
            iterations=int(loop["iterations"]),
            science_wavelength_m=float(loop["science_wavelength_m"]),
            gain=float(loop["gain"]),
        ),
        calibration=CalibrationSettings(
            poke_rad=float(cfg["calibration"]["poke_rad"]),
            max_condition=float(cfg["calibration"]["max_condition"]),
        ),
        bank=BankSettings(defocus_m=_floats(stepped_values(cfg, "bank.defocus_m"))),
        imaging=ImagingSettings(
            exposure_iterations=int(cfg["imaging"]["exposure_iterations"]),
            oversampling=float(cfg["imaging"]["oversampling"]),
        ),
        realizations=RealizationSettings(
            **{k: int(rz[k]) for k in ("count", "sweep_window", "longexposure", "k3", "adaptive")}
        ),
        sweep=SweepSettings(
            seeing_arcsec=_floats(seeing),
            defocus_m=_floats(sweep_defocus),
            gain=_floats(gains),
            scheduler_address=sw["scheduler_address"] or None,
            security=None if not security else TlsFiles(**{k: str(v) for k, v in security.items()}),
            split=str(sw["split"]),
            divergence_ratio=float(sw["divergence_ratio"]),
            abort_ratio=_optional_float(sw["abort_ratio"]),
        ),
        adaptive=AdaptiveSettings(
            rate_hz=float(ad["rate_hz"]),
            screen_pixels=(int(ad["screen_pixels"][0]), int(ad["screen_pixels"][1])),
            iterations_per_seeing=int(ad["iterations_per_seeing"]),
            phase_variance=str(ad["phase_variance"]),
            controller=ControllerSettings(
                start=int(ctl["start"]),
                period=int(ctl["period"]),
                window=int(ctl["window"]),
                bounds_m=(float(ctl["bounds_m"][0]), float(ctl["bounds_m"][1])),
            ),
            k3=K3Settings(
                iterations=int(k3["iterations"]), start=int(k3["start"]), window=int(k3["window"])
            ),
            scenarios=tuple(_scenario(name, spec) for name, spec in ad["scenarios"].items()),
        ),
        magnitude_scan=None
        if scan is None
        else MagnitudeScanSettings(
            scenario=str(scan["scenario"]),
            magnitudes=_floats(scan["magnitudes"]),
            zero_points=tuple(str(z) for z in scan["zero_points"]),
        ),
        config_hash=stage_hash(cfg, "all"),
        stage_hashes={stage: stage_hash(cfg, stage) for stage in STAGE_SECTIONS},
        input_files={
            key: {"path": path, "sha256": file_digest(path)}
            for key, path in named_files(cfg).items()
        },
    )
