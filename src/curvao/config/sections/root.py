"""The root of the configuration model: :class:`Settings`, one field per section, and the
checks between sections."""

from __future__ import annotations

import copy
import types
import typing
from pathlib import Path
from typing import Any, ClassVar

from pydantic import Field, PrivateAttr, model_validator
from pydantic.fields import FieldInfo

from curvao.config.sections.adaptive import AdaptiveSettings, MagnitudeScanSettings
from curvao.config.sections.base import Section, setting
from curvao.config.sections.loop import (
    BankSettings,
    CalibrationSettings,
    ImagingSettings,
    LoopSettings,
    RealizationSettings,
)
from curvao.config.sections.sweep import SweepSettings
from curvao.config.sections.system import (
    AtmosphereSettings,
    MirrorSettings,
    SensorSettings,
    SourceSettings,
    TelescopeSettings,
)

__all__ = [
    "Settings",
    "default_config",
    "file_form",
    "section_class",
]


def _section(cls: type[Section], description: str):
    return Field(default_factory=cls, description=description)


class Settings(Section):
    """The whole configuration, typed and frozen: one attribute per section.

    Built by :func:`parse_settings` (from files: :func:`curvao.config.loading.load_settings`).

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

    key: ClassVar[str] = ""

    seed: int = setting(
        20100101, "master random seed of the phase screens and the photon noise", ge=0
    )
    telescope: TelescopeSettings = _section(
        TelescopeSettings, "the primary mirror and its sampling"
    )
    wfs: SensorSettings = _section(SensorSettings, "the curvature sensor")
    dm: MirrorSettings = _section(MirrorSettings, "the bimorph mirror")
    source: SourceSettings = _section(
        SourceSettings, "the guide star, the sky and the photon budget"
    )
    atmosphere: AtmosphereSettings = _section(
        AtmosphereSettings, "the turbulent layer and the Sec. 3 phase screen"
    )
    loop: LoopSettings = _section(LoopSettings, "the closed loop of the Sec. 3 sweep")
    calibration: CalibrationSettings = _section(
        CalibrationSettings, "the interaction matrix and its inversion"
    )
    bank: BankSettings = _section(BankSettings, "the command-matrix bank")
    imaging: ImagingSettings = _section(
        ImagingSettings, "the long-exposure image taken before a loop"
    )
    realizations: RealizationSettings = _section(
        RealizationSettings,
        "independent realisations, each its own phase screens and noise streams derived "
        "from the master seed (curvao.seeds); realisation 0 is the "
        "single-screen run, and results carry a realization dimension",
    )
    sweep: SweepSettings = _section(
        SweepSettings,
        "Sec. 3: every (seeing, defocus, gain) is one closed loop of loop.iterations",
    )
    adaptive: AdaptiveSettings = _section(
        AdaptiveSettings, "Sec. 4: the defocus adjusted during the loop (k3, Figs. 3-6)"
    )
    magnitude_scan: MagnitudeScanSettings | None = _section(
        MagnitudeScanSettings,
        "Fig. 6 over more magnitudes (curvao.pipeline.adaptive.magnitude_scan): the Strehl gained "
        "by adjusting the defocus against holding it, as a function of the photons per "
        "sub-aperture; null: no scan",
    )

    _config_hash: str = PrivateAttr("")
    _stage_hashes: dict[str, str] = PrivateAttr(default_factory=dict)
    _input_files: dict[str, dict[str, str]] = PrivateAttr(default_factory=dict)

    @model_validator(mode="after")
    def _sections_agree(self) -> Settings:
        # In the order a reader meets the keys in the default file.
        for section in (self.wfs, self.dm, self.atmosphere, self.realizations, self.bank):
            section.check(self)
        self.sweep.check(self)
        self.adaptive.check(self)
        return self

    def check_files(self, base: Path) -> None:
        """Read the files the configuration names: the screen file (header, values,
        length), the TLS files, every recorded seeing file (in full, mapped onto its
        scenario's steps); relative paths start from ``base``."""
        self.atmosphere.check_files(self, base)
        self.sweep.check_files(self, base)
        self.adaptive.check_files(self, base)

    @property
    def config_hash(self) -> str:
        """Hash of the whole configuration."""
        return self._config_hash

    @property
    def stage_hashes(self) -> dict[str, str]:
        """Hash of the sections each stage depends on, by stage."""
        return self._stage_hashes

    @property
    def input_files(self) -> dict[str, dict[str, str]]:
        """The files the configuration names, by dotted key: ``path`` and ``sha256``."""
        return self._input_files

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


def section_class(info: FieldInfo) -> type[Section] | None:
    """The section model a field holds with its defaults (a section of the default file),
    or None (also for a mapping that defaults to null, such as ``sweep.security``)."""
    if info.default_factory is None:
        return None
    annotation = info.annotation
    candidates = typing.get_args(annotation) if _is_union(annotation) else (annotation,)
    for candidate in candidates:
        if isinstance(candidate, type) and issubclass(candidate, Section):
            return candidate
    return None


def _is_union(annotation: Any) -> bool:
    return typing.get_origin(annotation) in (typing.Union, types.UnionType)


def file_form(value: Any) -> Any:
    """A default as a configuration file writes it (tuples as lists)."""
    if isinstance(value, dict):
        return {k: file_form(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [file_form(v) for v in value]
    return copy.deepcopy(value)


def _defaults(model: type[Section]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, info in model.model_fields.items():
        section = section_class(info)
        out[name] = _defaults(section) if section is not None else file_form(info.default)
    return out


def default_config() -> dict[str, Any]:
    """The default configuration, every key, as a nested mapping in file form: the
    paper's system (Table 1) and the full reproduction."""
    return _defaults(Settings)
