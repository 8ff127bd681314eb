"""Small dense linear-algebra helpers shared by the tuner, the baseline and the tests."""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg as sla


def spectral_radius(A: np.ndarray) -> float:
    """Largest eigenvalue modulus of a square matrix ``A`` (n, n)."""
    return float(np.max(np.abs(np.linalg.eigvals(A))))


def bmi_matrix(A: np.ndarray, W: np.ndarray, mu: float) -> np.ndarray:
    """The left-hand side of LMI (13), ``[[W, A W], [W A^T, (1 - mu) W]]``, shape (2n, 2n)."""
    AW = A @ W
    return np.block([[W, AW], [AW.T, (1.0 - mu) * W]])


def bmi_margin(A: np.ndarray, W: np.ndarray, mu: float) -> float:
    """Smallest eigenvalue of :func:`bmi_matrix` (the LMI holds strictly iff this is > 0)."""
    M = bmi_matrix(A, W, mu)
    return float(np.linalg.eigvalsh(0.5 * (M + M.T))[0])


def best_mu_for_W(A: np.ndarray, W: np.ndarray) -> float:
    """Largest mu with ``[[W, A W], [*, (1 - mu) W]] >= 0`` for fixed W > 0.

    By the Schur complement the LMI holds iff ``(1 - mu) I >= X^T X`` with
    ``X = W^{-1/2} A W^{1/2}``, so the answer is ``1 - ||X||_2^2``.
    """
    w, V = np.linalg.eigh(W)
    Wh = (V * np.sqrt(w)) @ V.T
    Wih = (V / np.sqrt(w)) @ V.T
    X = Wih @ A @ Wh
    return 1.0 - float(np.linalg.norm(X, 2) ** 2)


def lyapunov_start(A: np.ndarray, kappa: float, *, rel_margin: float = 1e-2):
    """A Lyapunov matrix for ``A / gamma`` with condition number <= kappa, normalized to ``W >= I``.

    Solves ``W = (A / gamma) W (A / gamma)^T + I`` with ``gamma = rho(A) (1 + rel_margin)`` (plus a
    small absolute floor), then raises gamma geometrically until ``cond(W) <= kappa / 2`` (W tends to
    I as gamma grows, so this terminates). Returns ``(W, gamma)``; then ``mu = 1 - gamma^2`` (possibly
    negative) together with W is a strictly feasible point of LMI (13) with ``dxi = 0``.
    """
    n = A.shape[0]
    gamma = max(spectral_radius(A) * (1.0 + rel_margin), 1e-3)
    for _ in range(200):
        with warnings.catch_warnings():
            # ill-conditioned near gamma ~ rho(A): the result is checked (positive definite, cond) below
            warnings.simplefilter("ignore", sla.LinAlgWarning)
            W = sla.solve_discrete_lyapunov(A / gamma, np.eye(n))
        W = 0.5 * (W + W.T)
        ev = np.linalg.eigvalsh(W)
        if ev[0] > 0 and ev[-1] / ev[0] <= kappa / 2.0:
            return W / ev[0], gamma
        gamma *= 1.05
    return np.eye(n), max(1.0, 2.0 * float(np.linalg.norm(A, 2)))  # pragma: no cover - W = I always works here


# --- product-structured Jacobians A = A_m ... A_1, one Lyapunov matrix per factor -----------------


def product(factors) -> np.ndarray:
    """``A_m @ ... @ A_1`` for ``factors = [A_1, ..., A_m]`` (the order in which they act)."""
    A = factors[0]
    for F in factors[1:]:
        A = F @ A
    return A


def best_mu_cyclic(factors, Ws) -> float:
    """Largest mu with ``[[W_{j+1}, A_j W_j], [*, (1 - mu) W_j]] >= 0`` for all j (cyclic, W_{m+1} = W_1).

    Each LMI holds iff ``1 - mu >= ||W_{j+1}^{-1/2} A_j W_j^{1/2}||_2^2`` (Schur complement); then
    ``rho(A_m ... A_1) <= (1 - mu)^{m/2}``. For m = 1 this is :func:`best_mu_for_W`.
    """
    m = len(factors)
    roots = []
    for W in Ws:
        w, V = np.linalg.eigh(0.5 * (W + W.T))
        roots.append(((V * np.sqrt(w)) @ V.T, (V / np.sqrt(w)) @ V.T))
    worst = 0.0
    for j in range(m):
        X = roots[(j + 1) % m][1] @ factors[j] @ roots[j][0]
        worst = max(worst, float(np.linalg.norm(X, 2) ** 2))
    return 1.0 - worst


def lyapunov_start_cyclic(factors, kappa: float, *, rel_margin: float = 1e-2):
    """One Lyapunov matrix per factor, from the lifted (block-cyclic) system.

    The lifted matrix ``L`` has blocks ``L[j+1, j] = A_j`` (cyclically); ``rho(L)^m = rho(A_m ... A_1)``
    and the solution of ``X = (L / g) X (L / g)^T + I`` is block diagonal, its blocks ``W_j`` satisfying
    ``W_{j+1} >= A_j W_j A_j^T / g^2``, i.e. the LMIs of :func:`best_mu_cyclic` with ``1 - mu = g^2``.
    g grows geometrically from ``rho(L) (1 + rel_margin)`` until the joint condition number
    ``max lambda_max / min lambda_min <= kappa / 2``. Returns ``(tuple of W_j, g)``, jointly scaled
    so that the smallest eigenvalue over all W_j is 1.
    """
    m = len(factors)
    if m == 1:
        W, g = lyapunov_start(factors[0], kappa, rel_margin=rel_margin)
        return (W,), g
    n = factors[0].shape[0]
    L = np.zeros((m * n, m * n))
    for j, F in enumerate(factors):
        i = (j + 1) % m
        L[i * n:(i + 1) * n, j * n:(j + 1) * n] = F
    g = max(spectral_radius(L) * (1.0 + rel_margin), 1e-3)
    for _ in range(400):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", sla.LinAlgWarning)  # checked below, as in lyapunov_start
            X = sla.solve_discrete_lyapunov(L / g, np.eye(m * n))
        blocks = [0.5 * (X[j * n:(j + 1) * n, j * n:(j + 1) * n] + X[j * n:(j + 1) * n, j * n:(j + 1) * n].T) for j in range(m)]
        evs = [np.linalg.eigvalsh(B) for B in blocks]
        lo, hi = min(e[0] for e in evs), max(e[-1] for e in evs)
        if lo > 0 and hi / lo <= kappa / 2.0:
            return tuple(B / lo for B in blocks), g
        g *= 1.05
    return tuple(np.eye(n) for _ in range(m)), 2.0 * max(1.0, max(float(np.linalg.norm(F, 2)) for F in factors))  # pragma: no cover
