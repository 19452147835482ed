"""Interaction and command matrices."""

from __future__ import annotations

import numpy as np
import pytest

from curvao.control.bank import make_bank_entry
from curvao.control.interaction import command_matrix, interaction_matrix, isolated_weak_mode
from paper_system import paper_settings, paper_system


def test_filtered_pseudo_inverse_drops_small_singular_values():
    rng = np.random.default_rng(0)
    u, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    v, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    sv = np.array([10, 5, 3, 1, 0.5, 0.1, 1e-5, 1e-7])
    imat = u[:, :8] @ np.diag(sv) @ v.T
    cmat, got, kept = command_matrix(imat, 1e-3)
    np.testing.assert_allclose(got, sv, rtol=1e-6, atol=1e-12)
    assert kept == 6
    # on the kept modes the command matrix inverts; the filtered ones map to zero
    np.testing.assert_allclose(cmat @ imat @ v[:, :6], v[:, :6], atol=1e-10)
    np.testing.assert_allclose(cmat @ imat @ v[:, 6:], 0, atol=1e-8)


def test_an_isolated_weak_kept_mode_is_reported_with_a_threshold_that_filters_it():
    # PUEO at 0.15 m: the 19th mode at 0.24 % of the largest, the 18th at 34 %
    sv = np.r_[np.linspace(1.0, 0.34, 18), 0.0024]
    message = isolated_weak_mode(sv, 19)
    assert message is not None and "mode 18" in message
    low, high = (float(v) for v in message.split("between ")[1].split(" filters")[0].split(" and "))
    assert low == pytest.approx(0.0024, rel=0.01) and high == pytest.approx(0.34, rel=0.01)
    # a threshold in that interval filters exactly that mode
    _, _, kept = command_matrix(np.diag(sv), np.sqrt(low * high))
    assert kept == 18
    assert isolated_weak_mode(sv, 18) is None  # filtered: nothing to report
    assert isolated_weak_mode(np.r_[np.linspace(1.0, 0.34, 18), 0.05], 19) is None  # gap < 10
    assert isolated_weak_mode(np.array([1.0]), 1) is None


def test_push_pull_recovers_a_linear_sensor():
    rng = np.random.default_rng(1)
    true = rng.normal(size=(10, 30))  # signal = true @ phase (linear "sensor")
    ppv = rng.normal(size=(4, 30))
    imat, volts = interaction_matrix(lambda ph: ph @ true.T, ppv, 0.1)
    np.testing.assert_allclose(imat, true @ ppv.T, rtol=1e-10)
    np.testing.assert_allclose(np.abs(ppv * volts[:, None]).max(axis=1), 0.1)


def test_uncalibratable_actuator_is_refused():
    with pytest.raises(ValueError, match="no effect"):
        interaction_matrix(lambda ph: ph, np.zeros((2, 5)), 0.1)


@pytest.mark.parametrize("defocus", [0.1, 0.6, 1.8, 3.0])
def test_command_matrix_inverts_at_bank_defocus(defocus):
    """The paper's system is calibratable across the bank: CM IM = projector on kept modes."""
    settings = paper_settings()
    assert np.any(np.isclose(settings.bank.defocus_values(), defocus))
    entry = make_bank_entry(paper_system(), settings, defocus)
    imat = entry["interaction_matrix"].values
    cmat = entry["command_matrix"].values
    kept = int(entry["modes_kept"])
    assert imat.shape == (80, 80) and np.all(np.isfinite(cmat))
    # one mode (mostly piston inside the pupil, relative singular value 6e-5..7e-4)
    # is filtered at every l; at l = 0.1 m diffraction also suppresses the highest
    # azimuthal pair of the outer ring (3.4e-4), measured: 78 kept at 0.1 m, 79 above
    assert kept >= 77
    proj = cmat @ imat
    # the product is the projector on the kept modes: idempotent, trace = kept
    assert np.trace(proj) == pytest.approx(kept, abs=1e-6)
    np.testing.assert_allclose(proj @ proj, proj, atol=1e-8)


def test_fresnel_grids_match_the_system_sensors():
    """fresnel_grids(settings), from the settings alone, gives each bank sensor's grid."""
    from curvao.system import fresnel_grids

    grids = fresnel_grids(paper_settings())
    assert len(grids) == 30 and grids[0.1] == 640 and grids[3.0] == 384
    system = paper_system()
    for defocus in (0.1, 0.3, 1.8):
        assert grids[defocus] == system.sensor(defocus).n
