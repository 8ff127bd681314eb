"""Cross-checks of the exact BMI quantities used to accept candidates."""

import numpy as np
import pytest

from bmi_tuner._sdp import CvxpyLinearizedSDP
from bmi_tuner.linalg import best_mu_for_W, bmi_margin, lyapunov_start, spectral_radius


def test_best_mu_is_the_edge_of_lmi_13():
    rng = np.random.default_rng(0)
    for _ in range(5):
        A = rng.normal(size=(5, 5)) / 2
        W, _ = lyapunov_start(A, 1e4)
        mu = best_mu_for_W(A, W)
        # LMI (13) holds just below the supremum and fails just above it.
        assert bmi_margin(A, W, mu - 1e-6) > 0 > bmi_margin(A, W, mu + 1e-6)
        # and the certificate bounds the spectral radius (Lemma 1)
        assert np.sqrt(1 - mu) >= spectral_radius(A) - 1e-12


def test_lyapunov_start_is_normalized_and_bounded():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(8, 8))
    for kappa in (10.0, 1e4):
        W, gamma = lyapunov_start(A, kappa)
        ev = np.linalg.eigvalsh(W)
        assert ev[0] == pytest.approx(1.0) and ev[-1] <= kappa
        assert gamma > spectral_radius(A)


def test_subproblem_is_dpp():
    sdp = CvxpyLinearizedSDP(4, 3, 1e-7)
    assert sdp.problem.is_dcp(dpp=True)


def test_cap_condition_bounds_the_joint_condition_number():
    """The repair of a candidate beyond cond(W) <= kappa: joint bound met, eigenvectors kept, large
    eigenvalues untouched (relative to the smallest, after normalization), a W within the bound unchanged."""
    from bmi_tuner._bmi import cap_condition, normalize

    rng = np.random.default_rng(3)
    Q = [np.linalg.qr(rng.normal(size=(5, 5)))[0] for _ in range(2)]
    lam = [np.array([1e-7, 1e-3, 1.0, 3.0, 10.0]), np.array([0.5, 1.0, 2.0, 4.0, 8.0])]
    Ws = tuple((q * l) @ q.T for q, l in zip(Q, lam))
    kappa = 1e3
    capped, cond = cap_condition(Ws, kappa)
    assert cond <= kappa and cond == pytest.approx(kappa, rel=1e-6)
    evs = [np.linalg.eigvalsh(W) for W in capped]
    assert min(e[0] for e in evs) == pytest.approx(1.0)  # normalized like normalize()
    # the eigenvalues above the floor keep their ratios (10 / 8 across the two factors)
    assert evs[0][-1] / evs[1][-1] == pytest.approx(10.0 / 8.0, rel=1e-12)
    # same eigenvectors: capped W_j commutes with W_j
    for W, C in zip(Ws, capped):
        assert np.linalg.norm(W @ C - C @ W) <= 1e-9 * np.linalg.norm(W) * np.linalg.norm(C)
    within, _ = normalize(tuple((q * l) @ q.T for q, l in zip(Q, [lam[1], lam[1]])))
    again, _ = cap_condition(within, kappa)
    for a, b in zip(within, again):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
