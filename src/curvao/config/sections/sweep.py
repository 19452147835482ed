"""The ``sweep`` section: the Sec. 3 grid of closed loops and where it runs."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field, StringConstraints

from curvao.config.messages import ConfigError, _not_allowed
from curvao.config.sections.base import Section, counted_range, setting, stepped_range

if TYPE_CHECKING:
    from curvao.config.settings import Settings

__all__ = [
    "SweepSettings",
    "TlsFiles",
]

NonEmpty = Annotated[str, StringConstraints(min_length=1)]
SeeingRange = counted_range(ge=0.01, le=5)
DefocusRange = stepped_range(gt=0)
GainRange = stepped_range(gt=0, le=2)


class TlsFiles(Section):
    """``sweep.security``: the client's TLS files (PEM) for a ``tls://`` scheduler; a
    relative path is from the working directory."""

    key: ClassVar[str] = "sweep.security"

    ca_file: NonEmpty = Field(
        description="certificate of the CA that signed the scheduler's and workers' certificates"
    )
    cert_file: NonEmpty = Field(description="the client's certificate, signed by that CA")
    key_file: NonEmpty = Field(
        description="the client certificate's private key (unencrypted; readable by you only)"
    )


class SweepSettings(Section):
    """``sweep``: the Sec. 3 grid of closed loops (seeing x defocus x gain, each one
    closed loop of loop.iterations) and where it runs."""

    key: ClassVar[str] = "sweep"

    seeing_arcsec: SeeingRange = setting(
        {"start": 0.2, "stop": 1.4, "num": 22},
        "seeing FWHM at 0.5 um [arcsec]: num values from start to stop",
        origin="Sec. 3: 22 values between 0.2 and 1.4 arcsec",
    )
    defocus_m: DefocusRange = setting(
        {"start": 0.1, "stop": 1.8, "step": 0.1},
        "defocus distances of the sweep [m], start .. stop; each must be a bank defocus",
        origin="Sec. 3",
    )
    gain: GainRange = setting(
        {"start": 0.1, "stop": 1.0, "step": 0.1},
        "integrator gains, start .. stop, each in (0, 2]",
        origin="Sec. 3, Table 1",
    )
    scheduler_address: NonEmpty | None = setting(
        None,
        "null: a LocalCluster on 127.0.0.1 with the rule's threads; or the address of a "
        "running dask scheduler, e.g. tls://host:8786 (the DASK_SCHEDULER_ADDRESS "
        "environment variable also works; docs/cluster.md)",
    )
    security: TlsFiles | None = setting(
        None,
        "TLS for a tls:// scheduler: {ca_file, cert_file, key_file}, PEM files; null: "
        "dask's own settings (DASK_DISTRIBUTED__COMM__TLS__*), if any",
    )
    split: Literal["none", "seeing"] = setting(
        "none",
        "Snakemake jobs of the sweep: none = one job; seeing = one job per realisation and "
        "seeing value writing a part store, then a merge job (batch clusters); the merged "
        "store is the same bit for bit",
    )
    divergence_ratio: float = setting(
        1.0,
        "a loop is flagged diverged when its residual rms over the last 10 % of iterations "
        "exceeds the open-loop rms times this",
        origin="our criterion (the paper gives none)",
        gt=0,
    )
    abort_ratio: Annotated[float, Field(gt=1)] | None = setting(
        10.0,
        "a loop whose residual rms stays above this times the open-loop rms for 10 "
        "iterations is stopped (diverged, Strehl ~0 from then on); null: never",
        origin="our choice",
    )

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Seeing [arcsec at 0.5 um], defocus [m] and gain values of the sweep."""
        return (
            np.asarray(self.seeing_arcsec, dtype=float),
            np.asarray(self.defocus_m, dtype=float),
            np.asarray(self.gain, dtype=float),
        )

    def check(self, settings: Settings) -> None:
        """Every sweep defocus is a bank entry."""
        bank = settings.bank.defocus_values()
        missing = [v for v in self.defocus_m if not np.any(np.abs(bank - v) < 1e-9)]
        if missing:
            raise _not_allowed(
                "sweep.defocus_m",
                float(missing[0]),
                f"a defocus of the bank (bank.defocus_m gives {bank.tolist()})",
            )

    def check_files(self, settings: Settings, base: Path) -> None:
        """The TLS files exist (a relative path is from the working directory, where
        the client runs, not from ``base``)."""
        if self.security is not None:
            for key in ("ca_file", "cert_file", "key_file"):
                value = getattr(self.security, key)
                path = Path(value).expanduser()
                if not path.is_file():
                    raise ConfigError(
                        f"config key 'sweep.security.{key}': {value!r} is not a file (looked "
                        f"for {path.absolute()}; a relative path is from the working directory)"
                    )
