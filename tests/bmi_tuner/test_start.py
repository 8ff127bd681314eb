"""Phase 0 (bmi_tuner.start), the restarts, the scale-free radius and the honest statuses of tune.

The SOF problems are COMPleib plants from bench/data/sof posed as the held-out set poses them: the
Euler map A(K) = I + h (A + B K C) from K = 0.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from bmi_tuner import tune, statuses
from bmi_tuner.errors import BMICallableError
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
        # 1 + restarts runs on rho, then the last resort on the unstable log-volume (counted as one start)
        assert r.starts == restarts + 2 and not r.reached and r.rho >= 1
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
    assert "no start of 8 found" in res.message  # 2 outer iterations x (1 + 2 restarts + the log-volume run)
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


def test_project_keeps_every_evaluated_candidate_admissible():
    """``tune(project=...)``: every point at which the true Jacobian is evaluated after xi0 is the
    projection of a candidate (here onto the ball ||xi - xi*|| <= r around the planted solution, which
    holds stabilizing points), so the result is admissible and still converges."""
    from bmi_tuner.examples import planted_sof

    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.5, seed=0)
    xi_star = prob.xi_star
    r = 0.5 * float(np.linalg.norm(prob.xi0 - xi_star))  # xi0 lies outside the ball: the bound binds

    def project(x):
        d = x - xi_star
        nd = float(np.linalg.norm(d))
        return x if nd <= r else xi_star + d * (r / nd)

    seen = []

    def jacobian(x):
        seen.append(np.array(x, dtype=float))
        return prob.jacobian(x)

    res = tune(jacobian, prob.sensitivity, prob.xi0, target=0.9, max_iter=10, project=project)
    assert res.status == "converged", res.message
    assert np.linalg.norm(res.xi - xi_star) <= r * (1 + 1e-12)
    later = [x for x in seen[1:] if not np.array_equal(x, prob.xi0)]
    assert later and all(np.linalg.norm(x - xi_star) <= r * (1 + 1e-12) for x in later)


def test_a_bad_projection_is_named():
    from bmi_tuner.errors import BMIShapeError
    from bmi_tuner.examples import planted_sof

    prob = planted_sof(6, ((1, 3), (1, 3)), rho0=1.5, seed=0)
    with pytest.raises(BMIShapeError, match="project"):
        tune(prob.jacobian, prob.sensitivity, prob.xi0, target=0.9, project=lambda x: x[:-1])
    with pytest.raises(BMICallableError, match="project"):
        tune(prob.jacobian, prob.sensitivity, prob.xi0, target=0.9, project=3.0)


@pytest.mark.parametrize("m", [1, 2])
def test_unstable_volume_value_and_gradient(m):
    """sum of log(|lambda| / g) over the eigenvalues above g, and its gradient against central
    differences (the Schur/Sylvester form), for one factor and for a product of two."""
    from bmi_tuner.start import LinearizedUnstableVolume

    rng = np.random.default_rng(3 + m)
    n, p, g = 7, 5, 0.9
    F = [rng.normal(size=(n, n)) for _ in range(m)]
    S = [rng.normal(size=(p, n, n)) for _ in range(m)]
    fn = LinearizedUnstableVolume(F, S, g)
    d = 0.1 * rng.normal(size=p)
    f, grad = fn(d)
    P = np.eye(n)
    for Fj, Sj in zip(F, S):
        P = (Fj + np.tensordot(d, Sj, axes=1)) @ P
    lam = np.abs(np.linalg.eigvals(P))
    assert f == pytest.approx(np.sum(np.log(lam[lam > g] / g)), rel=1e-12)
    # central differences with h = 1e-6: truncation O(h^2 f''') ~ 1e-11, rounding ~ 1e-16 / h = 1e-10
    h = 1e-6
    for _ in range(3):
        z = rng.normal(size=p)
        z /= np.linalg.norm(z)
        fd = (fn(d + h * z)[0] - fn(d - h * z)[0]) / (2 * h)
        assert grad @ z == pytest.approx(fd, rel=1e-6, abs=1e-8)
    # zero (and a zero gradient) once every eigenvalue is inside the circle of radius g
    small = LinearizedUnstableVolume([0.1 * F[0] / np.max(np.abs(np.linalg.eigvals(F[0])))], [S[0]], g)
    f0, g0 = small(np.zeros(p))
    assert f0 == 0.0 and not np.any(g0)


def test_log_volume_moves_a_coalesced_cluster():
    """A local minimum of rho where the eigenvalues coalesce: A(d) = J + d1 E1 + d2 E2 with J a 2x2 Jordan
    block at 1.2. rho's gradient is unbounded at d = 0; the log-volume (log |det| of the block) has the
    finite gradient (tr(J^-1 E1), tr(J^-1 E2)); and phase 0 from that point reaches the goal."""
    from bmi_tuner.start import LinearizedUnstableVolume

    J = np.array([[1.2, 1.0], [0.0, 1.2]])
    E = np.array([[[1.0, 0.0], [0.0, 0.0]], [[0.0, 0.0], [1.0, 0.0]]])
    vol = LinearizedUnstableVolume([J], [E], 0.5)
    f, g = vol(np.zeros(2))
    assert f == pytest.approx(2 * np.log(1.2 / 0.5))
    np.testing.assert_allclose(g, [np.trace(np.linalg.solve(J, E[0])), np.trace(np.linalg.solve(J, E[1]))], rtol=1e-8)
    r = lower_radius([J], [E], goal=0.5, restarts=0)
    assert r.reached and r.rho < 0.5


def test_stagnation_restart_rule_and_perturbation():
    """The outer iteration's stagnation rule (rho down by < 1 % over 5 iterations, above the target) and
    its restart: a seeded perturbation of the best iterate of length 0.01 max(1, ||xi||), projected,
    with the best iterate kept; three restarts at most."""
    import time as _time

    from bmi_tuner import algorithm as alg
    from bmi_tuner.algorithm import IterationRecord, _Outer

    A0 = np.diag([0.9, 0.2])

    def factors(x, where):
        return [A0 + np.diag([0.01 * float(np.sum(x)), 0.0])]

    o = dict(m=1, target=0.5, time_limit=None, seed=0, verbose=0, progress=None, project=lambda x: np.clip(x, -5, 5))
    run = _Outer(factors, None, np.full(4, 2.0), o, _time.perf_counter())
    rho0 = run.rho

    def rec(rho_start, rho):
        return IterationRecord(len(run.history), rho_start, rho, rho, 0.0, 0.0, 0.0, 0, 0, 0.0, 0.0, "", "local_optimum", np.nan, 0, 1.0)

    for _ in range(4):
        run.history.append(rec(rho0, rho0))
    assert not run.stagnated()  # 4 < 5 iterations in the window
    run.history.append(rec(rho0, rho0))
    assert run.stagnated()
    xi_before = run.xi.copy()
    assert run.restart()
    step = run.xi - xi_before
    assert np.linalg.norm(step) == pytest.approx(alg._RESTART_SCALES[0] * np.linalg.norm(xi_before))
    assert run.best[2] == rho0 and np.array_equal(run.best[0], xi_before)
    assert not run.stagnated()  # a new window starts at the restart
    # deterministic: the same seed gives the same perturbation
    run2 = _Outer(factors, None, np.full(4, 2.0), o, _time.perf_counter())
    run2.history.extend(run.history)
    assert run2.restart() and np.array_equal(run2.xi, run.xi)
    # a result after a restart that ended worse returns the best iterate
    run.rho = rho0 + 0.05
    res = run.finish("max_iter", "out of iterations")
    assert res.spectral_radius == rho0 and np.array_equal(res.xi, xi_before) and "stagnation restart" in res.message
    # at most len(_RESTART_SCALES) restarts
    run3 = _Outer(factors, None, np.full(4, 2.0), o, _time.perf_counter())
    run3.restarts = len(alg._RESTART_SCALES)
    run3.history.extend([rec(rho0, rho0)] * 5)
    assert not run3.stagnated()
