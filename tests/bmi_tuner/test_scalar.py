"""Theorem 1 of the paper (n = 1): the BMI step has the closed form of the appendix, and the iteration
converges for a smooth a(xi) with a(xi_bar) = 0, a' != 0 and condition (20)."""

import numpy as np
import pytest

from bmi_tuner import tune

#: The inner rounds approach the optimum of the (convex, for n = 1) problem up to the SDP solver's
#: gap tolerance (1e-6) and the LMI margin eps = 1e-7; measured errors are <= 6e-5 on these cases.
DXI_TOL = 2e-4


def closed_form(a, ap, w):
    """Appendix, proof of Theorem 1: dxi* = -w a a' / (w a'^2 + 1)."""
    return -w * a * ap / (w * ap**2 + 1.0)


@pytest.mark.parametrize(
    "a, ap, w",
    [
        (0.5, 1.0, 1.0),  # stable start: no phase 1
        (2.0, -3.0, 1.0),  # unstable start: phase 1, then the paper's objective
        (0.9, 0.3, 5.0),
        (-1.4, 2.0, 0.5),
        (3.0, 2.5, 2.0),
    ],
)
def test_one_outer_iteration_matches_closed_form(a, ap, w):
    # The closed form is the optimum of (17)-(19) when the constraint gamma < 1 is inactive,
    # i.e. condition (20) holds at xi0: |a| / (w a'^2 + 1) < 1.
    assert abs(a) / (w * ap**2 + 1.0) < 1.0
    res = tune(
        lambda x: np.array([[a + ap * x[0]]]),
        lambda x: np.array([[[ap]]]),
        [0.0],
        w=w,
        max_iter=1,
        target=1e-9,  # never reached: exactly one BMI is solved
        mu_min=1e-6,  # the paper's mu > 0 (the default floor 1 - target^2 would be active)
        inner_ftol=1e-9,
        max_inner=60,
        phase0=False,  # the BMI's own step (phase 0 would jump to a = 0 on this affine problem)
    )
    assert res.status == "max_iter", res.message
    expected = closed_form(a, ap, w)
    assert res.xi[0] == pytest.approx(expected, abs=DXI_TOL * max(1.0, abs(expected)))
    rec = res.history[0]
    # eta = ||dxi||^2 and the certified bound sqrt(1 - mu) >= |a_hat| (a_hat exact here: a is affine).
    assert rec.eta == pytest.approx(rec.step_norm**2)
    assert np.sqrt(1.0 - rec.mu) >= rec.rho_hat - 1e-12
    assert rec.rho == pytest.approx(rec.rho_hat, rel=1e-12)


def a_smooth(x):
    """a(xi) = 1.2 (1 - xi) + 0.3 (1 - xi)^3: a(1) = 0, a' = -1.2 - 0.9 (1 - xi)^2 < 0 everywhere."""
    return 1.2 * (1.0 - x) + 0.3 * (1.0 - x) ** 3


def a_prime(x):
    return -1.2 - 0.9 * (1.0 - x) ** 2


def test_iteration_converges_for_smooth_scalar_map():
    w = 1.0
    # Condition (20) on the ball [-0.5, 2.5] around xi_bar = 1, which contains xi0 = 0 (a(0) = 1.5 > 1).
    grid = np.linspace(-0.5, 2.5, 301)
    assert np.max(np.abs(a_smooth(grid)) / (w * a_prime(grid) ** 2 + 1.0)) < 1.0
    res = tune(
        lambda x: np.array([[a_smooth(x[0])]]),
        lambda x: np.array([[[a_prime(x[0])]]]),
        [0.0],
        w=w,
        target=1e-3,
        mu_min=1e-6,
        inner_ftol=1e-9,
        max_inner=60,
        max_iter=20,
        phase0=False,  # Theorem 1 is about the BMI's update law
    )
    assert res.status == "converged", res.message
    assert abs(a_smooth(res.xi[0])) < 1e-3
    # Each outer step is the update law xi+ = Q(xi) of the appendix (to the BMI's accuracy).
    x = 0.0
    for rec in res.history:
        dx = closed_form(a_smooth(x), a_prime(x), w)
        assert rec.step_norm == pytest.approx(abs(dx), abs=DXI_TOL)
        x = x + dx
    # Q has 0 < Q'(xi_bar) = 1 / (w a'^2 + 1) < 1: linear convergence to xi_bar = 1.
    assert res.xi[0] == pytest.approx(1.0, abs=1e-3)
