"""The linearized SDP assembled directly in the solvers' conic form agrees with the cvxpy reference.

``bmi_tuner._sdp.LinearizedSDP`` (what the tuner solves) writes A, b, q of ``min q.x, A x + s = b,
s in K`` itself; ``CvxpyLinearizedSDP`` states the same subproblem in cvxpy. Random instances (random
factors, sensitivities, a Lyapunov start and a point dxi0 != 0, so that every term of the LMI is
exercised) are solved both ways with the same solver, and the optimal objective, W and dxi must agree.
"""

import numpy as np
import pytest

from bmi_tuner._sdp import CvxpyLinearizedSDP, LinearizedSDP, svec_positions
from bmi_tuner.linalg import best_mu_cyclic, lyapunov_start_cyclic

#: Clarabel (interior point) at the tuner's tolerances (gap 1e-6, feasibility 1e-7): both formulations
#: reach the same optimum; measured over these instances: objective to <= 1.3e-7, mu to <= 5e-6, and dxi
#: and W, which are less well determined than the objective near a flat optimum, to <= 4e-4 relative.
CLARABEL_OBJ_TOL = 1e-6
CLARABEL_X_TOL = 1e-3
#: SCS (first-order, eps 1e-4): both end within the solver's own tolerance of the optimum, from different
#: (equivalent) data; measured: objective to <= 2.6e-5, mu to <= 4e-5, dxi and W to <= 2.3e-3 relative.
SCS_OBJ_TOL = 2e-4
SCS_X_TOL = 1e-2


def _instance(n, p, m, seed, phase):
    rng = np.random.default_rng(seed)
    F = [rng.normal(size=(n, n)) / np.sqrt(n) * 1.1 for _ in range(m)]
    S = [rng.normal(size=(p, n, n)) / np.sqrt(n * p) for _ in range(m)]
    W, _ = lyapunov_start_cyclic(F, 1e4)
    d0 = 0.05 * rng.normal(size=p)
    mu0 = best_mu_cyclic([Fj + np.tensordot(d0, Sj, axes=1) for Fj, Sj in zip(F, S)], W)
    if phase == 1:  # maximize mu (mu free), small eta weight
        kw = dict(r_dxi=0.3, r_W=0.5, w_mu=1.0, w_eta=0.05, mu_lb=mu0 - 10.0)
    else:  # the paper's objective with mu kept above a floor below mu0
        kw = dict(r_dxi=0.2, r_W=0.4, w_mu=1.0, w_eta=1.0, mu_lb=mu0 - 0.05)
    return F, S, W, d0, mu0, kw


def _solve(cls, solver, F, S, W, d0, mu0, kw):
    n, p, m = F[0].shape[0], S[0].shape[0], len(F)
    sdp = cls(n, p, 1e-7, m)
    sdp.set_outer(F, S)
    sdp.set_point(d0, W, mu0, **kw)
    return sdp.solve(solver)


@pytest.mark.parametrize("solver,obj_tol,x_tol", [("CLARABEL", CLARABEL_OBJ_TOL, CLARABEL_X_TOL),
                                                  ("SCS", SCS_OBJ_TOL, SCS_X_TOL)])
@pytest.mark.parametrize("n,p,m,seed,phase", [(4, 3, 1, 0, 1), (5, 7, 1, 1, 2), (6, 4, 1, 2, 1), (4, 5, 2, 3, 1),
                                              (3, 4, 2, 4, 2), (4, 3, 3, 5, 1)])
def test_direct_conic_form_agrees_with_cvxpy(n, p, m, seed, phase, solver, obj_tol, x_tol):
    inst = _instance(n, p, m, seed, phase)
    ref = _solve(CvxpyLinearizedSDP, solver, *inst)
    new = _solve(LinearizedSDP, solver, *inst)
    assert ref.usable and new.usable, (ref.status, new.status)
    assert new.objective == pytest.approx(ref.objective, abs=obj_tol * max(1.0, abs(ref.objective)))
    assert new.mu == pytest.approx(ref.mu, abs=obj_tol * 10 * max(1.0, abs(ref.mu)))
    scale_d = max(np.linalg.norm(ref.dxi), 0.1)
    assert np.linalg.norm(new.dxi - ref.dxi) <= x_tol * scale_d
    for Wn, Wr in zip(new.W, ref.W):
        assert np.linalg.norm(Wn - Wr) <= x_tol * np.linalg.norm(Wr)
        np.testing.assert_array_equal(Wn, Wn.T)


def test_negative_control_a_wrong_term_is_detected():
    """The agreement test can fail: dropping the E term (the sensitivities) changes the optimum."""
    F, S, W, d0, mu0, kw = _instance(5, 7, 1, 1, 1)
    ref = _solve(CvxpyLinearizedSDP, "CLARABEL", F, S, W, d0, mu0, kw)
    wrong = _solve(LinearizedSDP, "CLARABEL", F, [0.0 * Sj for Sj in S], W, d0, mu0, kw)
    assert wrong.usable
    assert abs(wrong.objective - ref.objective) > 100 * CLARABEL_OBJ_TOL


@pytest.mark.parametrize("triangle", ["lower", "upper"])
def test_svec_positions_preserve_the_trace_inner_product(triangle):
    """svec(X) . svec(Y) = trace(X Y) with the sqrt(2) scaling, for the solvers' orders."""
    N = 5
    pos = svec_positions(N, triangle)
    assert sorted(set(pos.ravel())) == list(range(N * (N + 1) // 2))
    np.testing.assert_array_equal(pos, pos.T)
    r, c = np.nonzero(np.tril(np.ones((N, N))))  # every pair once
    rng = np.random.default_rng(0)
    X, Y = rng.normal(size=(2, N, N))
    X, Y = X + X.T, Y + Y.T

    def svec(M):
        v = np.zeros(N * (N + 1) // 2)
        v[pos[r, c]] = np.where(r == c, 1.0, np.sqrt(2.0)) * M[r, c]
        return v

    assert svec(X) @ svec(Y) == pytest.approx(np.trace(X @ Y), rel=1e-12)
    # SCS: column 0 of the lower triangle comes first; Clarabel: column 0 of the upper triangle (one entry)
    if triangle == "lower":
        assert [pos[i, 0] for i in range(N)] == list(range(N))
    else:
        assert pos[0, 0] == 0 and pos[0, 1] == 1 and pos[1, 1] == 2


def test_pattern_is_built_once_and_only_values_change():
    F, S, W, d0, mu0, kw = _instance(5, 7, 1, 1, 1)
    sdp = LinearizedSDP(5, 7, 1e-7)
    sdp.set_outer(F, S)
    sdp.set_point(d0, W, mu0, **kw)
    A1, b1, q1, lay1, _, _ = sdp.data("SCS")
    sdp.set_point(2 * d0, tuple(1.5 * Wj for Wj in W), mu0, **kw)
    A2, b2, q2, lay2, _, _ = sdp.data("SCS")
    assert lay1 is lay2
    np.testing.assert_array_equal(A1.indptr, A2.indptr)
    np.testing.assert_array_equal(A1.indices, A2.indices)
    assert not np.allclose(A1.data, A2.data)
