"""Phase 0 (bmi_tuner.start), the restarts, the scale-free radius and the honest statuses of tune.

The SOF problems are COMPleib plants from bench/data/sof posed as the held-out set poses them: the
Euler map A(K) = I + h (A + B K C) from K = 0.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from bmi_tuner import tune, statuses
from bmi_tuner.start import LinearizedRadius, lower_radius

DATA = Path(__file__).resolve().parents[2] / "bench" / "data" / "sof"
#: Euler step of the posed problems (as in bench/sof_benchmark.py).
H = 1e-2
#: Central differences of a smooth eigenvalue modulus with step 1e-6: truncation ~1e-12, rounding ~1e-10.
FD_TOL = 1e-6


def sof(name):
    rec = json.loads((DATA / f"{name}.json").read_text())
    A, B, C = (np.array(rec[k], dtype=float) for k in ("A", "B", "C"))
    basis = np.einsum("ai,jb->ijab", B, C).reshape(B.shape[1] * C.shape[0], A.shape[0], A.shape[0])
    n = A.shape[0]
    return A, basis, (lambda xi: np.eye(n) + H * (A + np.tensordot(xi, basis, axes=1))), (lambda xi: H * basis)


def abscissa(A, basis, xi):
    return float(np.max(np.linalg.eigvals(A + np.tensordot(xi, basis, axes=1)).real))


@pytest.mark.parametrize("m", [1, 2])
def test_radius_gradient_matches_finite_differences(m):
    rng = np.random.default_rng(m)
    n, p = 5, 7
    F = [rng.normal(size=(n, n)) for _ in range(m)]
    S = [rng.normal(size=(p, n, n)) for _ in range(m)]
    fn = LinearizedRadius(F, S)
    d = 0.1 * rng.normal(size=p)
    f, g = fn(d)
    P = F[0] + np.tensordot(d, S[0], axes=1)
    for j in range(1, m):
        P = (F[j] + np.tensordot(d, S[j], axes=1)) @ P
    assert f == pytest.approx(np.max(np.abs(np.linalg.eigvals(P))), rel=1e-12)
    step = 1e-6
    fd = np.array([(fn(d + step * e)[0] - fn(d - step * e)[0]) / (2 * step) for e in np.eye(p)])
    np.testing.assert_allclose(g, fd, atol=FD_TOL * max(1.0, np.abs(g).max()))


def test_phase0_makes_an_euler_sof_problem_schur_and_is_deterministic():
    A, basis, jac, sens = sof("AC11")  # open loop alpha = +5.45
    xi0 = np.zeros(basis.shape[0])
    r1 = lower_radius([jac(xi0)], [sens(xi0)], goal=0.999)
    r2 = lower_radius([jac(xi0)], [sens(xi0)], goal=0.999)
    assert r1.rho0 > 1 and r1.reached and r1.rho < 0.999
    np.testing.assert_array_equal(r1.d, r2.d)  # seeded: the same run twice
    # the linearization is exact for an affine problem: the true Jacobian has the same radius
    assert np.max(np.abs(np.linalg.eigvals(jac(r1.d)))) == pytest.approx(r1.rho, rel=1e-9)
    assert abscissa(A, basis, r1.d) < 0


def test_restarts_are_counted_and_bounded():
    A, basis, jac, sens = sof("NN3")  # SISO, no stabilizing gain exists (a 1-D scan: alpha >= 2.13)
    xi0 = np.zeros(basis.shape[0])
    for restarts in (0, 3):
        r = lower_radius([jac(xi0)], [sens(xi0)], goal=0.999, restarts=restarts, seed=1)
        assert r.starts == restarts + 1 and not r.reached and r.rho >= 1
        assert r.rho <= r.rho0  # the best point is kept


def test_radius_bound_is_respected():
    A, basis, jac, sens = sof("AC11")
    xi0 = np.zeros(basis.shape[0])
    free = lower_radius([jac(xi0)], [sens(xi0)], goal=0.999)
    bound = 0.5 * np.linalg.norm(free.d)
    r = lower_radius([jac(xi0)], [sens(xi0)], goal=0.999, radius=bound)
    assert np.linalg.norm(r.d) <= bound * (1 + 1e-12)
    assert r.rho < r.rho0


@pytest.mark.parametrize("name", ["REA1", "HE1", "NN1"])
def test_tune_stabilizes_euler_sof_problems_from_zero(name):
    """The held-out call: tune(jacobian, sensitivity, xi0, max_iter=30, time_limit=20) from K = 0."""
    A, basis, jac, sens = sof(name)
    res = tune(jac, sens, np.zeros(basis.shape[0]), max_iter=30, time_limit=20)
    assert abscissa(A, basis, res.xi) < -1e-6, res.message
    assert res.status in statuses.STATUSES
    assert all(r.bmi_status in statuses.BMI_STATUSES for r in res.history)


def test_no_start_found_is_reported_as_infeasible_with_the_count():
    A, basis, jac, sens = sof("NN3")
    res = tune(jac, sens, np.zeros(basis.shape[0]), max_iter=2, restarts=2)
    assert res.status == statuses.INFEASIBLE
    assert "no start of 6 found" in res.message  # 2 outer iterations x (1 + 2 restarts)
    assert res.spectral_radius >= 1 and res.spectral_radius <= res.history[0].rho_start
    assert all(r.bmi_status == statuses.PHASE0 and r.inner_iterations == 0 for r in res.history)


def test_paper_only_from_a_far_start_versus_phase0():
    """Seed 1 puts the planted solution 14.7 from xi0: the BMI alone spends its whole first BMI in phase 1
    and ends it without a certificate (mu < 0; before the direct conic form and the conditioning repair
    it stalled there for good, now the uncertified step happens to land below the target); with phase 0
    the same call converges in fewer SDPs."""
    from bmi_tuner.examples import planted_sof

    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.5, seed=1)
    paper = tune(prob.jacobian, prob.sensitivity, prob.xi0, phase0=False)
    res = tune(prob.jacobian, prob.sensitivity, prob.xi0)
    first = paper.history[0]
    assert first.mu < 0 and first.phase1_iterations == first.inner_iterations
    assert res.status == statuses.CONVERGED, res.message
    assert res.history[0].phase0_starts >= 1
    assert sum(r.inner_iterations for r in res.history) < sum(r.inner_iterations for r in paper.history)


@pytest.mark.parametrize("scale", [1e-3, 1e3])
def test_scale_free_default_with_phase0(scale):
    """xi' = scale * xi is the same problem: the default (no trust radius given) converges for both
    scalings and phase 0 reaches the same radius (BFGS is invariant to a scaling of its variable)."""
    from bmi_tuner.examples import planted_sof

    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.5, seed=0)
    ref = tune(prob.jacobian, prob.sensitivity, prob.xi0)
    res = tune(lambda x: prob.jacobian(x / scale), lambda x: prob.sensitivity(x / scale) / scale, scale * prob.xi0)
    assert ref.status == res.status == statuses.CONVERGED
    assert res.history[0].phase0_rho == pytest.approx(ref.history[0].phase0_rho, rel=1e-6)


def test_statuses_are_constants_and_include_the_inner_ones():
    from bmi_tuner import algorithm

    assert algorithm.STATUSES == statuses.STATUSES
    assert {"converged", "max_iter", "stalled", "infeasible", "solver_failed", "evaluation_failed", "time_limit"} == set(statuses.STATUSES)
    for inner in ("local_optimum", "max_inner", "bmi_time_limit", "phase1_incomplete", "phase0", "refine"):
        assert inner in statuses.BMI_STATUSES


def test_bad_new_options_are_typed_errors():
    from bmi_tuner import BMIOptionError

    A, basis, jac, sens = sof("NN1")
    with pytest.raises(BMIOptionError, match="restarts"):
        tune(jac, sens, np.zeros(basis.shape[0]), restarts=-1)
    with pytest.raises(BMIOptionError, match="seed"):
        tune(jac, sens, np.zeros(basis.shape[0]), seed=1.5)
    with pytest.raises(BMIOptionError, match="phase0"):
        tune(jac, sens, np.zeros(basis.shape[0]), phase0="yes")
