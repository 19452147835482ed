"""Interaction and command matrices."""

from __future__ import annotations

import numpy as np
import pytest

from curvao.control.interaction import command_matrix, interaction_matrix
from paper_system import paper_bank_entry, paper_settings, paper_system


def test_condition_cap_keeps_the_modes_within_the_cap_and_inverts_them():
    rng = np.random.default_rng(0)
    u, _ = np.linalg.qr(rng.normal(size=(12, 12)))
    v, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    sv = np.array([10, 5, 3, 1, 0.5, 0.1, 1e-5, 1e-7])
    imat = u[:, :8] @ np.diag(sv) @ v.T
    cmat, got, kept = command_matrix(imat, 1000.0)
    np.testing.assert_allclose(got, sv, rtol=1e-6, atol=1e-12)
    assert kept == 6
    # on the kept modes the command matrix inverts; the filtered ones map to zero
    np.testing.assert_allclose(cmat @ imat @ v[:, :6], v[:, :6], atol=1e-10)
    np.testing.assert_allclose(cmat @ imat @ v[:, 6:], 0, atol=1e-8)
    # the cap is a condition number: the fifth mode has 10 / 0.5 = 20
    assert command_matrix(imat, 20.5)[2] == 5
    assert command_matrix(imat, 19.5)[2] == 4
    # the command matrix's own singular values are the inverses of the kept ones, so its
    # condition number is at most the cap
    inv_sv = np.linalg.svd(command_matrix(imat, 15.0)[0], compute_uv=False)
    inv_sv = inv_sv[inv_sv > 1e-12]
    np.testing.assert_allclose(np.sort(inv_sv), np.sort(1 / sv[:4]), rtol=1e-9)
    assert inv_sv.max() / inv_sv.min() <= 15.0
    with pytest.raises(ValueError, match="max_condition"):
        command_matrix(imat, 1.0)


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
    entry = paper_bank_entry(defocus)
    imat = entry["interaction_matrix"].values
    cmat = entry["command_matrix"].values
    kept = int(entry["modes_kept"])
    assert imat.shape == (80, 80) and np.all(np.isfinite(cmat))
    sv = entry["singular_values"].values
    cap = settings.calibration.max_condition
    assert float(entry["condition_number"]) == pytest.approx(sv[0] / sv[kept - 1])
    assert float(entry["condition_number"]) <= cap < sv[0] / sv[kept]
    # one mode (mostly piston inside the pupil, relative singular value 6e-5..7e-4) is
    # left out at every l; from 0.2 m on the others lie within a condition number of 6,
    # so the cap keeps 79. At 0.1 m the sensor's response to the high azimuthal orders
    # falls off (the blur of the defocused image), and the cap leaves those out too.
    if defocus >= 0.2:
        assert kept == 79
    else:
        assert 40 < kept < 79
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
