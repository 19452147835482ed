"""Checks of the Sec. 4 configuration (``adaptive``, ``magnitude_scan``) and the screen
length a run of a given length needs.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping

import numpy as np

from curvao.atmosphere import phase_screens
from curvao.config.axes import defocus_values
from curvao.config.messages import ConfigError, _below, _not_allowed

__all__ = [
    "check_adaptive_config",
    "required_screen_columns",
]


# ---------------------------------------------------------------------------------------
# Screens long enough for their runs
# ---------------------------------------------------------------------------------------


def required_screen_columns(cfg: Mapping, iterations: int, rate_hz: float | None = None) -> int:
    """Screen columns a run of ``iterations`` frames reads without wrapping.

    The pupil window (``dm.influence_pixels`` wide, plus one column for the sub-pixel
    interpolation) starts at column 0 and moves ``wind / (rate dx)`` columns per frame.

    Parameters
    ----------
    cfg : mapping
        Configuration.
    iterations : int
        Frames of the run.
    rate_hz : float, optional
        Loop rate [Hz]; default ``adaptive.rate_hz`` (the Sec. 4 screen). The Sec. 3
        screen runs at ``loop.rate_hz``.

    Returns
    -------
    int
        ``floor((iterations - 1) * wind / (rate dx)) + dm.influence_pixels + 1``.
    """
    rate = float(cfg["adaptive"]["rate_hz"] if rate_hz is None else rate_hz)
    dx = float(cfg["telescope"]["diameter_m"]) / int(cfg["telescope"]["pupil_pixels"])
    step = phase_screens.shift_per_frame(float(cfg["atmosphere"]["wind_speed_m_s"]), rate, dx)
    last = max(int(iterations) - 1, 0) * step
    return math.floor(last) + int(cfg["dm"]["influence_pixels"]) + 1


def _check_sec3_screen(cfg: Mapping, file_shape: tuple[int, int] | None) -> None:
    """The Sec. 3 screen (generated, or the screen file's) must hold the whole loop."""
    loop, wind = cfg["loop"], cfg["atmosphere"]["wind_speed_m_s"]
    needed = required_screen_columns(cfg, loop["iterations"], loop["rate_hz"])
    n_if = cfg["dm"]["influence_pixels"]
    why = (
        f"the pupil window (dm.influence_pixels = {n_if} px, plus 1 for the interpolation) "
        f"moves {needed - n_if - 1} px in loop.iterations = {loop['iterations']} frames at "
        f"loop.rate_hz = {loop['rate_hz']!r} Hz and atmosphere.wind_speed_m_s = {wind!r}, "
        "and a screen that wraps jumps by its subharmonic tilt"
    )
    if file_shape is None:
        cols = cfg["atmosphere"]["screen_pixels"][1]
        if cols < needed:
            raise _not_allowed("atmosphere.screen_pixels[1]", cols, f">= {needed}: {why}")
    elif file_shape[1] < needed:
        raise _not_allowed(
            "atmosphere.screen_file",
            cfg["atmosphere"]["screen_file"],
            f"a screen of >= {needed} columns (this one has shape {file_shape}): {why}",
        )


# ---------------------------------------------------------------------------------------
# The adaptive (Sec. 4) section
# ---------------------------------------------------------------------------------------

_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
_KIND_KEYS: dict[str, tuple[str, ...]] = {
    "rising": ("start_arcsec", "stop_arcsec"),
    "random": ("low_arcsec", "high_arcsec", "seed_offset"),
    "file": ("path", "format", "mode"),
}


def _check_scenario(key: str, spec: Mapping) -> None:
    """Name, sequence keys and bounds of one scenario."""
    name = key.rsplit(".", 1)[1]
    if not _NAME.fullmatch(name):
        raise ConfigError(
            f"config key '{key}': scenario name {name!r} is not allowed (must start with a "
            "letter and hold only letters, digits, '_' and '-')"
        )
    kind = spec["sequence"]
    for k in (k for keys in _KIND_KEYS.values() for k in keys if k not in _KIND_KEYS[kind]):
        if k in spec:
            raise ConfigError(
                f"config key '{key}.{k}': not used by sequence {kind!r} (its keys: "
                f"{', '.join(_KIND_KEYS[kind])}); remove it"
            )
    if kind == "random" and spec["low_arcsec"] > spec["high_arcsec"]:
        raise _not_allowed(
            f"{key}.low_arcsec",
            spec["low_arcsec"],
            f"<= {key}.high_arcsec = {spec['high_arcsec']!r}",
        )


def _check_sec4_runs(cfg: Mapping, shortest: int, shortest_key: str) -> None:
    """The loop's delay and discard against the k3 loops and the shortest scenario run."""
    loop, ad = cfg["loop"], cfg["adaptive"]
    ctl, k3 = ad["controller"], ad["k3"]
    delay, discard = loop["delay_frames"], loop["discard_iterations"]
    k3_kept = "adaptive.k3.iterations - adaptive.k3.start"
    k3_why = ", the iterations whose mirror variance the k3 fit uses"
    _below("loop.delay_frames", delay, k3_kept, k3["iterations"] - k3["start"], k3_why)
    _below("loop.discard_iterations", discard, "adaptive.k3.iterations", k3["iterations"])
    run = f"{shortest_key}.steps * adaptive.iterations_per_seeing"
    _below("loop.discard_iterations", discard, run, shortest, ", the shortest run")
    _below("loop.delay_frames", delay, f"{run} - loop.discard_iterations", shortest - discard)
    never = ": the controller would never act in that run"
    _below("adaptive.controller.start", ctl["start"], run, shortest, never)
    one_step = ", so that the variance estimate can see a single seeing step"
    ips, ips_key = ad["iterations_per_seeing"], "adaptive.iterations_per_seeing"
    _below("adaptive.controller.window", ctl["window"], ips_key, ips, one_step, strict=False)


def check_adaptive_config(cfg: Mapping) -> None:
    """Cross-checks of the ``adaptive`` section (the schema has checked each key alone).

    Scenario names; no key of another sequence kind; ``low <= high``; the controller
    and k3 windows within their starts; ``k3.start < k3.iterations``; bounds increasing
    and holding a bank defocus; a screen long enough for the longest scenario and for
    the k3 loops; at most one scenario per paper figure; the read-out delay and the
    discarded iterations shorter than the k3 loops and the shortest scenario run, which
    the controller must act in; the controller window within one seeing step.
    Recorded seeing files are read by :func:`validate_config`.

    Raises
    ------
    ConfigError
        Naming the dotted key, its value and what is allowed.
    """
    ad = cfg["adaptive"]
    ctl, k3 = ad["controller"], ad["k3"]
    window = "adaptive.controller.window"
    _below(window, ctl["window"], "adaptive.controller.start", ctl["start"], strict=False)
    _below("adaptive.k3.window", k3["window"], "adaptive.k3.start", k3["start"], strict=False)
    _below("adaptive.k3.start", k3["start"], "adaptive.k3.iterations", k3["iterations"])
    lo, hi = (float(v) for v in ctl["bounds_m"])
    if lo >= hi:
        raise _not_allowed(
            "adaptive.controller.bounds_m", list(ctl["bounds_m"]), "[low, high] with low < high"
        )
    bank = defocus_values(cfg)
    if not np.any((bank >= lo - 1e-9) & (bank <= hi + 1e-9)):
        raise _not_allowed(
            "adaptive.controller.bounds_m",
            list(ctl["bounds_m"]),
            f"a range holding a bank defocus (bank.defocus_m gives {bank.tolist()})",
        )
    rows, cols = (int(v) for v in ad["screen_pixels"])
    n_if = int(cfg["dm"]["influence_pixels"])
    if rows < n_if:
        raise _not_allowed("adaptive.screen_pixels[0]", rows, f">= dm.influence_pixels = {n_if}")
    figures: dict[int, str] = {}
    longest = int(k3["iterations"])
    shortest, shortest_key = math.inf, ""
    for name, spec in ad["scenarios"].items():
        key = f"adaptive.scenarios.{name}"
        _check_scenario(key, spec)
        fig = spec["figure"]
        if fig is not None:
            if fig in figures:
                raise _not_allowed(
                    f"{key}.figure", fig, f"another figure than scenario {figures[fig]!r} draws"
                )
            figures[fig] = str(name)
        length = int(spec["steps"]) * int(ad["iterations_per_seeing"])
        longest = max(longest, length)
        if length < shortest:
            shortest, shortest_key = length, key
    needed = required_screen_columns(cfg, longest)
    if cols < needed:
        raise _not_allowed(
            "adaptive.screen_pixels[1]",
            cols,
            f">= {needed}: the longest run ({longest} iterations at {ad['rate_hz']!r} Hz) moves "
            "the pupil window that far, and the screen does not wrap smoothly",
        )
    _check_sec4_runs(cfg, int(shortest), shortest_key)
