"""The sections of the simulated system: ``telescope``, ``wfs``, ``dm``, ``source`` and
``atmosphere`` (the paper's Table 1); and the screen length a run needs."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal

import numpy as np
from pydantic import Field, StringConstraints, model_validator

from curvao.atmosphere import phase_screens, screen_files
from curvao.config.messages import ConfigError, _not_allowed
from curvao.config.sections.base import Section, existing_file, setting
from curvao.optics.pupil import make_annular_pupil, make_subaperture_map

if TYPE_CHECKING:
    from curvao.config.settings import Settings

__all__ = [
    "MAX_SUBAPERTURE_AREA_ERROR",
    "AtmosphereSettings",
    "MirrorSettings",
    "SensorSettings",
    "SourceSettings",
    "TelescopeSettings",
    "required_screen_columns",
    "screen_columns",
    "subaperture_area_error",
]

MAX_SUBAPERTURE_AREA_ERROR = 0.05
"""Largest relative difference allowed between the pixel area of a sub-aperture inside
the pupil and its equal share of the pupil's area. The curvature sensor's rings are
equal-area by construction; too coarse a pupil sampling breaks that, and the smallest
sub-apertures (thin rings, the sectors next to the obstruction) go first. The paper's
system (220 px, 80 sub-apertures) is within 2.7 %."""

PositiveInt8 = Annotated[int, Field(ge=8)]


# ---------------------------------------------------------------------------------------
# Screens long enough for their runs
# ---------------------------------------------------------------------------------------


def screen_columns(
    pixel_size_m: float, wind_m_s: float, rate_hz: float, influence_pixels: int, iterations: int
) -> int:
    """Screen columns a run of ``iterations`` frames reads without wrapping.

    The pupil window (``influence_pixels`` wide, plus one column for the sub-pixel
    interpolation) starts at column 0 and moves ``wind / (rate dx)`` columns per frame:
    ``floor((iterations - 1) * wind / (rate dx)) + influence_pixels + 1``.
    """
    step = phase_screens.shift_per_frame(float(wind_m_s), float(rate_hz), float(pixel_size_m))
    last = max(int(iterations) - 1, 0) * step
    return math.floor(last) + int(influence_pixels) + 1


def required_screen_columns(cfg: Mapping, iterations: int, rate_hz: float | None = None) -> int:
    """:func:`screen_columns` from a configuration mapping.

    Parameters
    ----------
    cfg : mapping
        Configuration (``telescope``, ``atmosphere.wind_speed_m_s``, ``dm``, ``adaptive``).
    iterations : int
        Frames of the run.
    rate_hz : float, optional
        Loop rate [Hz]; default ``adaptive.rate_hz`` (the Sec. 4 screen). The Sec. 3
        screen runs at ``loop.rate_hz``.
    """
    rate = float(cfg["adaptive"]["rate_hz"] if rate_hz is None else rate_hz)
    dx = float(cfg["telescope"]["diameter_m"]) / int(cfg["telescope"]["pupil_pixels"])
    wind = float(cfg["atmosphere"]["wind_speed_m_s"])
    return screen_columns(dx, wind, rate, int(cfg["dm"]["influence_pixels"]), iterations)


class TelescopeSettings(Section):
    """``telescope``: the primary mirror and its sampling."""

    key: ClassVar[str] = "telescope"

    diameter_m: float = setting(7.9, "pupil diameter D [m]", origin="Table 1", gt=0)
    obstruction_m: float = setting(
        1.0, "central obstruction diameter [m], < diameter_m", origin="Table 1", ge=0
    )
    pupil_pixels: int = setting(
        220, "pixels across D (dx = 3.59 cm for the paper's system)", origin="Table 1", ge=8
    )
    focal_ratio: float = setting(
        60,
        "focal ratio N of the beam the defocus distances are given in; f = N D",
        origin="Sec. 3 (an f/60 beam)",
        gt=0,
    )

    @property
    def pixel_size_m(self) -> float:
        """Pupil pixel size [m]."""
        return self.diameter_m / self.pupil_pixels

    @property
    def focal_length_m(self) -> float:
        """Focal length of the beam the defocus distances are given in [m]."""
        return self.focal_ratio * self.diameter_m

    @model_validator(mode="after")
    def _obstruction_within_pupil(self) -> TelescopeSettings:
        if not self.obstruction_m < self.diameter_m:
            raise _not_allowed(
                "telescope.obstruction_m",
                self.obstruction_m,
                f"< telescope.diameter_m = {self.diameter_m!r}",
            )
        return self


class SensorSettings(Section):
    """``wfs``: the curvature sensor."""

    key: ClassVar[str] = "wfs"

    wavelength_m: float = setting(0.7e-6, "sensing wavelength [m]", origin="Table 1", gt=0, lt=1e-4)
    rings: tuple[Annotated[int, Field(ge=1)], ...] = setting(
        [8, 16, 24, 32],
        "sub-apertures on each ring, centre outwards; equal-area rings",
        origin="our choice (Fig. 1 shows 80 sub-apertures on rings, the counts are not given)",
        min_length=1,
    )
    outer_collection_radius: float = setting(
        1.6,
        "outer edge of the outer ring [pupil radii]: it collects light out to this radius",
        origin="YAO's convention",
        ge=1,
    )
    grid: Annotated[int, Field(ge=16)] | Literal["auto"] = setting(
        "auto",
        "Fresnel grid [px]: an integer, or auto = per defocus the smallest grid on which no "
        "light up to Nyquist wraps into the collection disc, a multiple of 16 with factors "
        "2, 3, 5 (light bound outside the disc is rolled off first; "
        "curvao.wfs.fresnel.fresnel_grid_size): 640 px at l = 0.1 and 0.2 m, 400 at 0.6, "
        "384 from 0.7 m on the paper's system",
        origin="our choice",
    )
    field_stop_arcsec: float = setting(
        4.0,
        "side of the sky area each sub-aperture sees, for the sky background [arcsec]",
        origin="our choice (not in the paper)",
        gt=0,
    )

    @property
    def n_subapertures(self) -> int:
        """Number of sub-apertures (= actuators)."""
        return int(sum(self.rings))

    def check(self, settings: Settings) -> None:
        """The Fresnel grid holds the outer ring; the pupil sampling keeps the rings'
        equal areas (:data:`MAX_SUBAPERTURE_AREA_ERROR`)."""
        tel = settings.telescope
        if self.grid != "auto":
            needed = self.outer_collection_radius * tel.pupil_pixels
            if self.grid < needed:
                raise _not_allowed(
                    "wfs.grid",
                    self.grid,
                    "'auto' or an integer >= wfs.outer_collection_radius * "
                    f"telescope.pupil_pixels = {needed:g}, so that the outer ring fits on "
                    "the Fresnel grid",
                )
        _check_subaperture_sampling(tel, self.rings)


class MirrorSettings(Section):
    """``dm``: the bimorph mirror."""

    key: ClassVar[str] = "dm"

    influence_pixels: int = setting(
        237,
        "side of the grid the influence functions are stored on [px], >= telescope.pupil_pixels",
        origin="Table 1",
        ge=8,
    )
    outer_radius: float = setting(
        1.6,
        "outer edge of the outer electrode ring [pupil radii]; the rim is held at w = 0",
        origin="YAO's convention",
        ge=1,
    )
    min_curvature_radius_m: float = setting(
        13.0,
        "minimal curvature radius of the mirror [m]; bounds the voltages (curvao.optics.bimorph)",
        origin="Table 1",
        gt=0,
    )
    laplacian_per_volt: float = setting(
        1.0e-3,
        "surface Laplacian per volt [1/m/V]; sets the volt scale only",
        origin="our choice",
        gt=0,
    )

    def check(self, settings: Settings) -> None:
        """The influence-function grid holds the pupil."""
        pupil = settings.telescope.pupil_pixels
        if self.influence_pixels < pupil:
            raise _not_allowed(
                "dm.influence_pixels",
                self.influence_pixels,
                f">= telescope.pupil_pixels = {pupil!r}",
            )


class SourceSettings(Section):
    """``source``: the guide star, the sky and the photon budget."""

    key: ClassVar[str] = "source"

    magnitude: float = setting(5.0, "guide-star magnitude", origin="Table 1", ge=-5, le=30)
    sky_magnitude: float = setting(
        20.0, "sky surface brightness [mag per arcsec^2]", origin="Table 1", ge=-5, le=30
    )
    zero_point: float = setting(
        1.0e13,
        "photon rate of a magnitude-0 source [photons s^-1 per m^2, or per aperture]; "
        "write 1.0e+13 (YAML reads 1.0e13 as text)",
        origin="Table 1",
        gt=0,
    )
    zero_point_per: Literal["m2", "aperture"] = setting(
        "m2",
        "m2: the zero point is per m^2 of pupil (Table 1); aperture: per telescope aperture (YAO)",
        origin="Table 1",
    )
    throughput: float = setting(
        0.25, "atmospheric and instrumental throughput", origin="Table 1", gt=0, le=1
    )
    photon_noise: bool = setting(True, "Poisson noise on both defocused images")


class AtmosphereSettings(Section):
    """``atmosphere``: the turbulent layer and the Sec. 3 phase screen."""

    key: ClassVar[str] = "atmosphere"

    wind_speed_m_s: float = setting(2.0, "layer speed [m/s]", origin="Table 1", ge=0)
    layer_height_m: float = setting(
        100.0,
        "layer altitude [m] (one on-axis layer: no effect on the loop)",
        origin="Table 1",
        ge=0,
    )
    outer_scale_m: Annotated[float, Field(gt=0)] | None = setting(
        None, "outer scale L0 [m]; null: infinite", origin="Table 1"
    )
    screen_pixels: tuple[PositiveInt8, PositiveInt8] = setting(
        [256, 2048],
        "the Sec. 3 phase screen as [rows, columns] [px]; the wind blows along the columns",
        origin="Table 1 (Sec. 3): 2048 x 256",
    )
    subharmonics: int = setting(
        3,
        "levels of subharmonics added to the FFT screen (its tip-tilt power)",
        origin="our choice",
        ge=0,
        le=6,
    )
    screen_file: Annotated[str, StringConstraints(pattern=r"\.npy$")] | None = setting(
        None,
        "a .npy phase screen [rad for r0 = 1 px] replacing the generated one; null: none",
    )

    def check(self, settings: Settings) -> None:
        """The screen is at least as wide as the influence-function grid, and a generated
        one long enough for the Sec. 3 loop (a screen file's length is checked with its
        contents, :meth:`check_files`)."""
        n_if = settings.dm.influence_pixels
        for index, size in enumerate(self.screen_pixels):
            if size < n_if:
                raise _not_allowed(
                    f"atmosphere.screen_pixels[{index}]", size, f">= dm.influence_pixels = {n_if!r}"
                )
        if self.screen_file is None:
            needed, why = self._sec3_columns(settings)
            cols = self.screen_pixels[1]
            if cols < needed:
                raise _not_allowed("atmosphere.screen_pixels[1]", cols, f">= {needed}: {why}")

    def check_files(self, settings: Settings, base: Path) -> None:
        """The screen file: its ``.npy`` header, its values (real, finite) and its length
        for the Sec. 3 loop."""
        if self.screen_file is None:
            return
        path = existing_file("atmosphere.screen_file", self.screen_file, base)
        try:
            shape = screen_files.screen_file_shape(path, self.screen_pixels)
            screen_files.load_screen(path, self.screen_pixels)  # the data too: NaN, infinities
        except (ValueError, OSError) as err:
            raise ConfigError(f"config key 'atmosphere.screen_file': {err}") from None
        needed, why = self._sec3_columns(settings)
        if shape[1] < needed:
            raise _not_allowed(
                "atmosphere.screen_file",
                self.screen_file,
                f"a screen of >= {needed} columns (this one has shape {shape}): {why}",
            )

    def _sec3_columns(self, settings: Settings) -> tuple[int, str]:
        """Columns the Sec. 3 loop reads, and why."""
        loop, n_if = settings.loop, settings.dm.influence_pixels
        needed = screen_columns(
            settings.telescope.pixel_size_m,
            self.wind_speed_m_s,
            loop.rate_hz,
            n_if,
            loop.iterations,
        )
        why = (
            f"the pupil window (dm.influence_pixels = {n_if} px, plus 1 for the interpolation) "
            f"moves {needed - n_if - 1} px in loop.iterations = {loop.iterations} frames at "
            f"loop.rate_hz = {loop.rate_hz!r} Hz and atmosphere.wind_speed_m_s = "
            f"{self.wind_speed_m_s!r}, and a screen that wraps jumps by its subharmonic tilt"
        )
        return needed, why


def subaperture_area_error(
    diameter_m: float, obstruction_m: float, pupil_pixels: int, rings
) -> float:
    """Largest relative difference between a sub-aperture's pixel area inside the
    pupil and its equal share, ``pi (R^2 - r^2) / N``, on a pupil of ``pupil_pixels``
    across (the sampling of :func:`curvao.system.make_system_dataset`)."""
    dx = diameter_m / pupil_pixels
    n = int(pupil_pixels) + 4
    r_in, r_out = obstruction_m / 2, diameter_m / 2
    pupil = make_annular_pupil(n, dx, diameter_m, obstruction_m)
    labels = make_subaperture_map(n, dx, [int(k) for k in rings], r_in, r_out, 0.0, r_out)
    n_sub = int(sum(int(k) for k in rings))
    area = np.bincount(labels[pupil], minlength=n_sub)[:n_sub] * dx**2
    share = np.pi * (r_out**2 - r_in**2) / n_sub
    return float(np.max(np.abs(area / share - 1)))


def _check_subaperture_sampling(tel: TelescopeSettings, rings) -> None:
    """Refuse a pupil sampling too coarse for the sub-apertures' equal areas
    (:data:`MAX_SUBAPERTURE_AREA_ERROR`), naming a sampling that would do."""
    args = (tel.diameter_m, tel.obstruction_m)
    error = subaperture_area_error(*args, tel.pupil_pixels, rings)
    if error <= MAX_SUBAPERTURE_AREA_ERROR:
        return
    hint = ""
    start = tel.pupil_pixels
    for candidate in range(start + 8 - start % 8, 4 * start + 9, 8):
        if subaperture_area_error(*args, candidate, rings) <= MAX_SUBAPERTURE_AREA_ERROR:
            hint = f"; e.g. {candidate} pixels do"
            break
    raise _not_allowed(
        "telescope.pupil_pixels",
        tel.pupil_pixels,
        f"a sampling on which every sub-aperture of wfs.rings = {list(rings)} keeps its "
        f"equal share of the pupil area to within {MAX_SUBAPERTURE_AREA_ERROR:.0%} (one is "
        f"off by {error:.1%}{hint})",
    )
