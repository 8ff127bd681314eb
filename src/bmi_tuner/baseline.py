"""Baseline: minimize the spectral radius rho(A(xi)) directly with scipy, under a wall-time budget.

What a user might try instead of the BMI algorithm. ``rho`` is continuous but not differentiable
where the dominant eigenvalue is multiple (a complex pair always has two of the same modulus, but
``|lambda|`` is still smooth there; non-smooth points are where two *different* eigenvalues tie in
modulus). Two methods:

* ``"bfgs"``: BFGS on ``rho`` with the exact gradient of a simple dominant eigenvalue,
  ``d|lambda|/dxi_k = Re(conj(lambda) v^H A_k u) / (|lambda| v^H u)`` (u, v right and left
  eigenvectors; needs ``sensitivity``), the usual first-order method on a function that is smooth
  almost everywhere. It stalls at points where dominant eigenvalues tie.
* ``"nelder-mead"``: derivative-free simplex on ``rho`` (no sensitivity used); very slow for p ~ 78.

Both stop when ``rho < target`` (checked at every evaluation, so the budget is not wasted after
success), when the time budget is spent, or when scipy stops. The result has the same fields as
:class:`bmi_tuner.TuneResult` (``xi`` is the best point evaluated).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize as so

from . import _validate as v
from .linalg import spectral_radius

METHODS = ("bfgs", "nelder-mead")


@dataclass(frozen=True)
class BaselineRecord:
    """One improvement of the best point.

    Attributes
    ----------
    evaluation : int
        Index of the jacobian evaluation (1-based).
    rho : float
        Best spectral radius so far.
    seconds : float
        Wall time since the start.
    """

    evaluation: int
    rho: float
    seconds: float


@dataclass(frozen=True)
class BaselineResult:
    """Outcome of :func:`minimize_spectral_radius` (same core fields as ``TuneResult``).

    Attributes
    ----------
    xi : (p,) array
        Best parameters evaluated.
    spectral_radius : float
        ``rho(jacobian(xi))``.
    status : str
        ``"converged"`` (rho < target), ``"time_limit"``, ``"max_iter"`` (scipy's iteration cap) or
        ``"stalled"`` (scipy stopped: converged to a non-stabilizing point or lost precision).
    message : str
    iterations : int
        Jacobian evaluations.
    history : tuple of BaselineRecord
        One record per improvement of the best point.
    elapsed : float
        Wall time (s).
    target : float
    method : str
    """

    xi: np.ndarray
    spectral_radius: float
    status: str
    message: str
    iterations: int
    history: tuple = field(default_factory=tuple)
    elapsed: float = 0.0
    target: float = float("nan")
    method: str = ""

    @property
    def converged(self) -> bool:
        return self.status == "converged"


class _Stop(Exception):
    pass


def rho_and_gradient(A: np.ndarray, S: np.ndarray):
    """``rho(A)`` and its gradient (p,) w.r.t. xi through the dominant eigenvalue (assumed simple).

    Parameters
    ----------
    A : (n, n) array
    S : (p, n, n) array
        ``S[k] = dA/dxi_k``.
    """
    lam, VR = np.linalg.eig(A)
    i = int(np.argmax(np.abs(lam)))
    u = VR[:, i]
    VL = np.linalg.inv(VR).conj().T  # columns: left eigenvectors with v_j^H u_i = delta_ij
    vl = VL[:, i]
    dl = np.einsum("i,kij,j->k", vl.conj(), S, u) / (vl.conj() @ u)
    r = abs(lam[i])
    grad = np.real(np.conj(lam[i]) * dl) / max(r, 1e-300)
    return float(r), grad


def abscissa_and_gradient(M: np.ndarray, S: np.ndarray):
    """Spectral abscissa ``alpha(M) = max Re lambda`` and its gradient (p,) through the rightmost eigenvalue.

    ``d Re(lambda) / dxi_k = Re(v^H M_k u / v^H u)`` (assumed simple), u, v right and left eigenvectors.

    Parameters
    ----------
    M : (n, n) array
    S : (p, n, n) array
        ``S[k] = dM/dxi_k``.
    """
    lam, VR = np.linalg.eig(M)
    i = int(np.argmax(lam.real))
    u = VR[:, i]
    vl = np.linalg.inv(VR).conj().T[:, i]
    dl = np.einsum("i,kij,j->k", vl.conj(), S, u) / (vl.conj() @ u)
    return float(lam[i].real), np.real(dl)


def spectral_abscissa(M: np.ndarray) -> float:
    """``max Re lambda`` of a square matrix (n, n)."""
    return float(np.max(np.linalg.eigvals(M).real))


def minimize_spectral_radius(
    jacobian,
    xi0,
    *,
    sensitivity=None,
    method: str = "bfgs",
    time_limit: float = 10.0,
    target: float = 1.0 - 1e-3,
    max_iter: int = 10_000,
) -> BaselineResult:
    """Minimize ``rho(jacobian(xi))`` from ``xi0`` with scipy under a wall-time budget.

    Parameters
    ----------
    jacobian : callable, xi (p,) -> (n, n) array
    xi0 : (p,) array_like
    sensitivity : callable, xi (p,) -> (p, n, n) array, optional
        Required for ``method="bfgs"``.
    method : {"bfgs", "nelder-mead"}
    time_limit : float, > 0
        Wall-time budget (s), checked at every evaluation.
    target : float in (0, 1]
        Stop as soon as an evaluated point has ``rho < target``.
    max_iter : int
        scipy's iteration cap.

    Returns
    -------
    BaselineResult

    Raises
    ------
    BMICallableError, BMIShapeError, BMINonFiniteError, BMIOptionError
        As :func:`bmi_tuner.tune`.
    """
    return _minimize(jacobian, xi0, sensitivity, method, time_limit, v.in_range("target", target, 0.0, 1.0), max_iter,
                     spectral_radius, rho_and_gradient, "rho")


def minimize_spectral_abscissa(
    matrix,
    xi0,
    *,
    sensitivity=None,
    method: str = "bfgs",
    time_limit: float = 10.0,
    target: float = -1e-6,
    max_iter: int = 10_000,
) -> BaselineResult:
    """Minimize the spectral abscissa ``alpha(matrix(xi)) = max Re lambda`` (continuous time) from ``xi0``.

    The same driver as :func:`minimize_spectral_radius`; the result's ``spectral_radius`` field holds
    the best abscissa. This is the naive user's baseline on static-output-feedback problems
    (``bench/sof_benchmark.py``).

    Parameters
    ----------
    matrix : callable, xi (p,) -> (n, n) array
    xi0 : (p,) array_like
    sensitivity : callable, xi (p,) -> (p, n, n) array, optional
        Required for ``method="bfgs"``.
    method : {"bfgs", "nelder-mead"}
    time_limit : float, > 0
    target : float
        Stop as soon as an evaluated point has ``alpha < target`` (default -1e-6: Hurwitz).
    max_iter : int

    Returns
    -------
    BaselineResult

    Raises
    ------
    BMICallableError, BMIShapeError, BMINonFiniteError, BMIOptionError
    """
    try:
        target = float(target)
    except (TypeError, ValueError):
        raise v.BMIOptionError(f"target must be a finite number (an abscissa), got {target!r}") from None
    if not np.isfinite(target):
        raise v.BMIOptionError(f"target must be a finite number (an abscissa), got {target!r}")
    return _minimize(matrix, xi0, sensitivity, method, time_limit, target, max_iter, spectral_abscissa,
                     abscissa_and_gradient, "alpha")


def _scipy_minimize(method, fun, fun_grad, xi0, max_iter):
    if method == "bfgs":
        return so.minimize(fun_grad, xi0, jac=True, method="BFGS", options={"maxiter": max_iter, "gtol": 1e-10})
    return so.minimize(fun, xi0, method="Nelder-Mead",
                       options={"maxiter": max_iter, "maxfev": 10 * max_iter, "xatol": 1e-10, "fatol": 1e-12, "adaptive": True})


def _minimize(jacobian, xi0, sensitivity, method, time_limit, target, max_iter, value, value_grad, name) -> BaselineResult:
    t0 = time.perf_counter()
    v.check_callable("jacobian", jacobian)
    xi0 = v.check_xi0(xi0)
    p = xi0.size
    method = str(method).lower()
    if method not in METHODS:
        raise v.BMIOptionError(f"method must be one of {METHODS}, got {method!r}")
    if method == "bfgs":
        if sensitivity is None:
            raise v.BMIOptionError('method="bfgs" needs sensitivity= (the gradient of rho uses dA/dxi); or use method="nelder-mead"')
        v.check_callable("sensitivity", sensitivity)
    time_limit = v.positive("time_limit", time_limit)
    max_iter = v.positive_int("max_iter", max_iter)
    A = v.check_jacobian_output(jacobian(xi0.copy()), "xi0")
    v.check_finite("jacobian(xi0)", A)
    n = A.shape[0]

    state = {"best_xi": xi0.copy(), "best_rho": value(A), "evals": 1, "why": None}
    history = [BaselineRecord(1, state["best_rho"], time.perf_counter() - t0)]

    def note(x, r):
        if r < state["best_rho"]:
            state["best_rho"], state["best_xi"] = r, x.copy()
            history.append(BaselineRecord(state["evals"], r, time.perf_counter() - t0))
        if r < target:
            state["why"] = "converged"
            raise _Stop
        if time.perf_counter() - t0 > time_limit:
            state["why"] = "time_limit"
            raise _Stop

    def fun(x):
        A = np.asarray(jacobian(x.copy()), dtype=float)
        state["evals"] += 1
        if A.shape != (n, n) or not np.all(np.isfinite(A)):
            return np.inf
        r = value(A)
        note(x, r)
        return r

    def fun_grad(x):
        A = np.asarray(jacobian(x.copy()), dtype=float)
        state["evals"] += 1
        if A.shape != (n, n) or not np.all(np.isfinite(A)):
            return np.inf, np.zeros(p)
        S = v.check_sensitivity_output(sensitivity(x.copy()), "xi", n, p)
        r, g = value_grad(A, S)
        note(x, r)
        return r, g

    scipy_msg = ""
    if state["best_rho"] < target:
        state["why"] = "converged"
    else:
        try:
            # scipy's line search overflows (and warns) where the gradient of the spectral measure explodes
            # near a defective eigenvalue; the result is still its best point, so the warnings are noise.
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                res = _scipy_minimize(method, fun, fun_grad, xi0, max_iter)
            scipy_msg = str(res.message)
            state["why"] = "max_iter" if res.nit >= max_iter else "stalled"
        except _Stop:
            pass
    rho = state["best_rho"]
    status = state["why"]
    elapsed = time.perf_counter() - t0
    if status == "converged":
        msg = f"{name} = {rho:.6g} < target {target:g} after {state['evals']} evaluations ({method})"
    elif status == "time_limit":
        msg = f"time budget of {time_limit:g} s spent after {state['evals']} evaluations; best {name} = {rho:.6g} >= target {target:g} ({method})"
    else:
        msg = f"scipy {method} stopped ({scipy_msg}) after {state['evals']} evaluations with best {name} = {rho:.6g} >= target {target:g}"
    return BaselineResult(state["best_xi"], rho, status, msg, state["evals"], tuple(history), elapsed, target, method)
