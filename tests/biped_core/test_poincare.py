"""Poincaré map Jacobian A(xi) and its sensitivity: against the nonlinear map and finite differences."""

import numpy as np
import pytest

from biped_core.closed_loop import decentralized_controller
from biped_core.gains import initial_gains, xi_from_gains
from biped_core.layout import NX
from biped_core.poincare import jacobian, linearize_orbit
from biped_core.poincare_check import fd_jacobian, fd_sensitivity_error, poincare_map
from biped_core.simulate import SimOptions, simulate

# The bound for both checks: A vs central differences of the full nonlinear map, and dA/dxi
# vs central differences of A in xi (max |error| / max |reference|).
JACOBIAN_REL_TOL = 1e-4

XI0 = xi_from_gains(*initial_gains())


@pytest.fixture(scope="module")
def J0(orbit_lin):
    return jacobian(orbit_lin, XI0, sensitivity=True)


def test_xi0_orbit_is_unstable(J0):
    assert J0.spectral_radius > 1.0
    assert J0.A.shape == (NX, NX) and J0.A_section.shape == (NX - 1, NX - 1)


def test_structural_zero_eigenvalue_and_section_spectrum(J0):
    """The 18x18 map has one structural zero eigenvalue; its other 17 are those of the section map."""
    ev18 = np.linalg.eigvals(J0.A)
    ev17 = J0.eigenvalues
    smallest = np.sort(np.abs(ev18))[0]
    assert smallest < 1e-9 * J0.spectral_radius
    rest = sorted(ev18, key=lambda z: -abs(z))[:NX - 1]
    for z in ev17[np.abs(ev17) > 1e-6 * J0.spectral_radius]:
        assert min(abs(z - w) for w in rest) < 1e-6 * max(1.0, abs(z))


@pytest.mark.slow
def test_jacobian_matches_central_differences_of_the_nonlinear_map(model, gait, J0):
    """36 two-step simulations at rtol 1e-13 (about a minute)."""
    A_fd = fd_jacobian(model, gait, XI0)
    err = np.abs(J0.A - A_fd).max() / np.abs(A_fd).max()
    assert err < JACOBIAN_REL_TOL
    ev_fd = np.linalg.eigvals(J0.basis.T @ A_fd @ J0.basis)
    ev_fd = ev_fd[np.argsort(-np.abs(ev_fd))]
    assert abs(abs(ev_fd[0]) - J0.spectral_radius) < JACOBIAN_REL_TOL * J0.spectral_radius


def test_sensitivity_matches_central_differences_in_xi(orbit_lin, J0):
    rng = np.random.default_rng(0)
    params = list(range(0, 78, 5)) + list(rng.choice(78, 6, replace=False))
    assert fd_sensitivity_error(orbit_lin, XI0, J0.dA, params=params) < JACOBIAN_REL_TOL


def test_gauge_directions_have_zero_sensitivity(orbit_lin, J0):
    """Replacing [H Hhat] by (I + eps E) [H Hhat] does not change the law, so dA along it is zero."""
    from biped_core.poincare import XI_INDEX, split_xi

    L = split_xi(XI0)
    key = ("prosthesis", list(orbit_lin.phases)[0])
    E = np.zeros((3, 3))
    E[0, 1] = 1.0
    direction = np.zeros(78)
    direction[XI_INDEX[key].ravel()] = (E @ L[key]).ravel()
    dA_dir = np.einsum("k,kij->ij", direction, J0.dA)
    assert np.abs(dA_dir).max() < 1e-8 * np.abs(J0.dA).max()


@pytest.mark.slow  # a second orbit linearization at 2000 RK4 steps per phase (~1 min)
def test_rk4_grid_is_converged(model, gait, J0):
    fine = jacobian(linearize_orbit(model, gait, n_steps=2000), XI0)
    assert np.abs(fine.A - J0.A).max() / np.abs(J0.A).max() < 1e-6


@pytest.mark.slow
def test_perturbation_grows_at_the_predicted_rate(model, gait, J0):
    """A tiny perturbation along the dominant mode grows as the linear map predicts, stride by stride:
    ||P^k(x* + eps v) - x*|| = eps ||A^k v|| (v: the real part of the dominant eigenvector; for xi0's
    complex pair the norm oscillates, so the prediction, not |lambda|^k, is the reference). 5 %: the
    nonlinear terms at eps = 1e-9 after two strides of rho ~ 4 are far smaller; the integration error
    (rtol 1e-13) is ~1e-4 of eps."""
    w, V = np.linalg.eig(J0.A)
    k = np.argmax(np.abs(w))
    v = np.real(V[:, k])
    v /= np.linalg.norm(v)
    ctrl = decentralized_controller(model, gait)
    eps = 1e-9
    x = gait.x_star + eps * v
    res = simulate(model, x, ctrl, 4, options=SimOptions(rtol=1e-13, atol=1e-13))
    for stride, step in ((1, 1), (2, 3)):
        d = np.linalg.norm(res.steps[step].x_plus - gait.x_star)
        predicted = np.linalg.norm(np.linalg.matrix_power(J0.A, stride) @ v)
        assert predicted > 1.5  # the mode does grow (|lambda| = 3.9)
        assert d / eps == pytest.approx(predicted, rel=0.05)


@pytest.mark.slow
def test_fixed_point_is_invariant_under_xi(model, gait, orbit_lin):
    """Assumption 4: P(x*, xi) = x* for 20 random xi in a ball around xi0, and Newton on P(x) - x from a
    perturbed state finds x* again (for three of them).

    The maps are strongly unstable (rho up to ~1e3 in this ball), so Newton starts 1e-6 away: the
    nonlinear terms stay small after two steps and the iteration converges quadratically.
    """
    rng = np.random.default_rng(5)
    for i in range(20):
        xi = XI0 + 0.1 * rng.standard_normal(78)
        ctrl = decentralized_controller(model, gait, xi=xi)
        P = poincare_map(model, gait, ctrl, gait.x_star, rtol=1e-11)
        assert np.abs(P - gait.x_star).max() < 1e-6
        if i % 7 == 0:
            J = jacobian(orbit_lin, xi)
            V = J.basis
            x = gait.x_star + 1e-6 * (V @ rng.standard_normal(NX - 1))
            for _ in range(3):
                r = poincare_map(model, gait, ctrl, x, rtol=1e-12) - x
                x = x - V @ np.linalg.solve(V.T @ (J.A - np.eye(NX)) @ V, V.T @ r)
            assert np.abs(x - gait.x_star).max() < 1e-9


def test_closed_loop_linearization_matches_the_controllers(model, gait, decoupling):
    """du/dx used by the variational equations equals central differences of the two local
    controllers at orbit states, for a random xi with nonzero IMU and torso weights (this catches
    errors in the IMU-angle and phase-rate derivatives that xi0, with Hhat = 0, does not exercise)."""
    from biped_core.layout import Stance
    from biped_core.poincare import SUBSYSTEMS, _orbit_point_data, split_xi

    rng = np.random.default_rng(11)
    xi = XI0 + 0.4 * rng.standard_normal(78)
    ctrl = decentralized_controller(model, gait, xi=xi, decoupling=decoupling)
    ws = model.create_workspace()
    L = split_xi(xi)
    for stance in Stance:
        for idx in (3, 250, len(gait.t_samples) - 4):
            x, u = gait.x_samples[int(stance)][idx], gait.u_samples[int(stance)][idx]
            p = _orbit_point_data(model, ws, gait, decoupling, stance, x, u)
            du = np.zeros((6, NX))
            for sub in SUBSYSTEMS:
                Li = L[(sub.name, stance)]
                K = 900.0 * p["C_e"][sub.name] + 60.0 * p["C_de"][sub.name]
                W = np.linalg.solve(Li @ p["gamma"][sub.name], Li @ K)
                du[list(sub.u_idx)] = p["utheta"][sub.name] - W
            eps = 1e-6
            fd = np.column_stack([(ctrl(0.0, x + e, stance) - ctrl(0.0, x - e, stance)) / (2 * eps) for e in np.eye(NX) * eps])
            # central differences at 1e-6 on torques ~1e3 N m/rad: ~1e-6 relative error
            assert np.abs(du - fd).max() < 1e-5 * np.abs(fd).max()
