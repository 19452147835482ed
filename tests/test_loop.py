"""Closed loop: integrator dynamics, Strehl estimator, and the paper's loop at 0.2"."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from curvao.control.loop import run_closed_loop, run_closed_loops, strehl_on_axis, variance
from curvao.optics.focal_plane import psf
from curvao.pipeline.runner.loop_runs import run_loop, run_loops, turbulence_sequence
from paper_system import paper_bank_entry, paper_settings, paper_system


class LinearSensor(SimpleNamespace):
    """A noise-free linear 'sensor' s = M phi (duck-types CurvatureSensor.signal)."""

    def signal(self, phase):
        return self.matrix @ phase


def toy_loop(gain, delay, iterations=40):
    rng = np.random.default_rng(5)
    n_pix, n_act = 50, 6
    ppv = rng.normal(size=(n_act, n_pix))
    sensor = LinearSensor(matrix=ppv.copy(), n_pupil=n_pix)  # signal = ppv @ phase
    imat = ppv @ ppv.T
    cmat = np.linalg.inv(imat)
    v_true = rng.normal(size=n_act)
    phi0 = -(v_true @ ppv)  # a static aberration the mirror can cancel exactly
    res = run_closed_loop(
        sensor,
        cmat,
        ppv,
        lambda t: phi0,
        gain=gain,
        iterations=iterations,
        delay_frames=delay,
    )
    return res, phi0


@pytest.mark.parametrize("gain", [0.3, 0.5, 1.0])
def test_integrator_decays_geometrically_without_delay(gain):
    """e_t = (1 - g)^t e_0 for a correctable static aberration and zero latency."""
    res, phi0 = toy_loop(gain, 0)
    t = np.arange(res.residual_rms.size)
    expected = np.std(phi0) * (1 - gain) ** t
    np.testing.assert_allclose(res.residual_rms[:15], expected[:15], rtol=1e-4, atol=1e-6)


def test_one_frame_delay_follows_the_delayed_recursion():
    """With d = 1: e_{t+1} = e_t - g e_{t-1} (mode by mode)."""
    gain = 0.5
    res, phi0 = toy_loop(gain, 1)
    e = [1.0, 1.0]
    for _ in range(res.residual_rms.size - 2):
        e.append(e[-1] - gain * e[-2])
    expected = np.std(phi0) * np.abs(np.array(e))
    np.testing.assert_allclose(res.residual_rms, expected, rtol=1e-3, atol=1e-6)


def test_voltages_are_clipped():
    rng = np.random.default_rng(2)
    ppv = rng.normal(size=(3, 20))
    sensor = LinearSensor(matrix=ppv.copy(), n_pupil=20)
    big = -(np.array([1e3, -1e3, 5.0]) @ ppv)
    res = run_closed_loop(
        sensor,
        np.linalg.inv(ppv @ ppv.T),
        ppv,
        lambda t: big,
        gain=1.0,
        iterations=5,
        voltage_limit=10.0,
    )
    assert np.abs(res.voltages).max() <= 10.0 + 1e-6
    assert res.voltages[-1, 2] == pytest.approx(5.0, rel=1e-5)


def test_on_axis_strehl_equals_psf_peak_ratio():
    """|<exp(i phi)>|^2 is the PSF peak relative to the diffraction-limited peak."""
    n = 64
    c = np.arange(n) - n // 2
    y, x = np.meshgrid(c, c, indexing="ij")
    pupil = np.hypot(x, y) <= 28
    phase = np.random.default_rng(0).normal(scale=0.6, size=(n, n))
    peak = psf(phase * pupil, pupil)[n, n]  # oversampling 2: axis at n_fft // 2 = n
    ref = psf(np.zeros((n, n)), pupil)[n, n]
    assert strehl_on_axis(phase[pupil], 1.0) == pytest.approx(peak / ref, rel=1e-5)
    # Marechal: exp(-sigma^2) for a small Gaussian phase
    small = 0.1 * phase[pupil]
    assert strehl_on_axis(small, 1.0) == pytest.approx(np.exp(-np.var(small)), rel=2e-3)


def test_paper_loop_converges_at_good_seeing():
    """0.2" seeing, l = 0.2 m, g = 0.5: the loop closes and the Strehl at 1.65 um is high."""
    system = paper_system()
    entry = paper_bank_entry(0.2)
    res = run_loop(system, entry["command_matrix"].values, 0.2, 0.2, 0.5, iterations=300)
    # uncorrected: ~8.7 rad rms at 0.7 um (D/r0 ~ 10); corrected below 1 rad
    assert res.turbulence_rms[-50:].mean() > 5.0
    assert res.residual_rms[-50:].mean() < 0.12 * res.turbulence_rms[-50:].mean()
    assert res.strehl > 0.85
    assert res.strehl_series[0] < 0.05  # open loop at the first iteration
    assert np.all(np.isfinite(res.voltages))


def test_diverging_loop_is_stopped_early_when_asked():
    """g = 2.5 without delay: e_{t+1} = -1.5 e_t grows; the loop stops once the residual
    has stayed above 10x the open-loop rms for 10 iterations."""
    rng = np.random.default_rng(5)
    ppv = rng.normal(size=(6, 50))
    sensor = LinearSensor(matrix=ppv.copy(), n_pupil=50)
    phi0 = -(rng.normal(size=6) @ ppv)
    kw = dict(gain=2.5, iterations=60)
    cm = np.linalg.inv(ppv @ ppv.T)
    full = run_closed_loop(sensor, cm, ppv, lambda t: phi0, **kw)
    stop = run_closed_loop(sensor, cm, ppv, lambda t: phi0, abort_ratio=10.0, **kw)
    first = int(np.argmax(full.residual_rms > 10 * np.std(phi0)))  # 1.5^t > 10 -> t = 6
    assert first == 6
    assert full.aborted_at is None and stop.aborted_at == first + 10
    np.testing.assert_array_equal(stop.residual_rms[: first + 10], full.residual_rms[: first + 10])
    assert np.all(np.isnan(stop.residual_rms[first + 10 :]))


def test_lockstep_loops_equal_separate_loops():
    """Gains run in lockstep (shared turbulence, one mirror product) give each loop's own
    numbers; a diverging member leaves the batch without disturbing the others."""
    rng = np.random.default_rng(7)
    ppv = rng.normal(size=(6, 50))
    sensor = LinearSensor(matrix=ppv.copy(), n_pupil=50)
    cm = np.linalg.inv(ppv @ ppv.T)
    drift = rng.normal(size=(60, 50))

    def turb(t):
        return (drift[t] * 0.3 - (rng_v @ ppv)).astype(np.float32)

    rng_v = rng.normal(size=6)
    gains = [0.3, 2.5, 0.8]
    together = run_closed_loops(
        sensor, cm, ppv, turb, gains, iterations=60, abort_ratio=10.0, keep_voltages=True
    )
    for g, res in zip(gains, together, strict=True):
        alone = run_closed_loop(sensor, cm, ppv, turb, g, iterations=60, abort_ratio=10.0)
        assert res.aborted_at == alone.aborted_at
        np.testing.assert_allclose(res.residual_rms, alone.residual_rms, rtol=1e-5)
        np.testing.assert_allclose(res.voltages, alone.voltages, rtol=1e-5, atol=1e-6)
        assert res.strehl == pytest.approx(alone.strehl, rel=1e-5)
    assert together[1].aborted_at is not None and together[0].aborted_at is None


def test_lockstep_paper_loops_match_single_loops():
    """The sweep's lockstep run against run_loop, with photon noise, on the paper's system."""
    system = paper_system()
    cm = paper_bank_entry(0.6)["command_matrix"].values
    gains = [0.3, 0.6]
    together = run_loops(system, cm, 0.8, 0.6, gains, iterations=120)
    for g, res in zip(gains, together, strict=True):
        alone = run_loop(system, cm, 0.8, 0.6, g, iterations=120)
        assert res.strehl == pytest.approx(alone.strehl, abs=2e-3)
        np.testing.assert_allclose(res.residual_rms, alone.residual_rms, rtol=2e-2)


def test_early_stop_leaves_the_other_lockstep_loops_bit_identical():
    """Paper's system, compiled path, photon noise. With a strict stop (residual above
    0.4x the open-loop rms for 10 iterations) the gain-2 loop (residual ~0.45x) stops
    early; the loops that stay give exactly the numbers of a run without early stops."""
    system = paper_system()
    cm = paper_bank_entry(0.6)["command_matrix"].values
    gains = [0.6, 2.0, 0.8, 1.0, 0.7]  # 5 loops: the mirror GEMM is padded to 8 rows
    free = run_loops(system, cm, 0.8, 0.6, gains, iterations=60)
    stop = run_loops(system, cm, 0.8, 0.6, gains, iterations=60, abort_ratio=0.4)
    stopped = [k for k, r in enumerate(stop) if r.aborted_at is not None]
    assert 1 in stopped and len(stopped) < len(gains)
    assert all(r.aborted_at is None for r in free)
    for k in set(range(len(gains))) - set(stopped):
        np.testing.assert_array_equal(stop[k].strehl_series, free[k].strehl_series)
        np.testing.assert_array_equal(stop[k].residual_rms, free[k].residual_rms)
        np.testing.assert_array_equal(stop[k].mirror_variance, free[k].mirror_variance)


def test_variance_matches_numpy():
    x = (np.random.default_rng(0).normal(size=40000) * 3 + 50).astype(np.float32)
    assert variance(x) == pytest.approx(np.var(x.astype(np.float64)), rel=1e-5)


def test_variance_form_records_the_quadratic_form_of_the_applied_voltages():
    """With ``variance_form`` the loop records V_t^T Q V_t of the voltages applied at t
    (kept in the history) instead of the pupil variance; the loop itself is unchanged."""
    from curvao.control.defocus_control import variance_form

    settings = paper_settings()
    system = paper_system()
    cm = paper_bank_entry(0.6)["command_matrix"].values
    ppv = system.phase_per_volt()
    m2 = settings.dm.influence_pixels**2
    for definition in ("pupil", "grid"):
        q = variance_form(ppv, definition, m2)
        res = run_closed_loop(
            system.sensor(0.6), cm, ppv, turbulence_sequence(system, 0.8), gain=0.5,
            iterations=40, voltage_limit=system.voltage_limit(), variance_form=q,
        )  # fmt: skip
        v = res.voltages.astype(np.float64)
        np.testing.assert_allclose(
            res.mirror_variance, np.einsum("ti,ij,tj->t", v, q, v), rtol=1e-5, atol=1e-9
        )
        if definition == "pupil":  # the variance of the mirror phase itself
            direct = np.var(v @ ppv.astype(np.float64), axis=1)
            np.testing.assert_allclose(res.mirror_variance, direct, rtol=1e-6, atol=1e-9)
