"""Sec. 4 building blocks: phase from voltages, windows, Eq. 5, snapping, controller schedule."""

from __future__ import annotations

import numpy as np
import pytest

from curvao.control.defocus_control import (
    DefocusController,
    eq5_abscissa,
    mirror_phase,
    phase_variance,
    snap,
    variance_form,
    windowed_mean,
)
from paper_system import paper_config, paper_system


def test_uniform_voltage_phase_variance_matches_the_paraboloid():
    """phi = 2 k I V for V uniform is 2 k c (r^2 - R_rim^2) / 4: its variance over the annulus
    is (k c / 2)^2 Var(r^2), with Var(r^2) from the moments of a uniform annulus."""
    cfg = paper_config()
    system = paper_system()
    volts = np.full(system.n_act, 3.0)
    var = float(phase_variance(mirror_phase(volts, system.phase_per_volt())))
    k = 2 * np.pi / system.sensing_wavelength
    c = 3.0 * float(cfg["dm"]["laplacian_per_volt"])
    ro, ri = cfg["telescope"]["diameter_m"] / 2, cfg["telescope"]["obstruction_m"] / 2
    m2 = (ro**2 + ri**2) / 2
    m4 = (ro**4 + ro**2 * ri**2 + ri**4) / 3
    expected = (k * c / 2) ** 2 * (m4 - m2**2)
    assert var == pytest.approx(expected, rel=0.01)  # pixelised annulus: ~0.1 % measured


def test_variance_forms_are_the_two_definitions_of_the_mirror_phase_variance():
    """V^T Q V against the phase itself: "pupil" is np.var over the pupil pixels; "grid"
    is the paper's sum of phi^2 over the M x M influence-function grid divided by M^2,
    computed on the full grid (the influence functions are zero outside the pupil)."""
    system = paper_system()
    m = paper_config()["dm"]["influence_pixels"]
    ppv = system.phase_per_volt()
    volts = np.random.default_rng(3).normal(scale=2.0, size=system.n_act)
    phase = mirror_phase(volts, ppv).astype(np.float64)
    pupil_q = variance_form(ppv, "pupil", m * m)
    grid_q = variance_form(ppv, "grid", m * m)
    assert volts @ pupil_q @ volts == pytest.approx(float(phase_variance(phase)), rel=1e-9)
    on_grid = np.zeros((m, m))
    on_grid[system.pupil] = phase
    assert volts @ grid_q @ volts == pytest.approx(np.sum(on_grid**2) / m**2, rel=1e-9)
    # piston kept: a phase with a mean has a larger grid value than its pupil variance
    # times the pupil's share of the grid
    share = system.pupil.sum() / m**2
    assert volts @ grid_q @ volts >= share * (volts @ pupil_q @ volts)
    for q in (pupil_q, grid_q):
        np.testing.assert_allclose(q, q.T, rtol=0, atol=1e-9 * np.abs(q).max())
        assert np.linalg.eigvalsh(q).min() > -1e-9 * np.abs(q).max()
    with pytest.raises(ValueError, match="grid, pupil, higher_order"):
        variance_form(ppv, "annulus", m * m)


def test_the_higher_order_variance_is_the_tilt_removed_variance_of_the_phase():
    """V^T Q V for "higher_order" against a least-squares fit of piston, tip and tilt to the
    phase itself: the residual's mean square; and zero for a mirror shape that is a tilt."""
    system = paper_system()
    m = paper_config()["dm"]["influence_pixels"]
    ppv = system.phase_per_volt()
    n = system.pupil.shape[0]
    iy, ix = np.nonzero(system.pupil)
    xy = np.vstack([(ix - n // 2) * system.dx, (iy - n // 2) * system.dx])
    q = variance_form(ppv, "higher_order", m * m, pupil_xy=xy)
    volts = np.random.default_rng(5).normal(scale=2.0, size=system.n_act)
    phase = mirror_phase(volts, ppv).astype(np.float64)
    basis = np.vstack([np.ones(phase.size), xy]).T
    fit, *_ = np.linalg.lstsq(basis, phase, rcond=None)
    residual = phase - basis @ fit
    assert volts @ q @ volts == pytest.approx(np.mean(residual**2), rel=1e-8)
    assert volts @ q @ volts < float(phase_variance(phase))
    # the voltages whose mirror phase is closest to a pure x tilt: the form sees only
    # what the fit of that tilt leaves
    tilt_volts, *_ = np.linalg.lstsq(ppv.T.astype(np.float64), xy[0], rcond=None)
    tilt_phase = mirror_phase(tilt_volts, ppv).astype(np.float64)
    left = tilt_phase - basis @ np.linalg.lstsq(basis, tilt_phase, rcond=None)[0]
    assert tilt_volts @ q @ tilt_volts == pytest.approx(np.mean(left**2), rel=1e-6)
    assert tilt_volts @ q @ tilt_volts < 1e-2 * float(phase_variance(tilt_phase))
    with pytest.raises(ValueError, match="coordinates"):
        variance_form(ppv, "higher_order", m * m)


def test_windowed_mean_matches_a_direct_loop():
    x = np.random.default_rng(0).normal(size=50)
    w = windowed_mean(x, 7)
    direct = [x[k : k + 7].mean() for k in range(50 - 7 + 1)]
    np.testing.assert_allclose(w, direct, rtol=1e-12)
    with pytest.raises(ValueError):
        windowed_mean(x, 0)


def test_eq5_abscissa_by_hand():
    # lambda_S (f/D)^2 sqrt(N) sigma^(6/5) with sigma^2 = 100 rad^2
    got = float(eq5_abscissa(100.0, 0.7e-6, 60.0, 80))
    assert got == pytest.approx(0.7e-6 * 3600 * np.sqrt(80) * 10**1.2)


def test_snap_to_bank_within_bounds():
    bank = np.round(np.arange(1, 31) * 0.1, 9)
    assert snap(0.64, bank, (0.1, 3.0)) == pytest.approx(0.6)
    assert snap(7.0, bank, (0.1, 3.0)) == pytest.approx(3.0)
    assert snap(0.01, bank, (0.1, 3.0)) == pytest.approx(0.1)
    assert snap(2.9, bank, (0.1, 1.5)) == pytest.approx(1.5)
    with pytest.raises(ValueError):
        snap(1.0, bank, (5.0, 6.0))


def test_controller_schedule_and_switching():
    bank = np.round(np.arange(1, 31) * 0.1, 9)
    made = []

    def make(defocus):
        made.append(defocus)
        return ("sensor", defocus), np.eye(2)

    ctl = DefocusController(bank, 1.2, 0.7e-6, 60.0, 80, make, initial=0.2)
    # variance such that Eq. 5 gives 1.04 m -> snapped to 1.0 m
    target = 1.04 / (1.2 * 0.7e-6 * 3600 * np.sqrt(80))
    var = target ** (5 / 3)
    history = np.full(400, var)
    calls = [t for t in range(300, 320) if ctl(t, history[:t]) is not None]
    assert calls == [300]  # switches once, then the proposal stays the same
    assert made == [pytest.approx(1.0)]
    assert [t for t in range(290, 312) if ctl.due(t)] == [300, 304, 308]
    series = ctl.defocus_series(320)
    assert series[299] == pytest.approx(0.2) and series[300] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="window"):
        DefocusController(bank, 1.2, 0.7e-6, 60.0, 80, make, initial=0.2, start=50)
