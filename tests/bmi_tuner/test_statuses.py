"""Every way of stopping is named in the status and explained in the message (never a silent iterate)."""

import numpy as np
import pytest

import bmi_tuner._sdp as sdp_mod
from bmi_tuner import tune
from bmi_tuner.examples import planted_sof
from bmi_tuner.linalg import spectral_radius


@pytest.fixture()
def small():
    return planted_sof(6, ((1, 3), (1, 3)), rho0=1.5, seed=0)


def test_clarabel_as_primary_solver(small):
    res = tune(small.jacobian, small.sensitivity, small.xi0, solver="clarabel", fallback_solver=None, phase0=False)
    assert res.status == "converged", res.message
    assert all("fallback" not in r.solver_status for r in res.history)


def _failing_for(name, monkeypatch):
    real = sdp_mod.LinearizedSDP.solve

    def solve(self, solver, warm_start=True):
        if solver in name:
            return sdp_mod.SDPSolution(None, None, np.nan, np.nan, "error: forced failure (test)", solver, 0.0)
        return real(self, solver, warm_start)

    monkeypatch.setattr(sdp_mod.LinearizedSDP, "solve", solve)


def test_fallback_solver_is_used_and_reported(small, monkeypatch):
    _failing_for(("SCS",), monkeypatch)
    res = tune(small.jacobian, small.sensitivity, small.xi0, phase0=False)
    assert res.status == "converged", res.message
    assert "CLARABEL fallback after SCS" in res.history[0].solver_status
    # each round costs two solves (the failed one and the fallback)
    assert res.history[0].inner_iterations % 2 == 0


def test_both_solvers_failing_is_solver_failed(small, monkeypatch):
    _failing_for(("SCS", "CLARABEL"), monkeypatch)
    res = tune(small.jacobian, small.sensitivity, small.xi0, phase0=False)
    assert res.status == "solver_failed"
    assert "forced failure" in res.message and "last accepted iterate" in res.message
    np.testing.assert_array_equal(res.xi, small.xi0)


def test_time_limit(small):
    # a target it cannot reach in one iteration: a fast machine converged on the default one within 1 ms
    res = tune(small.jacobian, small.sensitivity, small.xi0, time_limit=1e-3, target=1e-9)
    assert res.status == "time_limit" and "time limit" in res.message
    assert res.spectral_radius == pytest.approx(spectral_radius(small.jacobian(res.xi)))


def test_nan_after_a_step_is_evaluation_failed(small):
    calls = {"n": 0}

    def jac(xi):
        calls["n"] += 1
        return small.jacobian(xi) if calls["n"] == 1 else np.full((6, 6), np.nan)

    res = tune(jac, small.sensitivity, small.xi0)
    assert res.status == "evaluation_failed" and "non-finite" in res.message
    np.testing.assert_array_equal(res.xi, small.xi0)


def test_max_iter(small):
    res = tune(small.jacobian, small.sensitivity, small.xi0, max_iter=1, target=0.1)
    assert res.status == "max_iter" and "max_iter = 1" in res.message
    assert res.iterations == 1 and res.spectral_radius == res.history[-1].rho


# -- time limits and the one-off SDP setup -------------------------------------------------------------
#: bmi_time_limit of these tests, s: far below the slowed-down setup (0.6 s) and above one small solve.
_BMI_LIMIT = 0.3


def test_slow_sdp_setup_is_not_charged_to_the_bmi_time_limit(small, monkeypatch):
    """A one-off SDP setup longer than bmi_time_limit used to end the first BMI before its first solve,
    and its mu <= 0 (the start) was reported as "infeasible" (seen at n = 28, p = 275 with cvxpy's
    canonicalization). The setup is now setup time, and a BMI always solves at least one SDP."""
    import time

    import bmi_tuner._bmi as bmi_mod

    class SlowSetup(sdp_mod.LinearizedSDP):
        def __init__(self, *a, **k):
            time.sleep(2 * _BMI_LIMIT)
            super().__init__(*a, **k)

    monkeypatch.setattr(bmi_mod, "LinearizedSDP", SlowSetup)
    res = tune(small.jacobian, small.sensitivity, small.xi0, phase0=False, bmi_time_limit=_BMI_LIMIT)
    assert res.status != "infeasible", res.message
    assert res.status == "converged", res.message
    assert res.setup_seconds >= 2 * _BMI_LIMIT
    assert all(r.inner_iterations >= 1 for r in res.history)
    # the setup is not part of any BMI's wall time
    assert res.history[0].seconds < res.setup_seconds + res.history[0].sdp_seconds


def test_bmi_time_limit_without_progress_is_stalled_not_infeasible(small, monkeypatch):
    """A BMI that spends its bmi_time_limit in phase 1 without raising mu carries no evidence of
    infeasibility: the call ends "stalled" and says why. (Negative control: the same BMI given its
    rounds instead of a time limit ends on the paper's phase-1 stall criterion.)"""
    import time

    real = sdp_mod.LinearizedSDP.solve

    def useless(self, solver, warm_start=True):
        # The current point itself as the candidate: every round is rejected (no decrease).
        sol = real(self, solver, warm_start)
        time.sleep(0.4 * _BMI_LIMIT)
        W0 = tuple(h @ h for h in self._W0h)
        return sdp_mod.SDPSolution(W0, self._point["dxi0"].copy(), sol.mu, sol.objective, sol.status, solver, sol.seconds)

    monkeypatch.setattr(sdp_mod.LinearizedSDP, "solve", useless)
    res = tune(small.jacobian, small.sensitivity, small.xi0, phase0=False, bmi_time_limit=_BMI_LIMIT)
    assert res.status == "stalled", res.message
    assert "bmi_time_limit" in res.message and "no evidence of infeasibility" in res.message
    assert res.history[0].bmi_status == "bmi_time_limit" and res.history[0].inner_iterations >= 1
    np.testing.assert_array_equal(res.xi, small.xi0)
    ctrl = tune(small.jacobian, small.sensitivity, small.xi0, phase0=False, bmi_time_limit=None)
    assert ctrl.status == "infeasible" and ctrl.history[0].bmi_status == "infeasible"


def test_kappa_bound_is_named_and_the_certificate_keeps_the_bound():
    """With a binding cond(W) <= kappa (kappa = 5 here), candidates beyond it are repaired and checked
    exactly; a BMI stopped by the bound says so ("kappa_bound") and its W still certifies rho_hat."""
    from bmi_tuner.statuses import BMI_STATUSES, KAPPA_BOUND

    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.5, seed=0)
    kappa = 5.0
    # phase0=False: the BMI alone (phase 0 solves this affine problem on the linearization, no BMI).
    res = tune(prob.jacobian, prob.sensitivity, prob.xi0, kappa=kappa, target=0.5, max_iter=6, phase0=False)
    assert KAPPA_BOUND in BMI_STATUSES
    assert any(r.bmi_status == KAPPA_BOUND for r in res.history)
    assert res.status == "converged", res.message
    ev = np.linalg.eigvalsh(res.W)
    assert ev[-1] / ev[0] <= kappa * (1 + 1e-9)
    for r in res.history:
        assert np.sqrt(1.0 - r.mu) >= r.rho_hat - 1e-9
