r"""The iterative BMI algorithm of Akbari Hamed & Gregg (ACC 2016), section III, without ROS.

Outer iteration (paper, steps 1-2)
----------------------------------
At ``xi_l`` evaluate ``A = A(xi_l)`` (n, n) and its sensitivities ``A_k = dA/dxi_k`` (p, n, n), solve
the BMI (12)-(15)

    minimize  -w mu + eta
    s.t.      [[W, A_hat W], [*, (1 - mu) W]] > 0,   ||dxi||^2 < eta  (the LMI (14)),   mu > 0,
    with      A_hat = A + sum_k dxi_k A_k,  W = W^T > 0,

to a local optimum, set ``xi_{l+1} = xi_l + dxi`` and stop when ``rho(A(xi_{l+1})) < target``.

Inner method: trust-region sequential SDP with exact acceptance
---------------------------------------------------------------
Each BMI is solved by a sequence of convex SDPs (``bmi_tuner._sdp.LinearizedSDP``), one per *inner
iteration* (the ``inner_iterations`` of a history record count these convex solves, rejected ones
included). Around the current point (dxi0, W0, mu0), with ``W = W0^{1/2} (I + D) W0^{1/2}`` and
``Y = W0^{-1/2} A_hat W0^{1/2}``, the congruence by ``blkdiag(W0^{-1/2}, W0^{-1/2})`` gives the LMI
``[[I + D, Y (I + D)], [*, (1 - mu)(I + D)]] > 0``; its two bilinear terms are linearized
(``Y (I + D) ~ Y0 + Y0 D + E`` with E the step of Y, ``(1 - mu)(I + D) ~ (1 - mu) I + (1 - mu0) D``)
and the step is confined to the trust region ``||dxi - dxi0||^2 / r_xi^2 + ||D||_F^2 / r_W^2 <= 1``
(``r_W < 1`` keeps ``I + D > 0``). The linear objective and the LMI (14), written as the equivalent
second-order cone ``sum_squares(dxi) <= eta``, are exact.

The SDP's point is only a candidate. Its exact value is computed without linearization: for the
candidate (dxi, W) the largest feasible mu is ``1 - ||W^{-1/2} A_hat W^{1/2}||_2^2``
(:func:`bmi_tuner.linalg.best_mu_for_W`), minus the margin ``eps``. A candidate is accepted iff it
lowers the exact objective, keeps ``cond(W) <= kappa`` and (once feasible) keeps mu above the floor;
so every accepted iterate is a strictly feasible point of the true BMI and the objective decreases
monotonically. The trust region doubles after a good step (ratio of actual to predicted decrease
> 0.5 at the boundary), halves after a poor one (< 0.25) and shrinks by 4 after a rejection.

Phases. The start point is ``dxi = 0`` with the Lyapunov matrix of ``A / gamma``
(:func:`bmi_tuner.linalg.lyapunov_start`, or the previous outer iteration's W if it certifies a
larger mu). If its mu is below ``mu_min`` (the numerical form of the constraint mu > 0, see below;
always the case when ``rho(A) >= 1``), a *phase 1* runs first: the same SDP with objective
``-mu + c eta / r0^2`` and mu free, with r0 the initial trust radius (the natural unit of a step)
and c = 0.02 (the eta term keeps dxi from wandering; c is divided by 10
each time phase 1 stalls, i.e. 3 consecutive rounds raise mu by less than 1e-3, down to 1e-6), until
mu >= ``mu_min``; the step that crosses the floor is cut back (bisection on the exact mu) to where
mu = 1.5 mu_min, so phase 2 starts with a short dxi. If phase 1 stalls with mu <= 0 at the smallest
c, the local search found no dxi with ``rho(A_hat) < 1``: the outer algorithm stops with status
``"infeasible"`` (as in the paper: "in case the BMI optimization is not feasible, the search process
is not successful and the algorithm terminates"). If phase 1 merely runs out of its budget
(``max_inner`` solves or ``bmi_time_limit``) while mu is still rising, the step is taken and the next
outer iteration resumes the search (record status ``"phase1_incomplete"``). *Phase 2* minimizes the paper's objective
``-w mu + eta`` with mu kept above the floor ``min(mu_min, mu at the start of phase 2)``; the SDP
asks for ``mu >= 1.5 * floor`` so that linearization errors leave the exact mu above the floor.

Each accepted step is also tried 2, 4 and 8 times longer (kept while the exact objective keeps
falling), and a rejected full step is retried at 1/2 and 1/4 before the round counts as rejected;
these exact checks cost an eigendecomposition each, no SDP.

Stopping rule of a BMI (phase 2): an accepted step whose decrease of the exact objective is below
``inner_ftol * max(1, |f|)`` (default 1e-2: the outer iteration re-linearizes anyway), or a
predicted decrease below ``1e-2 * inner_ftol * max(1, |f|)`` (``"local_optimum"``); a trust region
collapsed below 1e-9 (``"stalled"``); ``max_inner`` convex solves (``"max_inner"``, default 30);
``bmi_time_limit`` seconds (``"bmi_time_limit"``, default 5 s); or the call's ``time_limit``
(``"time_limit"``). The last accepted point is returned in every case; in phase 2 it is a strictly
feasible point of the BMI. The outer iteration stops with status ``"stalled"`` when a BMI returns
``dxi ~ 0`` while rho is still above the target (a fixed point of the iteration).

Why this method (measured at n = 18, p = 78 on the 2-core machine, see bench/bench_bmi_generic.py)
----------------------------------------------------------------------------------------------
* The convex-concave inner approximation (Dinh et al. 2012) keeps every iterate feasible, but its
  Schur-complement form of the cross terms needs a 4n x 4n LMI: 3.5 s per Clarabel solve; with
  cheap isotropic (Frobenius) bounds instead it needed 40+ rounds per BMI, the bounds on the W step
  throttling the dxi step.
* Alternating W (closed-form Lyapunov solution) and (dxi, mu) (an exact SDP for fixed W) stalls:
  the W that certifies the current mu best leaves the dxi step almost no room (+0.01 in mu per
  round).
* Linearizing with a trust region and checking every candidate exactly keeps the monotone,
  always-feasible behaviour of the inner approximation (through the exact acceptance test rather
  than by construction) and converges in 10-25 rounds per BMI.

Strict inequalities and scaling
-------------------------------
* LMI (13) is imposed as ``>= eps * I`` in the normalized coordinates (which implies ``>= eps * I``
  in the original ones because W >= I); the reported mu is the exact supremum for the final W minus
  ``eps``, so (13) holds strictly.
* ``mu > 0`` becomes ``mu >= mu_min`` (default ``mu_min = 1 - target^2``, capped at 0.99: then a
  solution of the linearized problem has ``rho(A_hat) <= sqrt(1 - mu) <= target``; pass
  ``mu_min=1e-6`` for the paper's plain mu > 0, with which a BMI started at ``0 < rho < 1`` only
  trades mu against ``||dxi||^2`` with weight w). A phase 1 that stalls with ``0 < mu < mu_min``
  leads to phase 2 with the floor at that mu.
* (14) ``[[I, dxi], [*, eta]] > 0`` is equivalent to ``eta > ||dxi||^2``; at the optimum eta equals
  ``||dxi||^2`` and is reported as such.
* W: (13) is homogeneous in W, so ``W >= I`` is a normalization (restored by dividing by its
  smallest eigenvalue after each step), and ``cond(W) <= kappa`` is a genuine restriction
  (configurable, default 1e4). It also bounds the transient: with ``V(x) = x^T W^{-1} x``,
  ``||A_hat^k||_2 <= sqrt(kappa) (1 - mu)^{k/2}``.

Product-structured Jacobians (period-two gaits): :func:`tune_product` takes the step Jacobians
``A_1, ..., A_m`` (``A = A_m ... A_1``) and their sensitivities, uses one Lyapunov matrix per step and
one LMI per step, ``[[W_{j+1}, A_hat_j W_j], [*, (1 - mu) W_j]] > 0`` (cyclically), certifying
``rho(A) <= (1 - mu)^{m/2}``; everything above applies with W read as the tuple (W_1, ..., W_m)
(jointly normalized, joint condition number <= kappa). The start is the block-diagonal solution of
the Lyapunov equation of the lifted block-cyclic matrix (:func:`bmi_tuner.linalg.lyapunov_start_cyclic`).
:func:`tune` is the case m = 1 (same code).

Speed: the SDP is assembled directly in the conic solver's standard form
(:class:`bmi_tuner._sdp.LinearizedSDP`): the sparsity pattern of its data is computed once per call of
:func:`tune` (``setup_seconds``, milliseconds) and each convex solve only writes the entries of A, b and
q; the step is solved for in trust-region units (``dxi = dxi0 + r_xi u``), which cut SCS's iterations
2.8x at p = 312. The cvxpy statement of the same subproblem (:class:`bmi_tuner._sdp.CvxpyLinearizedSDP`)
is the reference it is tested against; its DPP canonicalization, with one (n^2, p) parameter of
sensitivities, had cost 18-28 s at n = 18, p = 312 and minutes at n = 36, p = 325. The default solver
is SCS, warm-started from the previous round (0.05-0.1 s per SDP at n = 18, p = 78; 0.3-1 s of CPU at
n = 17..28, p = 275..312); Clarabel, the fallback, is an interior-point method (more accurate, 1-2 s per
SDP at n = 18 and ~20 s at n = 28: the dense Hessian block of the PSD cone of order 2n in its KKT
system), so its BMIs usually end on ``bmi_time_limit``. Either is safe because of the exact acceptance
test.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import cvxpy as cp
import numpy as np

from . import _validate as v
from . import statuses as st
from ._bmi import BMISolver, _lin
from .linalg import best_mu_cyclic, lyapunov_start_cyclic, product, spectral_radius
from .start import DEFAULT_SEED, lower_radius, natural_scale, LinearizedRadius

#: Outer-loop statuses (re-exported from :mod:`bmi_tuner.statuses`, which also lists the inner ones).
STATUSES = st.STATUSES
BMI_STATUSES = st.BMI_STATUSES

_SOLVERS = {"CLARABEL": cp.CLARABEL, "SCS": cp.SCS}

#: Relative step below which the outer iteration is at a fixed point (status 'stalled').
_STEP_STALLED = 1e-9
#: The default mu_min = 1 - target^2 is capped so that a tiny target still leaves a usable floor.
_MU_MIN_DEFAULT_CAP = 0.99
#: Phase 0 runs while rho(A) >= target and aims at ``target - _PHASE0_MARGIN * (1 - target)`` on the
#: linearization (a margin for its error, scaled by the distance of the target from the stability
#: boundary). Measured on the 100 intuitive starts of the biped: with the goal at the stability boundary
#: (1 - 1e-3) instead, the BMIs that followed ended on local optima a few percent below the current
#: rho, and 37 of 100 starts reached rho < 0.5 in 10 iterations.
_PHASE0_MARGIN = 0.02
#: Eigendecomposition budget of phase 0 per outer iteration (each costs O(n^3 + p n^2)).
_PHASE0_MAX_EVALS = 3000
#: Outer line search on the TRUE Jacobian: a step that does not lower rho(A(xi)) is retried at these
#: fractions; the outer radius (a bound on ||dxi|| for phase 0 and the BMI's first trust radius)
#: becomes the accepted length, or 1/8 of the step if none was accepted.
_OUTER_BACKTRACK = (0.5, 0.25)
#: Stagnation restarts of the outer iteration: when rho(A(xi)) fell by less than 1 % over the last 5 outer
#: iterations (and is still above the target), the iteration restarts from a seeded random perturbation
#: of the best iterate of length 0.01, 0.03, 0.1 times max(1, ||xi||) (at most 3 restarts), and the best
#: iterate is what is returned. Measured on the biped's intuitive starts: the rule fired on none of the 97
#: that converged without it, and at start 64's local minimum (rho 0.7298, five eigenvalues of that
#: modulus) every perturbation of length 0.02-0.2 led to rho < 0.5 within 3-5 iterations.
_STAGNATION_WINDOW, _STAGNATION_RATIO = 5, 0.99
_RESTART_SCALES = (0.01, 0.03, 0.1)
_OUTER_REJECT_SHRINK = 0.125

@dataclass(frozen=True)
class IterationRecord:
    """One outer iteration of :func:`tune`.

    Attributes
    ----------
    iteration : int
        Outer iteration index l (0-based).
    rho_start : float
        ``rho(A(xi_l))`` before the step.
    rho : float
        ``rho(A(xi_{l+1}))`` of the TRUE Jacobian after the step (``rho_start`` if no step was taken).
    rho_hat : float
        ``rho(A_hat(xi_l, dxi))`` of the linearized Jacobian at the BMI solution.
    mu, eta : float
        BMI solution (``sqrt(1 - mu) >= rho_hat`` is the certified bound; ``eta = ||dxi||^2``).
    step_norm : float
        ``||dxi||_2``.
    inner_iterations : int
        Convex SDP solves of this BMI (both phases, rejected candidates and fallback solves included).
    phase1_iterations : int
        Of which in phase 1.
    seconds : float
        Wall time of the BMI (SDPs and exact checks), excluding the user's jacobian/sensitivity calls.
    sdp_seconds : float
        Wall time inside ``problem.solve`` (cvxpy parameter update + solver).
    solver_status : str
        cvxpy status of the last convex solve of this BMI (``"optimal"``, ``"optimal_inaccurate"``,
        ...; an inaccurate point is only ever used after the exact check), followed by
        ``"(CLARABEL fallback after SCS: <status>)"`` if that solve came from the fallback solver, or
        by the number of rounds that needed the fallback.
    bmi_status : str
        Why the BMI stopped: ``"local_optimum"``, ``"stalled"``, ``"max_inner"``, ``"bmi_time_limit"``, ``"time_limit"``,
        ``"infeasible"``, ``"solver_failed"``, or ``"phase1_incomplete"``: phase 1 used all
        ``max_inner`` SDPs while mu was still <= 0 but rising; the step was taken anyway (it lowers
        the certified bound of A_hat) and the next outer iteration continues the search; or
        ``"phase0"``: phase 0 alone reached the target on the linearization and the true Jacobian
        confirmed it (no SDP was needed; mu is then that of the Lyapunov matrix of A_hat). The
        constants are in :mod:`bmi_tuner.statuses`.
    phase0_rho : float
        ``rho(A_hat)`` at the end of phase 0 (NaN if phase 0 did not run, i.e. rho(A) was already
        below ``max(target, 0.999)``).
    phase0_starts : int
        BFGS runs of phase 0 (1 + perturbed restarts; 0 if it did not run).
    step_fraction : float
        Fraction of the BMI's dxi taken by the outer line search on the true Jacobian (1: the whole
        step; 0: none lowered rho(A), the outer radius shrinks and the iteration is repeated).
    """

    iteration: int
    rho_start: float
    rho: float
    rho_hat: float
    mu: float
    eta: float
    step_norm: float
    inner_iterations: int
    phase1_iterations: int
    seconds: float
    sdp_seconds: float
    solver_status: str
    bmi_status: str
    phase0_rho: float = math.nan
    phase0_starts: int = 0
    step_fraction: float = 1.0


@dataclass(frozen=True)
class TuneResult:
    """Outcome of :func:`tune`.

    Attributes
    ----------
    xi : (p,) array
        The returned parameters: the last accepted iterate (``xi0`` if no step was taken). For status
        ``"infeasible"`` this is the iterate at which the BMI had no feasible point.
    spectral_radius : float
        ``rho(jacobian(xi))`` of the TRUE Jacobian at ``xi``.
    status : str
        One of ``"converged"`` (rho < target), ``"max_iter"``, ``"stalled"`` (the BMI returned
        dxi ~ 0 while rho >= target: a fixed point of the iteration), ``"infeasible"``,
        ``"solver_failed"``, ``"evaluation_failed"`` (jacobian/sensitivity returned NaN/inf at an
        iterate), ``"time_limit"``.
    message : str
        What happened, in words.
    iterations : int
        Outer iterations performed (BMIs solved).
    history : tuple of IterationRecord
    elapsed : float
        Total wall time (s), including the user's callables.
    target : float
    W : (n, n) array, tuple of m (n, n) arrays (:func:`tune_product`), or None
        Lyapunov matrix (matrices) of the last BMI solved, certifying ``rho_hat``; None if none was
        solved.
    setup_seconds : float
        One-time cost of building the SDP (its sparsity pattern; not included in any record's
        ``seconds``; included in ``elapsed``).
    """

    xi: np.ndarray
    spectral_radius: float
    status: str
    message: str
    iterations: int
    history: tuple = field(default_factory=tuple)
    elapsed: float = 0.0
    target: float = float("nan")
    W: np.ndarray | None = None
    setup_seconds: float = 0.0

    @property
    def converged(self) -> bool:
        return self.status == "converged"


def format_record(r: IterationRecord) -> str:
    """One progress line for an outer iteration."""
    p0 = "" if r.phase0_starts == 0 else f"phase 0 rho_hat {r.phase0_rho:.4f} ({r.phase0_starts} start(s)), "
    frac = "" if r.step_fraction == 1.0 else f", step x{r.step_fraction:g}"
    return (
        f"[bmi] iter {r.iteration}: rho {r.rho_start:.4f} -> {r.rho:.4f} ({p0}rho_hat {r.rho_hat:.4f}, mu {r.mu:.4g}, "
        f"||dxi|| {r.step_norm:.3g}{frac}, {r.inner_iterations} SDPs, {r.seconds:.2f} s, {r.bmi_status})"
    )


def _insensitive_unstable_modes(A, S, tol=1e-9) -> list:
    """Eigenvalues of A with |lambda| >= 1 whose first-order sensitivity to every xi_k is ~0."""
    lam, VR = np.linalg.eig(A)
    try:
        VL = np.linalg.inv(VR).conj().T
    except np.linalg.LinAlgError:
        return []
    scale = 1.0 + max(float(np.max(np.abs(S))) if S.size else 0.0, float(np.max(np.abs(A))))
    out = []
    for i in np.flatnonzero(np.abs(lam) >= 1.0):
        u, vl = VR[:, i], VL[:, i]
        dl = np.array([vl.conj() @ Sk @ u for Sk in S]) / (vl.conj() @ u)
        if np.max(np.abs(dl)) <= tol * scale * np.linalg.norm(u) * np.linalg.norm(vl):
            out.append(complex(lam[i]))
    return out


def tune(
    jacobian: Callable[[np.ndarray], np.ndarray],
    sensitivity: Callable[[np.ndarray], np.ndarray],
    xi0,
    *,
    w: float = 1.0,
    max_iter: int = 10,
    target: float = 1.0 - 1e-3,
    mu_min: float | None = None,
    kappa: float = 1e4,
    eps: float = 1e-7,
    max_inner: int = 30,
    inner_ftol: float = 1e-2,
    trust_radius: float | None = None,
    solver: str = "SCS",
    fallback_solver: str | None = "CLARABEL",
    bmi_time_limit: float | None = 5.0,
    time_limit: float | None = None,
    progress: Callable[[IterationRecord], None] | None = None,
    verbose: bool | int = False,
    phase0: bool = True,
    restarts: int = 5,
    seed: int = DEFAULT_SEED,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
) -> TuneResult:
    """Tune xi so that the Jacobian A(xi) of a return map becomes Schur stable (iterative BMI).

    See the module docstring for the method, its stopping rules and numerical margins.

    Parameters
    ----------
    jacobian : callable
        ``jacobian(xi) -> (n, n) ndarray``, the Jacobian ``A(xi)`` of the Poincaré map at its
        (xi-invariant) fixed point.
    sensitivity : callable
        ``sensitivity(xi) -> (p, n, n) ndarray`` with ``[k] = dA/dxi_k`` at ``xi``.
    xi0 : (p,) array_like
        Starting parameters.
    w : float, > 0
        Weight of mu in the BMI objective ``-w mu + eta`` (paper's w).
    max_iter : int, >= 1
        Maximum number of outer iterations (BMIs).
    target : float in (0, 1]
        Stop when ``rho(A(xi)) < target``. Default ``1 - 1e-3``.
    mu_min : float in (0, 1) or None
        The numerical form of the constraint mu > 0: phase 1 runs until mu >= mu_min, phase 2 keeps
        mu above it. None: ``1 - target**2`` capped at 0.99 (a solution of the linearized problem then
        meets the target); ``1e-6`` gives the paper's plain mu > 0.
    kappa : float, > 1
        Bound on the condition number of W (``I <= W <= kappa I``).
    eps : float, > 0
        Margin of the strict LMI (13).
    max_inner : int, >= 1
        Maximum convex SDP solves per BMI.
    inner_ftol : float, > 0
        Relative decrease of the BMI objective below which a BMI is considered solved.
    trust_radius : float, > 0, or None
        Initial trust radius for ``||dxi - dxi0||`` in each BMI (units of xi). None (default,
        scale-free): the length of phase 0's step or of the last accepted outer step, at least the
        step that can change A by about ``max(rho(A), 1)`` (``max(rho(A), 1) / ||[vec A_k]||_2``) and
        at most the outer radius; none of these depends on how xi is scaled.
    solver, fallback_solver : {"SCS", "CLARABEL"}, fallback may be None
        Conic solver, and the one retried when the first returns no usable point. SCS (first-order,
        warm-started) is the default because it is 6-8x faster here than Clarabel (interior point),
        see :mod:`bmi_tuner._sdp`; its lower accuracy is harmless since candidates are checked exactly.
    bmi_time_limit : float or None
        Wall-time budget (s) of one BMI's convex rounds, checked between convex solves (so it can be
        exceeded by one solve, ~0.1-0.3 s at n = 18) and only after the first one: the one-off setup of
        the SDP is not counted (``TuneResult.setup_seconds``), and phase 0 before a BMI has a budget of
        the same length of its own. Like ``max_inner`` it only ends that BMI: its last accepted point is
        used and the outer iteration goes on; a BMI that ran out of it in phase 1 without raising mu
        ends the call as ``"stalled"`` (never ``"infeasible"``: running out of time is no evidence).
        Default 5 s, the performance requirement; typical BMIs at n = 18, p = 78 take 1-2 s and end on
        their own stopping rule. None: no cap (deterministic runs).
    time_limit : float or None
        Wall-time budget (s) of the whole call; when spent, tune returns with status
        ``"time_limit"`` (checked between convex solves and after each outer iteration).
    progress : callable or None
        Called with each :class:`IterationRecord` as soon as the outer iteration ends.
    verbose : bool or int
        ``True``/1: print one line per outer iteration (:func:`format_record`); 2: also one line per
        convex solve (phase, solver status and time, accepted step length, mu, trust radii).
    phase0 : bool
        Run phase 0 (:mod:`bmi_tuner.start`: BFGS on ``rho(A_hat(dxi))`` with exact eigenvalue
        gradients) before every BMI while ``rho(A(xi)) >= target``, aiming a little below the target
        on the linearization; when its step and the BMI's differ, the one with the lower rho of the
        true Jacobian is taken. False: the BMI alone, as in the paper.
    restarts : int, >= 0
        Perturbed restarts of phase 0 when a run ends with ``rho(A_hat) >= 1``.
    seed : int, >= 0
        Seed of those perturbations (runs are deterministic for a given seed).
    project : callable or None
        ``project(xi) -> xi'`` (p,): the admissible point nearest to a candidate, for constraints on xi
        that the linearization does not see (:func:`bmi_tuner.biped.tune_biped` bounds the conditioning
        of the decoupling matrices with it). Every candidate of the outer iteration is projected before
        the true Jacobian is evaluated there, so every accepted iterate is admissible (xi0 is taken as
        given). None: no constraint.

    Returns
    -------
    TuneResult

    Raises
    ------
    BMICallableError
        If ``jacobian`` or ``sensitivity`` is not callable.
    BMIShapeError
        If ``xi0`` is not a flat vector, or the callables return wrong shapes.
    BMINonFiniteError
        If ``xi0`` or the callables' outputs at ``xi0`` hold NaN/inf.
    BMIOptionError
        If an option is out of range.
    """
    t_start = time.perf_counter()
    v.check_callable("jacobian", jacobian)
    v.check_callable("sensitivity", sensitivity)
    xi = v.check_xi0(xi0)
    o = _check_options(1, w, max_iter, target, mu_min, kappa, eps, max_inner, inner_ftol, trust_radius,
                       solver, fallback_solver, bmi_time_limit, time_limit, progress, verbose, phase0, restarts, seed, project)
    p = xi.size
    n_box = []

    def factors(x, where):
        A = v.check_jacobian_output(jacobian(x.copy()), where, n_box[0] if n_box else None)
        n_box[:] = [A.shape[0]]
        return [A]

    def sens(x, where):
        return [v.check_sensitivity_output(sensitivity(x.copy()), where, n_box[0], p)]

    return _run(factors, sens, xi, o, t_start)


def tune_product(
    jacobians: Callable[[np.ndarray], Sequence[np.ndarray]],
    sensitivities: Callable[[np.ndarray], Sequence[np.ndarray]],
    xi0,
    *,
    w: float = 1.0,
    max_iter: int = 10,
    target: float = 1.0 - 1e-3,
    mu_min: float | None = None,
    kappa: float = 1e4,
    eps: float = 1e-7,
    max_inner: int = 30,
    inner_ftol: float = 1e-2,
    trust_radius: float | None = None,
    solver: str = "SCS",
    fallback_solver: str | None = "CLARABEL",
    bmi_time_limit: float | None = 5.0,
    time_limit: float | None = None,
    progress: Callable[[IterationRecord], None] | None = None,
    verbose: bool | int = False,
    phase0: bool = True,
    restarts: int = 5,
    seed: int = DEFAULT_SEED,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
) -> TuneResult:
    """:func:`tune` for a Jacobian that is a product ``A = A_m ... A_1`` (e.g. a period-two gait).

    For a two-step gait, ``A_1`` is the Jacobian of the right-stance step map (stance phase + impact)
    and ``A_2`` that of the left-stance one; each depends on xi (typically on its own half). The
    certificate has one Lyapunov matrix per step, ``W_1, ..., W_m`` (cyclically ``W_{m+1} = W_1``),
    and one LMI per step, ``[[W_{j+1}, A_hat_j W_j], [*, (1 - mu) W_j]] > 0``, which gives
    ``rho(A) <= (1 - mu)^{m/2}``; with m = 1 this is :func:`tune`. Per-step matrices are better
    conditioned than the full product (the dominant direction of each step is certified separately).
    The linearization is per factor: ``A_hat = prod_j (A_j + sum_k dxi_k dA_j/dxi_k)`` (this
    differs from the linearization of the product by second-order terms). Each convex subproblem
    has m LMIs of order 2n, so it costs about m times as much.

    Parameters
    ----------
    jacobians : callable
        ``jacobians(xi) -> sequence of m (n, n) ndarrays [A_1, ..., A_m]``, in the order in which
        they act (``A = A_m @ ... @ A_1``).
    sensitivities : callable
        ``sensitivities(xi) -> sequence of m (p, n, n) ndarrays``, ``[j][k] = dA_j/dxi_k``.
    xi0 : (p,) array_like
        Starting parameters.
    w, max_iter, target, kappa, eps, max_inner, inner_ftol, trust_radius, phase0, restarts, seed, project : see :func:`tune`
    mu_min : float in (0, 1) or None
        As in :func:`tune`; the default is ``1 - target**(2/m)`` (capped at 0.99), so that the
        certified bound ``(1 - mu)^{m/2}`` meets the target.
    solver, fallback_solver, bmi_time_limit, time_limit, progress, verbose : see :func:`tune`

    Returns
    -------
    TuneResult
        ``spectral_radius`` and the records' ``rho`` are those of the true product; ``W`` is the tuple
        of the m Lyapunov matrices.

    Raises
    ------
    BMICallableError, BMIShapeError, BMINonFiniteError, BMIOptionError
        As :func:`tune` (also if the number of factors changes between calls).
    """
    t_start = time.perf_counter()
    v.check_callable("jacobians", jacobians)
    v.check_callable("sensitivities", sensitivities)
    xi = v.check_xi0(xi0)
    p = xi.size
    first = jacobians(xi.copy())
    if isinstance(first, np.ndarray) and first.ndim == 2 or not hasattr(first, "__len__") or len(first) == 0:
        raise v.BMIShapeError("jacobians(xi0) must return a non-empty sequence of (n, n) arrays [A_1, ..., A_m]; "
                              "for a single Jacobian use tune()")
    m = len(first)
    o = _check_options(m, w, max_iter, target, mu_min, kappa, eps, max_inner, inner_ftol, trust_radius,
                       solver, fallback_solver, bmi_time_limit, time_limit, progress, verbose, phase0, restarts, seed, project)
    n_box = []
    cache = {"first": first}

    def factors(x, where):
        out = cache.pop("first", None)
        if out is None:
            out = jacobians(x.copy())
        if len(out) != m:
            raise v.BMIShapeError(f"jacobians({where}) returned {len(out)} factors, but jacobians(xi0) returned {m}")
        mats = []
        for j, A in enumerate(out):
            A = v.check_jacobian_output(A, f"{where}, factor {j}", n_box[0] if n_box else None)
            n_box[:] = [A.shape[0]]
            mats.append(A)
        return mats

    def sens(x, where):
        out = sensitivities(x.copy())
        if len(out) != m:
            raise v.BMIShapeError(f"sensitivities({where}) returned {len(out)} arrays, one per factor expected ({m})")
        return [v.check_sensitivity_output(S, f"{where}, factor {j}", n_box[0], p) for j, S in enumerate(out)]

    return _run(factors, sens, xi, o, t_start)


def _check_options(m, w, max_iter, target, mu_min, kappa, eps, max_inner, inner_ftol, trust_radius,
                   solver, fallback_solver, bmi_time_limit, time_limit, progress, verbose, phase0=True, restarts=5,
                   seed=DEFAULT_SEED, project=None) -> dict:
    w = v.positive("w", w)
    max_iter = v.positive_int("max_iter", max_iter)
    target = v.in_range("target", target, 0.0, 1.0, hint="; it is a bound on the spectral radius, e.g. 0.999 or 0.5")
    if mu_min is None:
        mu_min = min(max(1.0 - target ** (2.0 / m), 1e-6), _MU_MIN_DEFAULT_CAP)
    mu_min = v.in_range("mu_min", mu_min, 0.0, 1.0, hi_open=True)
    kappa = v.positive("kappa", kappa)
    if kappa <= 1.0:
        raise v.BMIOptionError(f"kappa must be > 1 (it bounds cond(W)), got {kappa!r}")
    eps = v.positive("eps", eps)
    max_inner = v.positive_int("max_inner", max_inner)
    inner_ftol = v.positive("inner_ftol", inner_ftol)
    if trust_radius is not None:
        trust_radius = v.positive("trust_radius", trust_radius)
    names = {}
    for label, s in (("solver", solver), ("fallback_solver", fallback_solver)):
        if s is None and label == "fallback_solver":
            names[label] = None
            continue
        key = str(s).upper() if isinstance(s, str) else None
        if key not in _SOLVERS:
            raise v.BMIOptionError(f"{label} must be one of {sorted(_SOLVERS)}{' or None' if label == 'fallback_solver' else ''}, got {s!r}")
        names[label] = _SOLVERS[key]
    if bmi_time_limit is not None:
        bmi_time_limit = v.positive("bmi_time_limit", bmi_time_limit)
    if time_limit is not None:
        time_limit = v.positive("time_limit", time_limit)
    if progress is not None:
        v.check_callable("progress", progress)
    if not isinstance(phase0, (bool, np.bool_)):
        raise v.BMIOptionError(f"phase0 must be True or False, got {phase0!r}")
    restarts = v.positive_int("restarts", restarts, minimum=0)
    seed = v.positive_int("seed", seed, minimum=0)
    if project is not None:
        v.check_callable("project", project)
    return dict(m=m, w=w, max_iter=max_iter, target=target, mu_min=mu_min, kappa=kappa, eps=eps, max_inner=max_inner,
                inner_ftol=inner_ftol, trust_radius=trust_radius, solver=names["solver"], fallback=names["fallback_solver"],
                bmi_time_limit=bmi_time_limit, time_limit=time_limit, progress=progress, verbose=int(verbose),
                phase0=bool(phase0), restarts=restarts, seed=seed, project=project)


def _product_sensitivity(factors, S) -> np.ndarray:
    """dA/dxi_k of A = A_m ... A_1 by the product rule, (p, n, n)."""
    m = len(factors)
    out = np.zeros_like(S[0])
    for j in range(m):
        left = product(factors[j + 1:]) if j + 1 < m else np.eye(factors[0].shape[0])
        right = product(factors[:j]) if j > 0 else np.eye(factors[0].shape[0])
        out += left @ S[j] @ right
    return out


def _default_radius(F, S) -> float:
    """The BMI's first trust radius without any accepted step yet: the step that can change A by about
    ``max(rho(A), 1)`` (spectral norm of the (n^2 m, p) matrix of the vec(A_jk))."""
    return natural_scale(LinearizedRadius(F, S), spectral_radius(product(F)) ** (1.0 / len(F)))


class _Outer:
    """The outer iteration's state: the iterate, its factors, and the scale-free outer radius.

    ``radius`` bounds ||dxi|| for phase 0 and the outer line search (inf until the true Jacobian first
    disagrees with the linearization); ``step_scale`` is the first trust radius of every BMI when the
    user gives none: set once, from the length of the first phase-0 step (at least the sensitivity
    scale), and only ever lowered, to the length the outer line search accepted.
    """

    def __init__(self, factors_of, sens_of, xi, o, t_start):
        self.factors_of, self.sens_of, self.o, self.t_start = factors_of, sens_of, o, t_start
        self.xi = xi
        self.F = factors_of(xi, "xi0")
        for j, Fj in enumerate(self.F):
            v.check_finite("jacobian(xi0)" if o["m"] == 1 else f"jacobians(xi0)[{j}]", Fj)
        self.rho = spectral_radius(product(self.F))
        self.history: list[IterationRecord] = []
        self.solver = None
        self.W = None
        self.radius = math.inf
        self.step_scale = None
        self.p0_starts = 0  # phase-0 starts that ended with rho(A_hat) >= 1
        self.p0_found = False  # some phase 0 reached rho(A_hat) < 1
        self.x_new = xi  # the last point the outer line search evaluated (see line_search)
        self.restarts = 0  # stagnation restarts so far
        self.restart_from = 0  # len(history) at the last restart (the stagnation window starts there)
        self.best = None  # (xi, F, rho, W) of the best iterate before a restart
        self.deadline = None if o["time_limit"] is None else t_start + o["time_limit"]

    def finish(self, status, message):
        o = self.o
        if self.restarts:
            if self.best is not None and self.best[2] < self.rho:
                self.xi, self.F, self.rho, self.W = self.best
                message += "; xi is the best iterate (before the last restart)"
            message += f" ({self.restarts} stagnation restart(s) from perturbations of the best iterate)"
        setup = 0.0 if self.solver is None else self.solver.sdp.setup_seconds
        W = None if self.W is None else (self.W[0] if o["m"] == 1 else tuple(self.W))
        return TuneResult(self.xi.copy(), self.rho, status, message, len(self.history), tuple(self.history),
                          time.perf_counter() - self.t_start, o["target"], W, setup)

    def no_start_note(self) -> str:
        if self.p0_starts and not self.p0_found and self.rho >= 1.0:
            return f"; no start of {self.p0_starts} (phase 0) reached rho(A_hat) < 1"
        return ""

    def add(self, rec):
        self.history.append(rec)
        _report(rec, self.o["progress"], self.o["verbose"])

    def point(self, x):
        """The candidate x, projected onto the admissible set when the call has ``project``."""
        project = self.o["project"]
        if project is None:
            return x
        xp = np.asarray(project(x.copy()), dtype=float)
        if xp.shape != x.shape or not np.all(np.isfinite(xp)):
            raise v.BMIShapeError(f"project(xi) must return a finite array of shape {x.shape}, got shape {xp.shape}"
                                  f"{'' if xp.shape != x.shape else ' with NaN/inf'}; fix the projection")
        return xp

    def evaluate(self, xi, where):
        """True factors at xi, or None if they hold NaN/inf."""
        F = self.factors_of(xi, where)
        return F if all(np.all(np.isfinite(Fj)) for Fj in F) else None

    def stagnated(self) -> bool:
        """rho fell by less than 1 - _STAGNATION_RATIO over the last _STAGNATION_WINDOW outer iterations."""
        k = _STAGNATION_WINDOW
        if len(self.history) - self.restart_from < k or self.restarts >= len(_RESTART_SCALES):
            return False
        return self.rho >= self.o["target"] and self.rho > _STAGNATION_RATIO * self.history[-k].rho_start

    def restart(self) -> bool:
        """Move to a seeded random perturbation of the best iterate (projected); False if its Jacobian is
        not finite there (the iteration then goes on where it was)."""
        if self.best is None or self.rho < self.best[2]:
            self.best = (self.xi.copy(), self.F, self.rho, self.W)
        xb = self.best[0]
        rng = np.random.default_rng(self.o["seed"] + 7919 * (self.restarts + 1))
        z = rng.standard_normal(xb.size)
        z /= np.linalg.norm(z)
        length = _RESTART_SCALES[self.restarts] * max(1.0, float(np.linalg.norm(xb)))
        self.restarts += 1
        self.restart_from = len(self.history)
        x = self.point(xb + length * z)
        F = self.evaluate(x, f"the stagnation restart {self.restarts}")
        if F is None:
            return False
        self.xi, self.F, self.rho, self.W = x, F, spectral_radius(product(F)), None
        self.radius, self.step_scale = math.inf, None
        if self.o["verbose"]:
            print(f"[bmi] stagnation restart {self.restarts}: perturbation of length {length:.3g} of the best iterate "
                  f"(rho {self.best[2]:.6g}); rho there {self.rho:.6g}", flush=True)
        return True

    def phase0(self, S, bmi_deadline):
        """Phase 0 (:mod:`bmi_tuner.start`) while rho(A) is above the target: lower rho(A_hat) to just below it."""
        o = self.o
        goal = o["target"] - _PHASE0_MARGIN * (1.0 - o["target"])
        if not o["phase0"] or self.rho < goal:
            return None
        deadline = min((t for t in (bmi_deadline, self.deadline) if t is not None), default=None)
        return lower_radius(self.F, S, goal=goal,
                            radius=self.radius, restarts=o["restarts"], max_evals=_PHASE0_MAX_EVALS,
                            deadline=deadline, seed=o["seed"] + len(self.history))

    def line_search(self, dxi, it, rho_pred=-math.inf, *, F_first=None, x_first=None):
        """Outer acceptance on the TRUE Jacobian: the first of dxi, dxi/2, dxi/4 that lowers rho(A(xi)).

        Returns ``(t, F_new, rho_new)``; ``t = 0`` if none did (F_new None if an evaluation was not
        finite); the point itself (``xi + t dxi``, projected when the call has ``project``) is left in
        :attr:`x_new`. Updates the outer radius; a rejection shrinks it only if the linearization predicted
        a decrease (``rho_pred``, the radius of A_hat at the step, below rho): otherwise the model did not
        fail and its region of validity is unknown.
        """
        norm = float(np.linalg.norm(dxi))
        for t in (1.0,) + _OUTER_BACKTRACK:
            if t == 1.0 and F_first is not None:
                F_new, self.x_new = F_first, x_first  # already evaluated by the caller
            else:
                self.x_new = self.point(self.xi + t * dxi)
                F_new = self.evaluate(self.x_new, f"xi at iteration {it + 1}")
            if F_new is None:
                return t, None, math.nan
            rho_new = spectral_radius(product(F_new))
            if rho_new < self.rho or norm == 0.0:
                if t < 1.0:
                    self.radius = t * norm
                    self.step_scale = None if self.step_scale is None else min(self.step_scale, t * norm)
                elif math.isfinite(self.radius):
                    self.radius = max(self.radius, 2.0 * norm)
                return t, F_new, rho_new
        if rho_pred < self.rho:
            self.radius = _OUTER_REJECT_SHRINK * norm
            self.step_scale = None if self.step_scale is None else min(self.step_scale, self.radius)
        return 0.0, None, self.rho


def _better_step(run, it, d_bmi, d_p0):
    """The BMI's step or phase 0's, whichever gives the lower rho of the TRUE Jacobian at full length.

    Returns ``(F, d, x)``: the factors at ``x`` (None if not finite there), the chosen step (the object
    ``d_p0`` itself when phase 0's step wins, so the caller can tell) and ``x = xi + d`` (projected).
    """
    where = f"xi at iteration {it + 1}"
    x_b, x_p = run.point(run.xi + d_bmi), run.point(run.xi + d_p0)
    F_b, F_p = run.evaluate(x_b, where), run.evaluate(x_p, where)
    r_b = math.inf if F_b is None else spectral_radius(product(F_b))
    r_p = math.inf if F_p is None else spectral_radius(product(F_p))
    return (F_p, d_p0, x_p) if r_p < r_b else (F_b, d_bmi, x_b)


def _phase0_reached(run, S, p0, it, t_bmi, rho_start):
    """Phase 0 reached the target on the linearization: if the true Jacobian agrees, no BMI is needed."""
    o, target, kappa, d0 = run.o, run.o["target"], run.o["kappa"], p0.d
    t, F_new, rho_new = run.line_search(d0, it, p0.rho)
    if F_new is not None and rho_new < target:
        Wc, _ = lyapunov_start_cyclic(_lin(run.F, S, d0), kappa)
        mu = best_mu_cyclic(_lin(run.F, S, d0), Wc) - o["eps"]
        run.xi, run.F, run.rho, run.W = run.x_new, F_new, rho_new, Wc
        nd = t * float(np.linalg.norm(d0))
        run.add(IterationRecord(it, rho_start, rho_new, p0.rho, mu, nd**2, nd, 0, 0, time.perf_counter() - t_bmi, 0.0,
                                "", st.PHASE0, p0.rho, p0.starts, t))
        return run.finish(st.CONVERGED, f"rho(A(xi)) = {rho_new:.6g} < target {target:g} after {it + 1} outer iteration(s) "
                          f"(phase 0 reached it on the linearization; {p0.starts} start(s), {p0.evaluations} eigendecompositions)")
    return None


def _phase0_failed(run, S, p0, it, t_bmi, rho_start):
    """Phase 0 found no Schur point of the linearization: a BMI from here (phase 1) makes ~no progress
    (measured on the SOF benchmark), so the phase-0 step itself is the candidate, and the next outer
    iteration restarts phase 0 from the new (or the same) xi with other seeds. Returns ``(result or
    None, S)``; S is None after a step (the sensitivities must be re-evaluated)."""
    o, m, target, kappa, d0 = run.o, run.o["m"], run.o["target"], run.o["kappa"], p0.d
    run.p0_starts += p0.starts
    Wc, _ = lyapunov_start_cyclic(_lin(run.F, S, d0), kappa)
    mu = best_mu_cyclic(_lin(run.F, S, d0), Wc) - o["eps"]
    modes = _insensitive_unstable_modes(product(run.F), S[0] if m == 1 else _product_sensitivity(run.F, S))
    if modes:
        run.add(IterationRecord(it, rho_start, run.rho, p0.rho, mu, 0.0, 0.0, 0, 0, time.perf_counter() - t_bmi, 0.0,
                                "", st.INFEASIBLE, p0.rho, p0.starts, 0.0))
        return run.finish(st.INFEASIBLE, _infeasible_message(run, S, it, p0, modes=modes)), S
    t, F_new, rho_new = run.line_search(d0, it, p0.rho)
    nd = t * float(np.linalg.norm(d0))
    if t > 0 and F_new is None:
        run.add(IterationRecord(it, rho_start, math.nan, p0.rho, mu, nd**2, nd, 0, 0, time.perf_counter() - t_bmi, 0.0,
                                "", st.PHASE0, p0.rho, p0.starts, t))
        return run.finish(st.EVALUATION_FAILED, f"jacobian(xi) returned non-finite values after the step of outer iteration {it}; xi is the last iterate with finite values"), S
    if t > 0:
        run.xi, run.F, run.rho, S = run.x_new, F_new, rho_new, None
    run.add(IterationRecord(it, rho_start, run.rho, p0.rho, mu, nd**2, nd, 0, 0, time.perf_counter() - t_bmi, 0.0,
                            "", st.PHASE0, p0.rho, p0.starts, t))
    if run.rho < target:
        return run.finish(st.CONVERGED, f"rho(A(xi)) = {run.rho:.6g} < target {target:g} after {it + 1} outer iteration(s)"), S
    if run.deadline is not None and time.perf_counter() > run.deadline:
        return run.finish(st.TIME_LIMIT, f"time limit of {o['time_limit']:g} s reached after {it + 1} outer iteration(s); rho(A(xi)) = {run.rho:.6g} >= target {target:g}{run.no_start_note()}"), S
    return None, S


def _run(factors_of, sens_of, xi, o, t_start) -> TuneResult:
    """The outer iteration: phase 0, one BMI, the outer line search; see the module docstring."""
    target = o["target"]
    run = _Outer(factors_of, sens_of, xi, o, t_start)
    if run.rho < target:
        return run.finish(st.CONVERGED, f"rho(A(xi0)) = {run.rho:.6g} < target {target:g} already; nothing to do")
    n, p = run.F[0].shape[0], xi.size
    S = None
    for it in range(o["max_iter"]):
        if run.stagnated() and run.restart():
            S = None
        if S is None:
            S = sens_of(run.xi, f"xi at iteration {it}")
            if not all(np.all(np.isfinite(Sj)) for Sj in S):
                if it == 0:
                    for Sj in S:
                        v.check_finite("sensitivity(xi0)", Sj)
                return run.finish(st.EVALUATION_FAILED, f"sensitivity(xi) returned non-finite values at outer iteration {it}; xi is the last iterate with finite values")
        t_bmi = time.perf_counter()
        p0_deadline = None if o["bmi_time_limit"] is None else t_bmi + o["bmi_time_limit"]
        p0 = run.phase0(S, p0_deadline)
        d0 = None if p0 is None else p0.d
        rho_start = run.rho
        if p0 is not None and p0.rho < target:
            done = _phase0_reached(run, S, p0, it, t_bmi, rho_start)
            if done is not None:
                return done
        if p0 is not None and p0.rho >= 1.0:
            done, S = _phase0_failed(run, S, p0, it, t_bmi, rho_start)
            if done is not None:
                return done
            continue
        if p0 is not None:
            run.p0_found = True
        # The one-off build of the SDP is setup (TuneResult.setup_seconds), not part of this BMI's time or budget.
        setup_before = 0.0 if run.solver is None else run.solver.sdp.setup_seconds
        if run.solver is None:
            run.solver = BMISolver(n, p, o)
        if o["trust_radius"] is not None:
            r0 = o["trust_radius"]
        else:
            # Scale-free: the length of the first phase-0 step, never below the sensitivity scale; lowered
            # only by the outer line search (see _Outer).
            if run.step_scale is None:
                run.step_scale = max(_default_radius(run.F, S), 0.0 if d0 is None else float(np.linalg.norm(d0)))
            r0 = run.step_scale
        res = run.solver.solve(run.F, S, run.W, o["bmi_time_limit"], run.deadline, d0=d0, r0=r0,
                               max_step=max(run.radius, float(np.linalg.norm(d0)) if d0 is not None else 0.0))
        bmi_seconds = time.perf_counter() - t_bmi - (run.solver.sdp.setup_seconds - setup_before)
        rho_hat = spectral_radius(product(_lin(run.F, S, res.dxi)))
        step_norm = float(np.linalg.norm(res.dxi))
        p0_rho, p0_starts = (math.nan, 0) if p0 is None else (p0.rho, p0.starts)

        def record(rho_after, t=1.0):
            nd = t * step_norm
            return IterationRecord(it, rho_start, rho_after, rho_hat, res.mu, nd**2, nd, res.inner, res.phase1,
                                   bmi_seconds, res.sdp_seconds, res.solver_status, res.status, p0_rho, p0_starts, t)

        feasible = res.mu > 0
        if not feasible and res.status in (st.MAX_INNER, st.BMI_TIME_LIMIT) and (res.mu > res.mu_start or rho_hat < rho_start):
            # Phase 1 ran out of its budget while still improving: not a proof of infeasibility. Take
            # the step (it lowers the certified bound of A_hat) and let the next outer iteration go on.
            res.status = st.PHASE1_INCOMPLETE if res.status == st.MAX_INNER else st.PHASE1_INCOMPLETE_TIME
        elif (res.status == st.INFEASIBLE or not feasible) and p0 is not None and p0.rho < 1.0:
            # The BMI did not certify phase 0's Schur point (W start too poor): no evidence of infeasibility;
            # take phase 0's step instead.
            res.dxi, res.status = d0, st.PHASE0_STEP
            rho_hat, step_norm = p0.rho, float(np.linalg.norm(d0))
        elif res.status == st.INFEASIBLE or not feasible:
            run.add(record(run.rho, 0.0))
            if res.status == st.BMI_TIME_LIMIT:
                # Out of time without raising mu: no evidence of infeasibility, and a retry from the same
                # point would repeat the same rounds.
                return run.finish(st.STALLED, f"the BMI of outer iteration {it} stopped on bmi_time_limit = {o['bmi_time_limit']:g} s "
                                  f"after {res.inner} SDP(s) in phase 1 without raising mu ({res.mu_start:.4g} -> {res.mu:.4g} <= 0): "
                                  "no evidence of infeasibility; a larger bmi_time_limit (or None) lets phase 1 go on; "
                                  "xi is the last accepted iterate")
            if res.status == st.SOLVER_FAILED:
                return run.finish(st.SOLVER_FAILED, f"the conic solver failed in phase 1 of outer iteration {it} ({res.solver_status}) before a feasible point was found; xi is the last accepted iterate")
            if res.status == st.TIME_LIMIT:
                return run.finish(st.TIME_LIMIT, f"time limit reached in phase 1 of outer iteration {it} (best mu {res.mu:.3g} <= 0); xi is the last accepted iterate")
            return run.finish(st.INFEASIBLE, _infeasible_message(run, S, it, p0, res=res))
        if p0 is not None and rho_hat >= 1.0 > p0.rho:
            # The BMI ended at a worse point of the linearization than phase 0's Schur point (it traded
            # rho for a shorter step): take phase 0's step.
            res.dxi, res.status = d0, st.PHASE0_STEP
            rho_hat, step_norm = p0.rho, float(np.linalg.norm(d0))
        F_first = x_first = None
        if p0 is not None and p0.rho < rho_hat:
            # Phase 0 reached a lower radius of the linearization than the BMI (whose objective also
            # pays for the step length): the two steps are compared on the TRUE Jacobian.
            F_first, d_first, x_first = _better_step(run, it, res.dxi, d0)
            if d_first is d0:
                res.dxi, res.status = d0, st.PHASE0_STEP
                rho_hat, step_norm = p0.rho, float(np.linalg.norm(d0))
        t, F_new, rho_new = run.line_search(res.dxi, it, rho_hat, F_first=F_first, x_first=x_first)
        if t > 0 and F_new is None:
            run.add(record(math.nan, t))
            return run.finish(st.EVALUATION_FAILED, f"jacobian(xi) returned non-finite values after the step of outer iteration {it}; xi is the last iterate with finite values")
        if t == 0.0:
            # No fraction of the step lowered the true rho: keep xi (and S), shrink the outer radius, retry.
            run.add(record(run.rho, 0.0))
            if step_norm <= _STEP_STALLED * max(1.0, float(np.linalg.norm(run.xi))):
                return run.finish(st.STALLED, f"the BMI of outer iteration {it} returned dxi ~ 0 (||dxi|| = {step_norm:.3g}): xi is a fixed "
                                  f"point of the iteration with rho(A(xi)) = {run.rho:.6g} >= target {target:g}; a larger w, a larger "
                                  "mu_min or a different xi0 may help")
        else:
            run.xi, run.F, run.W = run.x_new, F_new, res.W
            run.rho, S = rho_new, None
            run.add(record(rho_new, t))
            if run.rho < target:
                return run.finish(st.CONVERGED, f"rho(A(xi)) = {run.rho:.6g} < target {target:g} after {it + 1} outer iteration(s)")
            if step_norm <= _STEP_STALLED * max(1.0, float(np.linalg.norm(run.xi))):
                return run.finish(st.STALLED, f"the BMI of outer iteration {it} returned dxi ~ 0 (||dxi|| = {step_norm:.3g}): xi is a fixed "
                                  f"point of the iteration with rho(A(xi)) = {run.rho:.6g} >= target {target:g}; a larger w, a larger "
                                  "mu_min or a different xi0 may help")
        if run.deadline is not None and time.perf_counter() > run.deadline:
            return run.finish(st.TIME_LIMIT, f"time limit of {o['time_limit']:g} s reached after {it + 1} outer iteration(s); rho(A(xi)) = {run.rho:.6g} >= target {target:g}{run.no_start_note()}")
    if run.p0_starts and not run.p0_found and run.rho >= 1.0:
        return run.finish(st.INFEASIBLE, f"no start of {run.p0_starts} found a stabilizing xi: phase 0 (BFGS on rho of the "
                          f"linearization from xi and seeded perturbations of it) never reached rho(A_hat) < 1 in "
                          f"{o['max_iter']} outer iterations; rho(A(xi)) = {run.rho:.6g} (xi is the best iterate)")
    return run.finish(st.MAX_ITER, f"rho(A(xi)) = {run.rho:.6g} is still >= target {target:g} after max_iter = {o['max_iter']} outer iterations")


def _infeasible_message(run, S, it, p0, *, res=None, modes=None) -> str:
    """Why outer iteration ``it`` has no feasible point, with the evidence found (a BMI outcome ``res``
    whose phase 1 stalled at mu <= 0, or unstable ``modes`` that no parameter moves)."""
    m, kappa = run.o["m"], run.o["kappa"]
    bound = "sqrt(1 - mu)" if m == 1 else f"(1 - mu)^({m}/2)"
    if modes is None:
        modes = _insensitive_unstable_modes(product(run.F), S[0] if m == 1 else _product_sensitivity(run.F, S))
    why = ""
    if modes:
        why = (f" Certificate: the Jacobian has eigenvalue(s) {', '.join(f'{z:.4g}' for z in modes)} of modulus >= 1 "
               "that no parameter moves to first order (zero sensitivity): no choice of xi can stabilize them.")
    if p0 is not None and p0.rho >= 1.0:
        why += (f" Phase 0 found no point with rho(A_hat) < 1 from {p0.starts} start(s) (best {p0.rho:.4g},"
                f" {p0.evaluations} eigendecompositions).")
    if res is None:
        return f"outer iteration {it} has no feasible point (rho(A) = {run.rho:.4g}).{why} xi is the last accepted iterate."
    evs = [np.linalg.eigvalsh(Wj) for Wj in res.W]
    cond = max(e[-1] for e in evs) / min(e[0] for e in evs)
    if cond >= 0.5 * kappa:
        why += (f" The Lyapunov matrix reached cond(W) = {cond:.3g}, near the bound kappa = {kappa:g}:"
                " a larger kappa may make the BMI feasible.")
    how = ("stalled (its rounds stopped raising mu)" if res.status == st.INFEASIBLE else
           f"reached max_inner = {run.o['max_inner']} SDPs (raise max_inner if mu was still increasing)" if res.status == st.MAX_INNER else
           f"stopped ({res.status})")
    return (f"the BMI of outer iteration {it} has no feasible point: phase 1 (maximize mu) {how} at mu = {res.mu:.4g} <= 0 "
            f"after {res.inner} SDPs, i.e. the local search found no dxi with rho(A_hat) < 1 (best certified bound {bound} = "
            f"{max(1.0 - res.mu, 0.0) ** (m / 2):.4g}; rho(A) = {run.rho:.4g}).{why} xi is the last accepted iterate "
            f"({'xi0' if it == 0 else f'xi after {it} iterations'}).")


def _report(rec: IterationRecord, progress, verbose: bool) -> None:
    if verbose:
        print(format_record(rec), flush=True)
    if progress is not None:
        progress(rec)
