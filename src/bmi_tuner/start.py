r"""Phase 0 of the tuner: lower the spectral radius of the linearized Jacobian before the first BMI.

Why (the diagnosis, ``bench/sof_benchmark.py --diagnose``)
----------------------------------------------------------
Phase 1 of a BMI maximizes mu in ``[[W, A_hat W], [*, (1 - mu) W]] > 0`` from the Lyapunov matrix of
``A / gamma``. Far from stability this is a poor local model: the W that certifies the current
(large) radius is shaped by the dominant unstable modes, every round moves W and dxi only inside a
trust region around it, and the exact mu (a spectral norm ``1 - ||W^{-1/2} A_hat W^{1/2}||^2``) is a
max over directions that the linearized SDP sees only to first order. On static-output-feedback
problems posed through the Euler map ``A = I + h (A_c + B K C)`` the radius, mu and the sensitivities
are all O(h): the trust region starts at the scale of the sensitivities and phase 1 "stalls" on
gains of mu below its (absolute) thresholds, so it reported "infeasible" where a stabilizing K exists.

What phase 0 does
-----------------
It minimizes ``f(d) = rho(A_hat(d))``, ``A_hat(d) = prod_j (A_j + sum_k d_k dA_j/dxi_k)`` (the same
linearization the BMI uses; exact for affine problems), a function that is smooth wherever the
dominant eigenvalue is simple, with its exact gradient

    d|lambda| / dd_k = Re(conj(lambda) v^H dA_hat/dd_k u) / (|lambda| v^H u)

(u, v right and left eigenvectors of ``A_hat``; for a product the sensitivity of the product follows
from the product rule, applied to the vectors ``u`` and ``v`` only). The method is BFGS with the
weak Wolfe line search of Lewis & Overton ("Nonsmooth optimization via quasi-Newton methods",
Math. Programming 141, 2013), which keeps working on functions like rho that are nonsmooth on a set
of measure zero (a strong Wolfe search, as in scipy's BFGS, stalls there). It has no scale of its
own: the first step is the one that would reach the goal by linear extrapolation,
``-(f - goal) g / ||g||^2``, and BFGS's first update rescales the inverse Hessian by ``s^T y / y^T y``.

The search stops at the first point below ``goal`` (the tuner passes its target), at a stationary
point, or on its budget (split evenly between the runs). If every run ends with ``rho >= goal``, a
last run minimizes the *unstable log-volume* ``sum_{|lambda| > goal} log(|lambda| / goal)``
(:class:`LinearizedUnstableVolume`) from the best point and then rho again from where it ended: the
minima of rho that stop BFGS sit where several eigenvalues coalesce (measured on the biped: a triple
eigenvalue with a gradient of norm 4e12), and there the log-volume is still smooth, so its descent
moves the whole cluster. Before that, it restarts,
alternately from a perturbation of the best point and from a fresh point around ``d = 0`` (seeded
generator, so runs are deterministic; perturbation lengths 0.03 ... 10 times the natural step scale
``max(rho, 1) / ||[vec A_k]||_2``, or ``||d_best||`` if larger for the local ones). Every evaluation is
an eigendecomposition of an n x n matrix: no SDP, no call of the user's callables.

A step is confined to ``||d|| <= radius`` (the outer trust region of :mod:`bmi_tuner.algorithm`,
which starts unbounded and shrinks only when the true Jacobian disagrees with the linearization), by
cutting each line-search trial back to the ball.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .linalg import product

#: Weak Wolfe constants (Armijo c1, curvature c2) of Lewis & Overton's line search.
_WOLFE_C1, _WOLFE_C2 = 1e-4, 0.9
#: Bisection/doubling steps of one line search before it gives up (a nonsmooth kink).
_LINE_SEARCH_STEPS = 40
#: Relative change of f below which a BFGS run has stopped moving.
_F_STALL = 1e-12
#: Perturbation lengths of the restarts, as multiples of the natural step scale.
_RESTART_SCALES = (0.1, 0.3, 1.0, 3.0, 0.03, 10.0)
#: Default seed of the restart perturbations (deterministic runs).
DEFAULT_SEED = 0


@dataclass(frozen=True)
class Phase0Result:
    """Outcome of :func:`lower_radius`.

    Attributes
    ----------
    d : (p,) array
        Best step found (``||d|| <= radius``).
    rho : float
        ``rho(A_hat(d))``.
    rho0 : float
        ``rho(A_hat(0))``, the radius at the start.
    evaluations : int
        Eigendecompositions spent.
    starts : int
        BFGS runs (1 + restarts).
    seconds : float
    reached : bool
        ``rho < goal``.
    """

    d: np.ndarray
    rho: float
    rho0: float
    evaluations: int
    starts: int
    seconds: float
    reached: bool


def _left_right(factors):
    """``L_j = A_m ... A_{j+1}`` and ``R_j = A_{j-1} ... A_1`` for the product rule."""
    m, n = len(factors), factors[0].shape[0]
    right = [np.eye(n)]
    for F in factors[:-1]:
        right.append(F @ right[-1])
    left = [np.eye(n)] * m
    acc = np.eye(n)
    for j in range(m - 1, -1, -1):
        left[j] = acc
        acc = acc @ factors[j]
    return left, right


class LinearizedRadius:
    """``f(d) = rho(prod_j (F_j + sum_k d_k S_jk))`` and its gradient (p,), counted.

    Parameters
    ----------
    factors : list of m (n, n) arrays
    sens : list of m (p, n, n) arrays
    """

    def __init__(self, factors, sens):
        self.F = [np.asarray(F, dtype=float) for F in factors]
        self.S = [np.asarray(S, dtype=float) for S in sens]
        self.p = self.S[0].shape[0]
        self.evaluations = 0

    def matrices(self, d):
        return [F + np.tensordot(d, S, axes=1) for F, S in zip(self.F, self.S)]

    def __call__(self, d):
        """``(rho, grad)``; ``(inf, 0)`` where the eigenvectors are numerically dependent."""
        self.evaluations += 1
        mats = self.matrices(d)
        P = product(mats)
        lam, VR = np.linalg.eig(P)
        if not np.all(np.isfinite(lam)):
            return math.inf, np.zeros(self.p)
        i = int(np.argmax(np.abs(lam)))
        u = VR[:, i]
        try:
            # row i of VR^{-1}: the left eigenvector of lam_i, scaled so that v^H u = 1
            vh = np.linalg.solve(VR.T, np.eye(P.shape[0])[:, i])
        except np.linalg.LinAlgError:
            return float(np.abs(lam[i])), np.zeros(self.p)
        r = float(np.abs(lam[i]))
        if len(mats) == 1:
            dl = np.einsum("i,kij,j->k", vh, self.S[0], u)
        else:
            left, right = _left_right(mats)
            dl = sum(np.einsum("i,kij,j->k", vh @ L, S, R @ u) for L, S, R in zip(left, self.S, right))
        grad = np.real(np.conj(lam[i]) * dl) / max(r, 1e-300)
        if not np.all(np.isfinite(grad)):
            grad = np.zeros(self.p)
        return r, grad


class LinearizedUnstableVolume(LinearizedRadius):
    """``f(d) = sum over |lambda_i(A_hat(d))| > g of log(|lambda_i| / g)`` and its gradient (p,).

    Zero exactly when ``rho(A_hat) <= g``. Unlike rho, whose minima sit where several eigenvalues
    coalesce (there its gradient is unbounded and BFGS stops), f is the log of the determinant of
    A_hat restricted to the invariant subspace of the eigenvalues above g, an analytic function of d as
    long as no eigenvalue crosses the circle ``|lambda| = g``, however the eigenvalues inside the cluster
    coalesce. With the ordered complex Schur form ``A_hat = U [[T11, T12], [0, T22]] U^H`` (T11: the k
    eigenvalues above g), the right basis ``Q = U[:, :k]`` and the left one ``Y^H = [I, R] U^H`` with
    ``T11 R - R T22 = T12`` (so ``Y^H A_hat = T11 Y^H``, ``Y^H Q = I``):

        d f = Re tr(T11^-1 Y^H dA_hat Q) = Re tr(G dA_hat),   G = Q T11^-1 Y^H,

    with the product rule over the factors as in :class:`LinearizedRadius`.
    """

    def __init__(self, factors, sens, g: float):
        super().__init__(factors, sens)
        self.g = float(g)

    def __call__(self, d):
        import scipy.linalg as sla

        self.evaluations += 1
        mats = self.matrices(d)
        P = product(mats)
        if not np.all(np.isfinite(P)):
            return math.inf, np.zeros(self.p)
        g = self.g
        T, U, k = sla.schur(P, output="complex", sort=lambda z: abs(z) > g)
        if k == 0:
            return 0.0, np.zeros(self.p)
        n = P.shape[0]
        T11 = T[:k, :k]
        if k < n:
            R = sla.solve_sylvester(T11, -T[k:, k:], T[:k, k:])
            Yh = np.hstack([np.eye(k), R]) @ U.conj().T
        else:
            Yh = U.conj().T
        G = U[:, :k] @ np.linalg.solve(T11, Yh)
        f = float(np.sum(np.log(np.abs(np.diag(T11)) / g)))
        if len(mats) == 1:
            grad = np.real(np.einsum("ij,kji->k", G, self.S[0]))
        else:
            left, right = _left_right(mats)
            grad = sum(np.real(np.einsum("ij,kji->k", Rj @ G @ Lj, Sj)) for Lj, Sj, Rj in zip(left, self.S, right))
        if not (math.isfinite(f) and np.all(np.isfinite(grad))):
            return math.inf, np.zeros(self.p)
        return f, grad


def natural_scale(fn: LinearizedRadius, rho0: float) -> float:
    """Step length that changes the Jacobian by about ``max(rho, 1)``: ``max(rho, 1) / ||[vec A_k]||_2``."""
    gain = float(np.linalg.norm(np.hstack([S.reshape(fn.p, -1) for S in fn.S]), 2))
    return max(rho0, 1.0) / gain if gain > 0 else 1.0


def _clip(d, radius):
    nd = float(np.linalg.norm(d))
    return d if nd <= radius else d * (radius / nd)


def _bfgs(fn, d0, f0, g0, goal, radius, max_evals, deadline):
    """One BFGS run with the weak Wolfe line search; returns the best (d, f)."""
    p = d0.size
    x, f, g = d0, f0, g0
    best = (x, f)
    H = None
    while fn.evaluations < max_evals and f >= goal:
        if deadline is not None and time.perf_counter() > deadline:
            break
        gg = float(g @ g)
        if gg <= 0 or not math.isfinite(gg):
            break
        step = -g * ((f - goal) / gg) if H is None else -(H @ g)
        slope = float(g @ step)
        if slope >= 0:  # H lost positive definiteness numerically: restart from steepest descent
            H = None
            step = -g * ((f - goal) / gg)
            slope = float(g @ step)
        lo, hi, t = 0.0, math.inf, 1.0
        found = None
        for _ in range(_LINE_SEARCH_STEPS):
            if fn.evaluations >= max_evals:
                break
            xt = _clip(x + t * step, radius)
            ft, gt = fn(xt)
            if ft < best[1]:
                best = (xt, ft)
            if ft < goal:
                return best
            if not (ft <= f + _WOLFE_C1 * t * slope):
                hi = t  # too long: sufficient decrease fails
            elif float(gt @ step) < _WOLFE_C2 * slope and float(np.linalg.norm(x + t * step)) <= radius:
                lo = t  # too short: the slope is still steep (and the ball allows a longer step)
            else:
                found = (xt, ft, gt)
                break
            t = 0.5 * (lo + hi) if math.isfinite(hi) else 2.0 * lo
        if found is None:
            break  # no weak Wolfe point: a kink (or the budget); the best point is kept
        xt, ft, gt = found
        s, y = xt - x, gt - g
        sy = float(s @ y)
        if sy > 0:
            if H is None:
                H = (sy / float(y @ y)) * np.eye(p)
            rho_ = 1.0 / sy
            Hy = H @ y
            H = H - rho_ * (np.outer(s, Hy) + np.outer(Hy, s)) + (rho_ * rho_ * float(y @ Hy) + rho_) * np.outer(s, s)
        if abs(f - ft) <= _F_STALL * max(1.0, abs(f)):
            x, f, g = xt, ft, gt
            break
        x, f, g = xt, ft, gt
    return best


def lower_radius(factors, sens, *, goal: float, radius: float = math.inf, restarts: int = 5, max_evals: int = 2000,
                 deadline: float | None = None, seed: int = DEFAULT_SEED) -> Phase0Result:
    """Minimize ``rho(A_hat(d))`` over ``||d|| <= radius`` until it is below ``goal`` (phase 0).

    Parameters
    ----------
    factors : list of m (n, n) arrays
        The factors ``A_j(xi)`` of the Jacobian (m = 1: the Jacobian).
    sens : list of m (p, n, n) arrays
        Their sensitivities ``dA_j/dxi_k``.
    goal : float
        Stop at the first point with ``rho < goal``.
    radius : float
        Bound on ``||d||`` (inf: none).
    restarts : int
        Perturbed restarts allowed when a run ends with ``rho >= goal``.
    max_evals : int
        Budget of eigendecompositions over the BFGS runs on rho and their restarts (split evenly); the
        last-resort run on the log-volume and the rho run after it get one such share each on top.
    deadline : float or None
        ``time.perf_counter()`` value after which the search stops.
    seed : int
        Seed of the restart perturbations.

    Returns
    -------
    Phase0Result
    """
    t0 = time.perf_counter()
    fn = LinearizedRadius(factors, sens)
    p = fn.p
    d0 = np.zeros(p)
    f0, g0 = fn(d0)
    best_d, best_f = d0, f0
    starts = 0
    rng = np.random.default_rng(seed)
    scale0 = natural_scale(fn, f0)
    x, f, g = d0, f0, g0
    per_run = max(1, max_evals // (restarts + 1))
    while True:
        starts += 1
        d, fd = _bfgs(fn, x, f, g, goal, radius, min(max_evals, fn.evaluations + per_run), deadline)
        if fd < best_f:
            best_d, best_f = d, fd
        if best_f < goal or starts > restarts or fn.evaluations >= max_evals:
            break
        if deadline is not None and time.perf_counter() > deadline:
            break
        # alternate: a perturbation of the best point (local), then a fresh start around d = 0 (global)
        k = (starts - 1) // 2
        z = rng.standard_normal(p)
        z /= np.linalg.norm(z)
        if starts % 2 == 1:
            centre, length = best_d, _RESTART_SCALES[k % len(_RESTART_SCALES)] * max(scale0, float(np.linalg.norm(best_d)))
        else:
            centre, length = np.zeros(p), _RESTART_SCALES[k % len(_RESTART_SCALES)] * scale0
        x = _clip(centre + length * z, radius)
        f, g = fn(x)
    evaluations = fn.evaluations
    if best_f >= goal and (deadline is None or time.perf_counter() <= deadline):
        # Last resort: the unstable log-volume (smooth where the eigenvalues above the goal coalesce,
        # which is where BFGS on rho stops), from the best point, then rho again from where it ended.
        vol = LinearizedUnstableVolume(factors, sens, goal)
        fv, gv = vol(best_d)
        if math.isfinite(fv) and fv > 0:
            starts += 1
            d_v, _ = _bfgs(vol, best_d, fv, gv, 1e-300, radius, per_run, deadline)
            f, g = fn(d_v)
            d, fd = _bfgs(fn, d_v, f, g, goal, radius, fn.evaluations + per_run, deadline)
            for cand, fc in ((d_v, f), (d, fd)):
                if fc < best_f:
                    best_d, best_f = cand, fc
        evaluations = fn.evaluations + vol.evaluations
    return Phase0Result(best_d, float(best_f), float(f0), evaluations, starts, time.perf_counter() - t0, bool(best_f < goal))
