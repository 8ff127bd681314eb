"""The BMI tuner on the biped (fast): the paper's algorithm lowers rho(A) from xi0, and the shipped
tuned gains are stabilizing."""

import numpy as np
import pytest

from biped_core.gains import initial_gains, xi_from_gains
from biped_core.gains_io import load_gains_yaml
from biped_core.poincare import jacobian
from bmi_tuner.biped import BipedJacobian, tune_biped

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_balanced_coordinates_keep_the_spectrum(orbit_lin):
    xi0 = xi_from_gains(*initial_gains())
    bj = BipedJacobian(orbit_lin, 900.0, 60.0)
    A_raw = jacobian(orbit_lin, xi0).A_section
    ev_raw = np.sort(np.abs(np.linalg.eigvals(A_raw)))
    ev_bal = np.sort(np.abs(np.linalg.eigvals(bj.A(xi0))))
    assert np.allclose(ev_raw, ev_bal, rtol=1e-9, atol=1e-12)
    # balancing shrinks the norm that bounds the BMI's Lyapunov matrix
    assert np.linalg.norm(bj.A(xi0), 2) < 0.2 * np.linalg.norm(A_raw, 2)
    # per-step factors multiply to the two-step map
    AR, AL = bj.factors(xi0)
    assert np.allclose(AL @ AR, bj.A(xi0), rtol=1e-9, atol=1e-9 * np.abs(bj.A(xi0)).max())


@pytest.mark.slow  # ~70 s on the shared machine: two BMIs of up to 30 SDPs and three Poincare sensitivities
def test_two_bmi_iterations_lower_rho(orbit_lin):
    """Deterministic (SCS, fixed start, default scale-free trust radius): two outer iterations take rho
    from 3.9 (unstable) to below half."""
    res = tune_biped(orbit_lin, max_iter=2, target=0.5)
    assert res.rho_initial > 3
    assert res.result.iterations == 2
    assert res.rho_final < 0.5 * res.rho_initial  # 3.888 -> 2.05 -> 1.11 (phase 0 to the target, then the BMI)
    rhos = [r.rho for r in res.result.history]
    assert rhos[-1] < rhos[0]
    assert res.result.status == "max_iter"  # honest status: the target was not reached in 2 iterations


def test_shipped_tuned_gains_are_stabilizing(orbit_lin):
    hum, pro = load_gains_yaml(REPO / "ros2_ws" / "config" / "tuned.yaml")
    rho = jacobian(orbit_lin, xi_from_gains(hum, pro), k0=hum.k0, k1=hum.k1).spectral_radius
    assert rho < 0.5
    hum_b, pro_b = load_gains_yaml(REPO / "ros2_ws" / "config" / "tuned_bmi.yaml")
    assert jacobian(orbit_lin, xi_from_gains(hum_b, pro_b)).spectral_radius < 0.5


def test_jacobian_alone_is_lazy_and_agrees_with_the_sensitivity_run(orbit_lin):
    """A(xi) without the forward sensitivities (what the tuner's line search asks for) is the A of the
    run with them, and dA(xi) asked afterwards is computed then (not a stale None)."""
    xi0 = xi_from_gains(*initial_gains())
    lazy = BipedJacobian(orbit_lin, 900.0, 60.0)
    A_only = lazy.A(xi0)
    assert lazy._val["dA"] is None  # the cheap path was taken
    S = lazy.dA(xi0)
    J = jacobian(orbit_lin, xi0, sensitivity=True)
    np.testing.assert_allclose(A_only, lazy.A(xi0), rtol=0, atol=1e-12 * np.abs(A_only).max())
    V = lazy.V_R
    S_ref = lazy._bal(np.einsum("ia,kij,jb->kab", V, J.dA, V))
    np.testing.assert_allclose(S, S_ref, rtol=0, atol=1e-12 * np.abs(S_ref).max())
    assert S.shape == (xi0.size, 17, 17)
