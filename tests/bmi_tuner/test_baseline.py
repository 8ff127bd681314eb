"""The scipy baseline returns the same kind of result and respects its time budget."""

import numpy as np
import pytest

from bmi_tuner.baseline import minimize_spectral_radius, rho_and_gradient
from bmi_tuner.examples import planted_sof
from bmi_tuner.linalg import spectral_radius

#: Gradient of a simple eigenvalue's modulus vs central differences with h = 1e-6 (O(h^2) error).
GRAD_TOL = 1e-6


def test_rho_gradient_matches_finite_differences():
    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.3, seed=1)
    xi = prob.xi0
    _, g = rho_and_gradient(prob.jacobian(xi), prob.sensitivity(xi))
    h = 1e-6
    fd = [(spectral_radius(prob.jacobian(xi + h * e)) - spectral_radius(prob.jacobian(xi - h * e))) / (2 * h) for e in np.eye(xi.size)]
    np.testing.assert_allclose(g, fd, atol=GRAD_TOL)


@pytest.mark.parametrize("method", ["bfgs", "nelder-mead"])
def test_baseline_result_fields_and_budget(method):
    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.3, seed=1)
    budget = 1.0
    res = minimize_spectral_radius(prob.jacobian, prob.xi0, sensitivity=prob.sensitivity, method=method, time_limit=budget)
    assert res.status in ("converged", "time_limit", "stalled", "max_iter")
    assert res.spectral_radius <= prob.rho0
    assert res.spectral_radius == pytest.approx(spectral_radius(prob.jacobian(res.xi)))
    assert res.elapsed < budget + 0.5  # checked at every evaluation; one evaluation is ~1 ms here
    assert res.history[0].rho == pytest.approx(prob.rho0)
    assert all(b.rho < a.rho for a, b in zip(res.history, res.history[1:]))
    assert res.message


def test_abscissa_gradient_matches_finite_differences():
    from bmi_tuner.baseline import abscissa_and_gradient, spectral_abscissa

    rng = np.random.default_rng(3)
    M0, S = rng.normal(size=(5, 5)), rng.normal(size=(4, 5, 5))
    x = 0.1 * rng.normal(size=4)
    a, g = abscissa_and_gradient(M0 + np.tensordot(x, S, axes=1), S)
    h = 1e-6  # central differences of a simple eigenvalue: error ~1e-10
    fd = [(spectral_abscissa(M0 + np.tensordot(x + h * e, S, axes=1)) - spectral_abscissa(M0 + np.tensordot(x - h * e, S, axes=1))) / (2 * h)
          for e in np.eye(4)]
    np.testing.assert_allclose(g, fd, atol=1e-6)


def test_abscissa_baseline_bfgs_then_nelder_mead():
    """The bench's baseline on NN1 of COMPleib (Miller, Cochran, Howze 1978; open loop alpha = +3.61):
    BFGS stalls at a kink (honest status, best point kept), Nelder-Mead from there stabilizes."""
    from bmi_tuner.baseline import minimize_spectral_abscissa, spectral_abscissa

    A = np.array([[0, 1, 0], [0, 0, 1], [0, 13, 0]], dtype=float)
    basis = np.einsum("ai,jb->ijab", np.array([[0], [0], [1.0]]), np.array([[0, 5, -1], [-1, -1, 0.0]])).reshape(2, 3, 3)
    M = lambda k: A + np.tensordot(k, basis, axes=1)  # noqa: E731
    r1 = minimize_spectral_abscissa(M, np.zeros(2), sensitivity=lambda k: basis, time_limit=5.0)
    assert r1.spectral_radius == pytest.approx(spectral_abscissa(M(r1.xi)))
    assert r1.spectral_radius < spectral_abscissa(A)
    assert r1.converged == (r1.spectral_radius < -1e-6) and r1.status in ("converged", "stalled", "time_limit", "max_iter")
    r2 = minimize_spectral_abscissa(M, r1.xi, method="nelder-mead", time_limit=5.0)
    assert r2.converged and spectral_abscissa(M(r2.xi)) < -1e-6
