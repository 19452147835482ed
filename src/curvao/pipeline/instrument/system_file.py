"""A system file for one's own curvature instrument, from its diameter, obstruction,
number of sub-apertures, rings and loop rate (``curvao instrument``).

What the paper's system fixes in pixels and metres is scaled to the instrument:

* **Sampling.** The pupil grid is the coarsest multiple of 8 pixels (from 96) on which
  every sub-aperture keeps its equal share of the pupil area to within 4 % (the
  validation refuses more than 5 %,
  :data:`curvao.config.sections.system.MAX_SUBAPERTURE_AREA_ERROR`);
  the influence-function grid is 237 / 220 of it, as the paper's.
* **Defocus.** The optimum defocus follows Eq. 4, ``l0 = k2 (lambda_I / lambda_S)^(1/5)
  f^2 sqrt(N) / D theta50``, with theta50 of the seeing-limited long exposure
  (:func:`curvao.optics.seeing_limited.kolmogorov_theta50`) and the k2 measured on the
  paper's and three other systems (0.54-0.67; 0.6 is used). The sweep's 12 defocus values,
  a multiple of one step, reach 1.5 times the predicted optimum at the largest seeing;
  the bank holds 30 steps, as the paper's (0.1-3.0 m against a 0.1-1.8 m sweep), and is
  the controller's range.
* **Screens.** Rows for the influence-function grid; columns for the longest loop of the
  Sec. 3 and Sec. 4 stages at the loop rates (:func:`required_screen_columns`), in whole
  256-column cells.
* **Study.** The calibration study of ``config/systems``: 6 seeing values of 0.3-1.3",
  5 gains, 1000-iteration loops, 3 realisations over the whole defocus grid.

The values are a starting point that validates, with a comment on each; a system file
may change any of them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import yaml

from curvao.config.loading import load_config
from curvao.config.sections.system import required_screen_columns, subaperture_area_error
from curvao.optics.pupil import near_square_rings
from curvao.optics.seeing_limited import kolmogorov_theta50
from curvao.pipeline.sweep.fits import eq4_abscissa
from curvao.units import ARCSEC, seeing_to_r0

__all__ = ["K2_TYPICAL", "instrument_config", "instrument_yaml", "predicted_l0"]

K2_TYPICAL = 0.6
"""k2 of Eq. 4 for the grids' scaling: the paper-scale run's 0.58, the quick study's 0.67
and the PUEO-, MACAO- and AO-188-like calibrations' 0.54-0.57 (docs/calibration.md)."""

_STUDY_SEEING = (0.3, 1.3, 6)
_AREA_MARGIN = 0.04


def predicted_l0(cfg: dict, seeing_arcsec: float, k2: float = K2_TYPICAL) -> float:
    """Eq. 4's optimum defocus [m] of a configuration at one seeing [arcsec at 0.5 um],
    with theta50 of the seeing-limited long exposure at the imaging wavelength."""
    tel, wfs = cfg["telescope"], cfg["wfs"]
    lam_i, lam_s = float(cfg["loop"]["science_wavelength_m"]), float(wfs["wavelength_m"])
    d = float(tel["diameter_m"])
    r0 = float(seeing_to_r0(seeing_arcsec, lam_i))
    theta50 = kolmogorov_theta50(lam_i, r0, d, float(tel["obstruction_m"]))
    focal = float(tel["focal_ratio"]) * d
    n_sub = sum(int(k) for k in wfs["rings"])
    return k2 * float(eq4_abscissa(theta50, lam_i, lam_s, focal, n_sub, d))


def _nice_step(value: float) -> float:
    """The smallest of 1, 1.5, 2, 2.5, 3, 4, 5 x 10^k [m] >= ``value``, in whole millimetres."""
    exponent = math.floor(math.log10(value))
    for mantissa in (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 10.0):
        step = mantissa * 10.0**exponent
        if step >= value * (1 - 1e-9):
            return max(round(step, 3), 0.001)
    raise AssertionError("unreachable")


def _pupil_pixels(diameter: float, obstruction: float, rings: Sequence[int]) -> int:
    for pixels in range(96, 1025, 8):
        if subaperture_area_error(diameter, obstruction, pixels, rings) <= _AREA_MARGIN:
            return pixels
    raise ValueError(
        f"no pupil sampling up to 1024 pixels gives rings {list(rings)} equal areas within "
        f"{_AREA_MARGIN:.0%}: give other rings"
    )


def _cells(columns: int) -> int:
    return 256 * math.ceil(columns / 256)


def instrument_config(
    diameter_m: float,
    obstruction_m: float,
    subapertures: int,
    rings: Sequence[int] | None = None,
    rate_hz: float = 1000.0,
) -> dict:
    """The keys of a system file for a curvature instrument, its grids scaled by Eq. 4.

    Parameters
    ----------
    diameter_m, obstruction_m : float
        Telescope and central-obstruction diameters [m].
    subapertures : int
        Number of sub-apertures N (and bimorph electrodes).
    rings : sequence of int, optional
        Sub-apertures per ring, centre outwards, summing to N; by default
        :func:`curvao.optics.pupil.near_square_rings`.
    rate_hz : float
        Loop rate of the Sec. 3 study [Hz] (the Sec. 4 stage keeps the paper's 200 Hz).

    Returns
    -------
    dict
        Only the keys that differ from the defaults, validated once merged onto them.

    Raises
    ------
    ValueError
        For a geometry without a solution (rings that do not sum to N, no sampling).
    curvao.config.ConfigError
        Where the merged configuration does not validate, naming the key.
    """
    d, obs, n = float(diameter_m), float(obstruction_m), int(subapertures)
    if not (d > 0 and 0 <= obs < d and n >= 1 and rate_hz > 0):
        raise ValueError(
            "need diameter_m > 0, 0 <= obstruction_m < diameter_m, subapertures >= 1 and "
            f"rate_hz > 0, got {d}, {obs}, {n}, {rate_hz}"
        )
    rings = near_square_rings(n, obs / 2, d / 2) if rings is None else [int(k) for k in rings]
    if sum(rings) != n or min(rings) < 1:
        raise ValueError(f"rings {rings} must be >= 1 each and sum to subapertures = {n}")
    pixels = _pupil_pixels(d, obs, rings)
    influence = math.ceil(pixels * 237 / 220)
    cfg = load_config(
        {
            "telescope": {"diameter_m": d, "obstruction_m": obs, "pupil_pixels": pixels},
            "wfs": {"rings": rings},
            "dm": {"influence_pixels": influence},
            "loop": {"rate_hz": float(rate_hz)},
        },
        validate=False,
    )
    lo, hi, num = _STUDY_SEEING
    top = predicted_l0(cfg, hi)
    step = _nice_step(1.5 * top / 12)
    rows = 32 * math.ceil(influence / 32)
    iterations = 1000
    sec3 = _cells(max(2048, required_screen_columns(cfg, iterations, rate_hz)))
    longest = max(
        int(spec["steps"]) * int(cfg["adaptive"]["iterations_per_seeing"])
        for spec in cfg["adaptive"]["scenarios"].values()
    )
    sec4 = _cells(required_screen_columns(cfg, longest))
    bank_stop = round(30 * step, 3)
    return {
        "telescope": {"diameter_m": d, "obstruction_m": obs, "pupil_pixels": pixels},
        "dm": {"influence_pixels": influence},
        "wfs": {"rings": rings},
        "atmosphere": {"screen_pixels": [rows, sec3]},
        "loop": {"rate_hz": float(rate_hz), "iterations": iterations},
        "bank": {"defocus_m": {"start": step, "stop": bank_stop, "step": step}},
        "imaging": {"exposure_iterations": 200},
        "sweep": {
            "seeing_arcsec": {"start": lo, "stop": hi, "num": num},
            "defocus_m": {"start": step, "stop": round(12 * step, 3), "step": step},
            "gain": {"start": 0.2, "stop": 1.0, "step": 0.2},
        },
        "realizations": {"count": 3, "sweep_window": 12, "longexposure": 6, "k3": 4, "adaptive": 1},
        "adaptive": {"screen_pixels": [rows, sec4], "controller": {"bounds_m": [step, bank_stop]}},
    }


def instrument_yaml(system: dict, name: str = "my instrument") -> str:
    """A system file of :func:`instrument_config`'s keys, with a comment on each choice."""
    cfg = load_config(system)
    tel, wfs = cfg["telescope"], cfg["wfs"]
    n_sub = sum(wfs["rings"])
    error = subaperture_area_error(
        tel["diameter_m"], tel["obstruction_m"], tel["pupil_pixels"], wfs["rings"]
    )
    seeing = np.linspace(*(cfg["sweep"]["seeing_arcsec"][k] for k in ("start", "stop", "num")))
    l0 = [predicted_l0(cfg, s) for s in (seeing[0], seeing[-1])]
    theta = kolmogorov_theta50(
        cfg["loop"]["science_wavelength_m"],
        float(seeing_to_r0(seeing[-1], cfg["loop"]["science_wavelength_m"])),
        tel["diameter_m"],
        tel["obstruction_m"],
    )
    header = [
        f"# {name}: D = {tel['diameter_m']} m, obstruction {tel['obstruction_m']} m, "
        f"{n_sub} sub-apertures on rings {list(wfs['rings'])}, {cfg['loop']['rate_hz']} Hz.",
        "# Written by `curvao instrument`; merged onto the defaults (`curvao config` prints them):",
        "#   snakemake -n calibration --configfile THIS_FILE     the jobs and the sweep's cost",
        "#   snakemake -j2 calibration --configfile THIS_FILE    k2, k3 and the law l0(seeing)",
        f"# Pupil: {tel['pupil_pixels']} px ({tel['diameter_m'] / tel['pupil_pixels'] * 100:.2f} "
        f"cm), sub-aperture areas within {error:.1%} of equal; influence grid 237/220 of it.",
        f"# Defocus (f/{tel['focal_ratio']} beam): Eq. 4 with k2 = {K2_TYPICAL} predicts "
        f'l0 = {l0[0]:.3f} m at {seeing[0]:g}" and {l0[1]:.3f} m at {seeing[-1]:g}" '
        f'(theta50 {theta / ARCSEC:.2f}");',
        "#   the sweep reaches 1.5 times the latter; the bank (30 steps) is the controller's.",
        "# Screens: rows >= the influence grid, columns for the longest Sec. 3 and 4 loops.",
        "",
    ]
    body = yaml.safe_dump(system, sort_keys=False, default_flow_style=None, width=88)
    return "\n".join(header) + body
