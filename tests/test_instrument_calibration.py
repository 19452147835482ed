"""Calibrating other instruments: ring layouts, the pupil-sampling refusal, the example
systems of config/systems/, and the calibration store, table and summary."""

from __future__ import annotations

import copy
import io
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from curvao.config import ConfigError, load_config, parse_settings, validate_config
from curvao.config.sections.system import MAX_SUBAPERTURE_AREA_ERROR, subaperture_area_error
from curvao.optics.pupil import near_square_rings, ring_radii
from curvao.pipeline.instrument import summary as IC
from curvao.system import fresnel_grids

REPO = Path(__file__).resolve().parents[1]
DEFAULT = REPO / "config" / "config.yaml"
SYSTEMS = sorted((REPO / "config" / "systems").glob("*.yaml"))


# ---------------------------------------------------------------------------------------
# ring layouts
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("n", "r_in", "r_out", "want"),
    [(80, 0.5, 3.95, [8, 16, 24, 32]), (12, 0.5, 3.95, [4, 8]), (60, 0.558, 4.1, [6, 12, 18, 24])],
)
def test_near_square_rings_give_the_known_layouts(n, r_in, r_out, want):
    """The paper's 80 (and the test system's 12) sub-apertures come out as configured."""
    assert near_square_rings(n, r_in, r_out) == want


@pytest.mark.parametrize("n", [1, 3, 7, 19, 36, 60, 85, 120, 188, 200])
@pytest.mark.parametrize("obstruction", [0.0, 0.14, 0.3])
def test_near_square_rings_are_near_square_and_add_up(n, obstruction):
    rings = near_square_rings(n, obstruction, 1.0)
    assert sum(rings) == n and min(rings) >= 1
    radii = ring_radii(rings, obstruction, 1.0)
    for k, count in enumerate(rings):
        width = radii[k + 1] - radii[k]
        arc = np.pi * (radii[k + 1] + radii[k]) / count  # sector arc at mid radius
        if count > 2 and not (k == 0 and obstruction == 0):  # a central disc has no arc
            assert 0.5 < arc / width < 2.0, (rings, k, arc / width)


def test_near_square_rings_refuses_bad_input():
    with pytest.raises(ValueError, match="n_subapertures"):
        near_square_rings(0, 0.1, 1.0)
    with pytest.raises(ValueError, match="r_inner"):
        near_square_rings(10, 1.0, 1.0)


# ---------------------------------------------------------------------------------------
# pupil sampling
# ---------------------------------------------------------------------------------------


def test_subaperture_area_error_falls_with_the_sampling():
    """The pixel areas converge to the equal shares as the pupil sampling grows."""
    errors = [subaperture_area_error(7.9, 1.0, n, [8, 16, 24, 32]) for n in (32, 64, 220, 880)]
    assert errors[0] > 0.2 and errors[-1] < 0.01
    assert errors[0] > errors[1] > errors[2] > errors[3]
    assert errors[2] <= 0.027  # the paper's sampling


def test_coarse_pupil_is_refused_naming_the_key_and_a_sampling_that_does():
    cfg = copy.deepcopy(load_config(DEFAULT))
    cfg["telescope"]["pupil_pixels"] = 64
    cfg["dm"]["influence_pixels"] = 70
    with pytest.raises(ConfigError) as info:
        validate_config(cfg)
    message = str(info.value)
    assert "'telescope.pupil_pixels': 64" in message and "5%" in message
    suggested = int(message.split("e.g. ")[1].split(" pixels")[0])
    error = subaperture_area_error(7.9, 1.0, suggested, [8, 16, 24, 32])
    assert error <= MAX_SUBAPERTURE_AREA_ERROR


# ---------------------------------------------------------------------------------------
# example systems
# ---------------------------------------------------------------------------------------


def test_the_example_systems_are_there():
    assert {p.stem for p in SYSTEMS} >= {"pueo", "macao", "ao188"}


@pytest.mark.parametrize("path", SYSTEMS, ids=[p.stem for p in SYSTEMS])
def test_example_system_validates_and_is_sampled_faithfully(path):
    settings = parse_settings(load_config(DEFAULT, path), validate=False)
    tel, wfs = settings.telescope, settings.wfs
    published = {"pueo": (3.6, 19), "macao": (8.2, 60), "ao188": (8.2, 188)}
    if path.stem in published:
        assert (tel.diameter_m, wfs.n_subapertures) == published[path.stem]
    error = subaperture_area_error(tel.diameter_m, tel.obstruction_m, tel.pupil_pixels, wfs.rings)
    assert error <= MAX_SUBAPERTURE_AREA_ERROR
    grids = fresnel_grids(settings)
    # every Fresnel grid holds the outer ring's collection disc (the grid rule's minimum)
    assert min(grids.values()) >= wfs.outer_collection_radius * tel.pupil_pixels
    # the sweep's defocus values are in the bank, and the sweep covers the optimum's scale
    # (Eq. 3: l0 grows as f^2 sqrt(N) / D; the paper's 0.85 m per arcsec at D sqrt(N) = 70.7 m)
    scale = 0.85 * tel.diameter_m * np.sqrt(wfs.n_subapertures) / (7.9 * np.sqrt(80))
    seeing, defocus, _ = settings.sweep.axes()
    assert defocus.min() <= 0.7 * scale * seeing.min() and defocus.max() >= scale * seeing.max()
    assert settings.realizations.sweep_window >= defocus.size  # whole grid: best fixed defocus


def _system_config(path):
    """An example system's merged configuration, as a mutable copy."""
    return copy.deepcopy(load_config(DEFAULT, path))


def _refusal(cfg):
    with pytest.raises(ConfigError) as info:
        validate_config(cfg)
    return str(info.value)


@pytest.mark.parametrize("path", SYSTEMS, ids=[p.stem for p in SYSTEMS])
def test_example_system_too_coarsely_sampled_is_refused(path):
    """The finest sampling below half the system's that leaves sub-apertures unresolved
    is refused before any computation, naming the key, the 5 % limit and a sampling
    that passes."""
    cfg = _system_config(path)
    tel, wfs = cfg["telescope"], cfg["wfs"]

    def error(n):
        return subaperture_area_error(tel["diameter_m"], tel["obstruction_m"], n, wfs["rings"])

    finer = range(tel["pupil_pixels"] // 2, 8, -1)
    coarse = next(n for n in finer if error(n) > MAX_SUBAPERTURE_AREA_ERROR)
    tel["pupil_pixels"] = coarse
    message = _refusal(cfg)
    assert f"'telescope.pupil_pixels': {coarse}" in message and "5%" in message
    suggested = int(message.split("e.g. ")[1].split(" pixels")[0])
    assert error(suggested) <= MAX_SUBAPERTURE_AREA_ERROR


@pytest.mark.parametrize("path", SYSTEMS, ids=[p.stem for p in SYSTEMS])
@pytest.mark.parametrize("stage", ["atmosphere", "adaptive"])
def test_example_system_screen_too_short_is_refused(path, stage):
    """A screen one column shorter than the run reads is refused, naming the key and
    the columns needed; the system's own screen is long enough."""
    from curvao.config.sections.system import required_screen_columns

    cfg = _system_config(path)
    validate_config(copy.deepcopy(cfg))
    if stage == "atmosphere":
        needed = required_screen_columns(cfg, cfg["loop"]["iterations"], cfg["loop"]["rate_hz"])
    else:
        ad = cfg["adaptive"]
        steps = max(s["steps"] for s in ad["scenarios"].values())
        needed = required_screen_columns(cfg, steps * ad["iterations_per_seeing"])
    cols = cfg[stage]["screen_pixels"][1]
    assert cols >= needed
    cfg[stage]["screen_pixels"] = [cfg[stage]["screen_pixels"][0], needed - 1]
    message = _refusal(cfg)
    assert f"'{stage}.screen_pixels[1]': {needed - 1}" in message
    assert str(needed) in message


@pytest.mark.parametrize("path", SYSTEMS, ids=[p.stem for p in SYSTEMS])
def test_example_system_fresnel_grid_too_small_is_refused(path):
    """A fixed Fresnel grid smaller than the outer ring's collection disc is refused."""
    cfg = _system_config(path)
    disc = cfg["wfs"]["outer_collection_radius"] * cfg["telescope"]["pupil_pixels"]
    cfg["wfs"]["grid"] = int(np.ceil(disc)) - 1
    message = _refusal(cfg)
    assert f"'wfs.grid': {int(np.ceil(disc)) - 1}" in message and f"{disc:g}" in message


# ---------------------------------------------------------------------------------------
# the calibration store
# ---------------------------------------------------------------------------------------


def _stores(done_everywhere: bool = True):
    """Synthetic sweep, fits and k3 stores with a known optimum and known fixed-defocus
    Strehl: Strehl = 0.8 - (defocus - 0.5 seeing)^2 - 0.1 (gain - 0.6)^2."""
    seeing = np.array([0.4, 0.8, 1.2])
    defocus = np.array([0.2, 0.4, 0.6])
    gain = np.array([0.3, 0.6])
    reals = np.array([0, 1])
    s, d, g = np.meshgrid(seeing, defocus, gain, indexing="ij")
    strehl = 0.8 - (d - 0.5 * s) ** 2 - 0.1 * (g - 0.6) ** 2
    strehl = np.stack([strehl, strehl - 0.01])
    done = np.ones((2, 3, 3), bool)
    if not done_everywhere:
        done[1, 2, 0] = False  # realisation 1 lacks (1.2", 0.2 m)
        strehl[1, 2, 0] = np.nan
    sweep = xr.Dataset(
        {
            "strehl": (("realization", "seeing", "defocus", "gain"), strehl),
            "done": (("realization", "seeing", "defocus"), done),
        },
        coords={"realization": reals, "seeing": seeing, "defocus": defocus, "gain": gain},
    )
    rs = ("realization", "seeing")
    l0 = np.array([[0.2, 0.4, 0.6], [0.2, 0.4, 0.6]])
    fits = xr.Dataset(
        {
            "l0": (rs, l0),
            "g0": (rs, np.full((2, 3), 0.6)),
            "theta50": (rs, np.array([[0.4, 0.8, 1.2], [0.42, 0.82, 1.22]])),
            "eq4_abscissa": (rs, np.array([[0.3, 0.6, 0.9], [0.32, 0.62, 0.92]])),
            "strehl_optimum": (rs, np.array([[0.8, 0.8, 0.8], [0.79, 0.79, 0.79]])),
            "strehl_eq4": (rs, np.array([[0.8, 0.8, 0.8], [0.79, 0.79, 0.79]])),
            "k2": ((), 0.66),
            "k2_uncertainty": ((), 0.02),
            "k2_spread": ((), 0.03),
        },
        coords={"realization": reals, "seeing": seeing},
    )
    k3 = xr.Dataset({"k3": ((), 1.2), "k3_uncertainty": ((), 0.1), "k3_spread": ((), 0.05)})
    return sweep, fits, k3


@pytest.fixture(scope="module")
def settings():
    return parse_settings(load_config(DEFAULT), validate=False)


def test_fixed_defocus_strehl_is_the_seeing_mean_of_the_best_gain():
    sweep, _, _ = _stores()
    fixed = IC.fixed_defocus_strehl(sweep)
    seeing, defocus = sweep["seeing"].values, sweep["defocus"].values
    want = np.array([[np.mean(0.8 - (d - 0.5 * seeing) ** 2) for d in defocus]])
    np.testing.assert_allclose(fixed, np.concatenate([want, want - 0.01]), atol=1e-12)
    sweep, _, _ = _stores(done_everywhere=False)
    fixed = IC.fixed_defocus_strehl(sweep)
    assert np.isnan(fixed[1, 0]) and np.isfinite(fixed[0]).all() and np.isfinite(fixed[1, 1:]).all()


def test_calibration_dataset_gathers_the_law_and_its_gain(settings):
    sweep, fits, k3 = _stores()
    ds = IC.make_calibration_dataset(sweep, fits, k3, settings)
    np.testing.assert_allclose(ds["l0_eq4"].values, 0.66 * np.array([0.31, 0.61, 0.91]))
    bank = settings.bank.defocus_values()
    for value, snapped in zip(ds["l0_eq4"].values, ds["l0_bank"].values, strict=True):
        assert snapped == bank[np.argmin(np.abs(bank - value))]
    np.testing.assert_allclose(ds["l0_optimum"].values, [0.2, 0.4, 0.6])
    np.testing.assert_allclose(ds["l0_optimum_spread"].values, 0.0)
    np.testing.assert_allclose(ds["strehl_optimum_spread"].values, np.std([0.8, 0.79], ddof=1))
    fixed = IC.fixed_defocus_strehl(sweep).max(axis=1)
    np.testing.assert_allclose(ds["strehl_gained"].values, [0.8, 0.79] - fixed)
    assert ds["best_fixed_defocus"].values.tolist() == [0.4, 0.4]
    np.testing.assert_allclose(float(ds["strehl_gained_mean"]), np.mean([0.8, 0.79] - fixed))
    for key in ("k2", "k2_uncertainty", "k2_spread"):
        assert float(ds[key]) == float(fits[key])
    for key in ("k3", "k3_uncertainty", "k3_spread"):
        assert float(ds[key]) == float(k3[key])
    assert ds.attrs["realizations_with_whole_grid"] == 2
    for name, var in {**ds.data_vars, **ds.coords}.items():
        assert "units" in var.attrs and "long_name" in var.attrs, name


def test_a_realisation_without_the_whole_grid_gives_no_gain(settings):
    ds = IC.make_calibration_dataset(*_stores(done_everywhere=False), settings)
    assert np.isfinite(ds["strehl_gained"].values[0]) and np.isnan(ds["strehl_gained"].values[1])
    assert ds.attrs["realizations_with_whole_grid"] == 1
    assert "1 realisations whose sweep" in IC.summary_markdown(ds)


def test_csv_table_reads_back(settings):
    ds = IC.make_calibration_dataset(*_stores(), settings)
    text = IC.l0_table_csv(ds)
    body = "".join(line for line in text.splitlines(True) if not line.startswith("#"))
    table = np.genfromtxt(io.StringIO(body), delimiter=",", names=True)
    assert table.dtype.names == tuple(name for name, _ in IC.CSV_COLUMNS)
    np.testing.assert_allclose(table["seeing_arcsec"], ds["seeing"].values)
    np.testing.assert_allclose(table["l0_eq4_m"], ds["l0_eq4"].values, rtol=1e-5)
    np.testing.assert_allclose(table["strehl_optimum"], ds["strehl_optimum"].values, rtol=1e-5)
    assert "# k2 = 0.6600 +- 0.0200" in text


def test_mismatched_seeing_is_refused(settings):
    sweep, fits, k3 = _stores()
    with pytest.raises(ValueError, match="different seeing"):
        IC.make_calibration_dataset(sweep.assign_coords(seeing=[0.5, 0.8, 1.2]), fits, k3, settings)


# ---------------------------------------------------------------------------------------
# the Fresnel grid rule and the escape roll-off on other systems
# ---------------------------------------------------------------------------------------


def _sensor(settings, defocus, **kw):
    from curvao.optics.pupil import make_annular_pupil
    from curvao.wfs.curvature import make_curvature_sensor

    tel, wfs = settings.telescope, settings.wfs
    pupil = make_annular_pupil(
        settings.dm.influence_pixels, tel.pixel_size_m, tel.diameter_m, tel.obstruction_m
    )
    sensor = make_curvature_sensor(
        pupil, tel.pixel_size_m, wfs.wavelength_m, tel.focal_length_m, defocus, wfs.rings,
        tel.obstruction_m / 2, tel.diameter_m / 2, wfs.outer_collection_radius, **kw,
    )  # fmt: skip
    return pupil, sensor


@pytest.mark.parametrize("system", ["pueo", "macao"])
def test_automatic_grid_is_converged_on_other_systems(system):
    """As tests/test_wfs.py for the paper's system: at 1.4" the automatic grid (with the
    escape roll-off) agrees with a 1.5x larger grid without it, at the smallest, a middle
    and the largest defocus of the system's sweep."""
    from curvao.atmosphere.phase_screens import make_phase_screen, phase_scale
    from curvao.units import seeing_to_r0

    settings = parse_settings(load_config(DEFAULT, REPO / "config" / "systems" / f"{system}.yaml"))
    _, defocus, _ = settings.sweep.axes()
    n_if, dx = settings.dm.influence_pixels, settings.telescope.pixel_size_m
    screen = make_phase_screen((n_if, 2 * n_if), np.random.default_rng(3), subharmonics=3)
    r0 = seeing_to_r0(1.4, settings.wfs.wavelength_m)
    for value in (defocus[0], defocus[defocus.size // 2], defocus[-1]):
        pupil, auto = _sensor(settings, float(value))
        phase = (screen[:, :n_if] * phase_scale(r0, dx))[pupil]
        _, bare = _sensor(settings, float(value), taper=None)
        _, ref = _sensor(settings, float(value), grid=int(1.5 * bare.n), taper=None)
        err = np.linalg.norm(auto.signal(phase) - ref.signal(phase)) / np.linalg.norm(
            ref.signal(phase)
        )
        assert err < 2e-3, (system, value, auto.n, ref.n, err)


def test_roll_off_is_dropped_where_it_would_blur_a_sub_aperture():
    from curvao.optics.pupil import smallest_subaperture
    from curvao.wfs.fresnel import ESCAPE_RESOLUTION, fresnel_distance, sensor_escape_taper

    # the paper's smallest sub-aperture: the 32 sectors of the outer ring, at mid radius
    r3 = np.sqrt(0.5**2 + (3.95**2 - 0.5**2) * 48 / 80)
    paper = smallest_subaperture([8, 16, 24, 32], 0.5, 3.95)
    assert paper == pytest.approx(np.pi * (r3 + 3.95) / 32)
    # PUEO's central annulus
    r1 = np.sqrt(0.55**2 + (1.8**2 - 0.55**2) / 19)
    assert smallest_subaperture([1, 6, 12], 0.55, 1.8) == pytest.approx(r1 - 0.55)
    lam, d0 = 0.7e-6, 2.6 * 3.95
    for defocus, kept in ((0.1, True), (0.01, False)):
        z = fresnel_distance(474.0, defocus)
        roll_off = sensor_escape_taper(lam, z, 3.95, 1.6 * 3.95, subaperture_m=paper)
        assert (roll_off is not None) == kept
        assert (d0 / (lam * z) * paper >= ESCAPE_RESOLUTION) == kept
    assert sensor_escape_taper(lam, fresnel_distance(474.0, 0.01), 3.95, 6.32) is not None


def test_the_paper_systems_grids_keep_the_roll_off():
    """On the paper's system every defocus keeps its roll-off grid (docs/physics.md)."""
    settings = parse_settings(load_config(DEFAULT), validate=False)
    want = {0.1: 640, 0.2: 640, 0.3: 512, 0.4: 480, 0.5: 432, 0.6: 400}
    grids = fresnel_grids(settings)
    assert {d: n for d, n in grids.items() if d < 0.7} == want
    assert {n for d, n in grids.items() if d >= 0.7} == {384}


def test_an_optimum_on_the_grid_edge_is_named_in_the_summary(settings):
    sweep, fits, k3 = _stores()
    edge = np.zeros((2, 3), bool)
    edge[:, 2] = True  # l0 = 0.6 m at 1.2": the last defocus of the grid, in both
    fits["at_grid_edge"] = (("realization", "seeing"), edge)
    ds = IC.make_calibration_dataset(sweep, fits, k3, settings)
    assert ds["l0_at_grid_edge"].values.tolist() == [0, 0, 2]
    text = IC.summary_markdown(ds)
    assert "on the edge of the defocus grid" in text and '1.20" (2 of 2)' in text
    fits = fits.drop_vars("at_grid_edge")
    assert "edge" not in IC.summary_markdown(IC.make_calibration_dataset(sweep, fits, k3, settings))
