"""Robust (H-infinity) tuner on planted problems whose robust optimum is known, with the certificate
checked exactly (eigvalsh of the assembled bounded-real-lemma matrix, recomputed here)."""

import numpy as np
import pytest
from scipy.optimize import minimize

from bmi_tuner.errors import BMICallableError, BMIOptionError, BMIShapeError
from bmi_tuner.robust import (
    RobustModel,
    RobustStartError,
    brl_certificate,
    dc_gain,
    h2_norm,
    hinf_norm,
    robust_tune,
)

#: gamma of the tuner vs the planted optimum: the stopping rule ftol = 1e-3 on the predicted relative
#: decrease leaves at most ~1e-3 on the table.
GAMMA_RTOL = 2e-3
#: The H-infinity sweep is refined to ~1e-10 in frequency: analytic norms agree to round-off.
NORM_RTOL = 1e-8


def _lmi(A, E, C, X, g):
    """The discrete bounded-real-lemma matrix, written out independently of bmi_tuner.robust."""
    n, m = E.shape
    nz = C.shape[0]
    top = np.hstack([X, A @ X, E, np.zeros((n, nz))])
    mid = np.hstack([X @ A.T, X, np.zeros((n, m)), X @ C.T])
    e3 = np.hstack([E.T, np.zeros((m, n)), g * np.eye(m), np.zeros((m, nz))])
    e4 = np.hstack([np.zeros((nz, n)), C @ X, np.zeros((nz, m)), g * np.eye(nz)])
    M = np.vstack([top, mid, e3, e4])
    return 0.5 * (M + M.T)


def _affine(A0, Ak, E0, Ek=None):
    """evaluate(xi, sens) for A = A0 + sum xi_k Ak[k], E = E0 + sum xi_k Ek[k]."""
    Ak = np.asarray(Ak, float)
    Ek = np.zeros((Ak.shape[0],) + np.shape(E0)) if Ek is None else np.asarray(Ek, float)

    def evaluate(xi, sens):
        A = A0 + np.tensordot(xi, Ak, axes=1)
        E = E0 + np.tensordot(xi, Ek, axes=1)
        return RobustModel(A, E, Ak if sens else None, Ek if sens else None)

    return evaluate


def test_norms_of_a_scalar_system_are_analytic():
    a = 0.6
    A, E = np.array([[a]]), np.array([[1.0]])
    assert hinf_norm(A, E) == pytest.approx(1 / (1 - a), rel=NORM_RTOL)  # peak at w = 0
    assert hinf_norm(-A, E) == pytest.approx(1 / (1 - a), rel=NORM_RTOL)  # peak at w = pi
    assert h2_norm(A, E) == pytest.approx(np.sqrt(1 / (1 - a * a)), rel=1e-12)
    assert dc_gain(A, E) == pytest.approx(1 / (1 - a), rel=1e-12)
    assert hinf_norm(np.array([[1.1]]), E) == np.inf


def test_certificate_brackets_the_norm_and_fails_below_it():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(5, 5))
    A *= 0.7 / max(abs(np.linalg.eigvals(A)))
    E, C = rng.normal(size=(5, 2)), rng.normal(size=(3, 5))
    g = hinf_norm(A, E, C)
    cert = brl_certificate(A, E, C)
    assert cert.certified
    # the LMI is solved for C / c_scale (the bound scales with C): check it that way
    cs = cert.c_scale
    assert cs == pytest.approx(np.linalg.norm(C, 2))
    assert np.linalg.eigvalsh(_lmi(A, E, C / cs, cert.X, cert.gamma / cs))[0] > 0
    # the bound is tight: the SDP's optimum equals the swept norm to solver accuracy
    assert cert.gamma_opt == pytest.approx(g, rel=1e-4)
    # negative control: no X certifies a gamma below the norm; this X fails at 0.98 gamma
    assert np.linalg.eigvalsh(_lmi(A, E, C / cs, cert.X, 0.98 * g / cs))[0] < 0


def test_decoupled_planted_optimum():
    """A = diag(a + xi), E = C = I: ||G||_inf = max_i 1 / (1 - |a_i + xi_i|), optimum xi = -a, gamma* = 1."""
    a = np.array([0.3, -0.2, 0.4])
    Ak = np.array([np.diag(e) for e in np.eye(3)])
    res = robust_tune(_affine(np.diag(a), Ak, np.eye(3)), np.zeros(3))
    assert res.status == "converged", res.message
    assert res.gamma_initial == pytest.approx(1 / 0.6, rel=NORM_RTOL)
    assert res.gamma_final == pytest.approx(1.0, rel=GAMMA_RTOL)
    np.testing.assert_allclose(res.xi, -a, atol=5e-3)
    A = np.diag(a + res.xi)
    assert res.certificate.certified and np.linalg.eigvalsh(_lmi(A, np.eye(3), np.eye(3), res.certificate.X, res.certificate.gamma))[0] > 0
    assert res.iterations == len(res.history) and res.residual < 1e-3
    assert all(r.gamma <= r.gamma_start for r in res.history)  # exact acceptance: monotone


def test_rho_bound_is_active_at_the_planted_optimum():
    """A = diag(0.3 + xi, 0.3 - xi), disturbance on the first mode only. Unconstrained the optimum is
    xi = -0.3 (gamma 1), but then rho = 0.6; with rho <= 0.5 it is xi = -0.2, gamma = 1 / 0.9."""
    ev = _affine(np.diag([0.3, 0.3]), [np.diag([1.0, -1.0])], np.array([[1.0], [0.0]]))
    res = robust_tune(ev, np.zeros(1), rho_max=0.5)
    assert res.status == "converged", res.message
    assert res.gamma_final == pytest.approx(1 / 0.9, rel=GAMMA_RTOL)
    assert res.rho_final <= 0.5 and res.xi[0] == pytest.approx(-0.2, abs=2e-3)
    assert res.decay_min_eig > 0
    assert all(r.rho <= 0.5 for r in res.history)


def test_coupled_two_subsystem_optimum_matches_brute_force():
    """Each 'subsystem' sets its own diagonal gain of a coupled 2-state map (decentralized structure);
    the robust optimum is found independently by a grid and Nelder-Mead on the swept norm. It lies on
    the bound rho = RHO_MAX. (With rho_max = 0.5 the tuner stops 0.6 % above the optimum: along an active
    rho bound its steps shrink, see docs/robust.md.)"""
    RHO_MAX = 0.9
    A0 = np.array([[0.2, 0.3], [0.25, -0.1]])
    Ak = np.array([[[1.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [0.0, 1.0]]])
    E0 = np.array([[1.0], [0.5]])
    Ek = np.array([[[0.0], [0.0]], [[0.0], [0.3]]])  # the second gain also scales its disturbance input
    ev = _affine(A0, Ak, E0, Ek)

    def gamma(x):
        M = ev(np.asarray(x), False)
        return hinf_norm(M.A, M.E, n_grid=128) if max(abs(np.linalg.eigvals(M.A))) <= RHO_MAX else 1e3

    grid = np.linspace(-0.9, 0.9, 13)
    best = min(((gamma((p, q)), p, q) for p in grid for q in grid))
    ref = minimize(gamma, best[1:], method="Nelder-Mead", options={"xatol": 1e-7, "fatol": 1e-10})
    res = robust_tune(ev, np.zeros(2), rho_max=RHO_MAX)
    assert res.status == "converged", res.message
    assert res.gamma_final == pytest.approx(ref.fun, rel=GAMMA_RTOL)
    assert res.gamma_final >= ref.fun * (1 - 1e-9)  # nobody beats the brute-force optimum


def test_bad_inputs_raise_typed_errors():
    ev = _affine(np.diag([0.3, 0.3]), [np.diag([1.0, -1.0])], np.array([[1.0], [0.0]]))
    with pytest.raises(BMICallableError):
        robust_tune(None, np.zeros(1))
    with pytest.raises(BMIOptionError, match="rho_max"):
        robust_tune(ev, np.zeros(1), rho_max=1.5)
    with pytest.raises(BMIOptionError, match="solver"):
        robust_tune(ev, np.zeros(1), solver="MOSEK")
    with pytest.raises(RobustStartError, match="rho_max"):
        robust_tune(ev, np.array([0.4]), rho_max=0.5)
    with pytest.raises(BMIShapeError, match="dE"):
        robust_tune(lambda xi, s: RobustModel(np.eye(2) * 0.1, np.ones((2, 1)), np.zeros((1, 2, 2)), None), np.zeros(1))
    with pytest.raises(BMIShapeError, match="C must"):
        robust_tune(ev, np.zeros(1), C=np.eye(3))
    with pytest.raises(BMIShapeError, match="RobustModel"):
        robust_tune(lambda xi, s: (np.eye(2), np.ones((2, 1))), np.zeros(1))


def test_exact_constraint_hook_holds_at_every_iterate():
    """A = 0.3 + xi, E = C = 1: the optimum xi = -0.3 is cut off by the extra exact constraint xi >= -0.1
    (which the SDP does not see: only the acceptance test checks it); the constrained optimum is
    gamma = 1 / (1 - 0.2) = 1.25."""
    ev = _affine(np.array([[0.3]]), [np.array([[1.0]])], np.array([[1.0]]))
    seen = []

    def constraint(xi):
        seen.append(float(xi[0]))
        return "" if xi[0] >= -0.1 else f"xi {xi[0]:.3f} < -0.1"

    res = robust_tune(ev, np.zeros(1), constraint=constraint, max_iter=40)
    assert res.xi[0] >= -0.1
    assert res.gamma_final == pytest.approx(1.25, rel=5e-3)
    assert any(x < -0.1 for x in seen)  # the hook did reject candidates
    with pytest.raises(RobustStartError, match="constraint"):
        robust_tune(ev, np.array([-0.2]), constraint=constraint)
