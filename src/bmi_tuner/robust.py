r"""Robust tuning: minimize the H-infinity norm of d -> z of a parameterized stride map, keeping rho <= r.

Problem
-------
The linearized return map with disturbances is ``x_{k+1} = A(xi) x_k + E(xi) d_k``, ``z_k = C x_k``
(C constant). Its H-infinity norm ``||G||_inf = max_w sigma_max(C (e^{jw} I - A)^{-1} E)`` is the
worst-case amplification of a disturbance *sequence* (l2 over strides) into the state deviation; it
also bounds the steady shift under a constant disturbance (the DC gain, w = 0) and, per channel, the
peak of the response to a single step. We solve

    minimize_xi  ||G(xi)||_inf      s.t.  rho(A(xi)) <= rho_max

over the (decentralized) parameters xi: the structure lives in the map xi -> (A, E) (each controller's
own output matrices), so nothing else is needed to keep the design decentralized.

Certificate (discrete bounded real lemma, in the X = P^{-1} form whose only bilinear term is A X, as
the paper's LMI (13)): ``||G||_inf < gamma`` iff there is X > 0 with

    [[X,    A X,  E,       0    ],
     [X A^T, X,   0,       X C^T],
     [E^T,   0,   gamma I, 0    ],
     [0,     C X, 0,       gamma I]]  > 0.

(Schur complements turn it into the usual ``[[A^T P A - P + C^T C / gamma, A^T P E], [*, E^T P E -
gamma I]] < 0``.) The nominal-decay certificate is ``[[W, A W], [W A^T, r^2 W]] > 0`` with r = rho_max.

Method (sequential SDP with a trust region and exact acceptance, the same idea as
:mod:`bmi_tuner.algorithm`)
-----------------------------------------------------------------------------------------------
At xi_l: (1) the exact gamma_l by a frequency sweep (:func:`hinf_norm`); (2) the BRL at fixed xi_l (an
LMI in X, gamma: :func:`brl_certificate`) gives X_l; the Lyapunov equation gives W_l; (3) one convex SDP
in (dxi, D_X, D_W, gamma) with A and E replaced by their first-order Taylor models
``A + sum_k dxi_k dA_k``, ``E + sum_k dxi_k dE_k``, X = X_l^{1/2} (I + D_X) X_l^{1/2} (likewise W), the
bilinear terms linearized (``Y (I + D) ~ Y0 + Y0 D + dY``) and the step bounded by
``||dxi|| <= r_xi``, ``||D_X||_F, ||D_W||_F <= 0.5``; it returns the candidate dxi and a predicted
gamma. (4) The candidate is checked exactly: the TRUE A and E at xi_l + t dxi (t = 1, 1/2, 1/4) must
give ``rho <= rho_max`` and a lower exact gamma; else the trust radius shrinks by 4. After an accepted
step the radius doubles when the actual decrease exceeds half the predicted one, halves when it is below
a quarter. Stops: the SDP predicts a relative decrease below ``ftol`` (``"converged"``: a first-order
stationary point of the linearized problem; ``residual`` is that predicted relative decrease), the trust
radius falls below ``1e-6`` times its initial value (``"stalled"``), ``max_iter``, ``time_limit``,
``"solver_failed"`` or ``"evaluation_failed"``.

The final certificate is recomputed at the returned xi (:func:`brl_certificate` with a margin) and
checked with ``eigvalsh`` of the assembled LMI matrix (:func:`check_brl`), not on the solver's word;
``RobustResult.certificate`` holds it.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Callable

import cvxpy as cp
import numpy as np
from scipy.linalg import solve_discrete_lyapunov
from scipy.optimize import minimize_scalar

from . import _validate as v
from ._sdp import USABLE_STATUSES, sym_sqrt
from .errors import BMIOptionError, BMIShapeError
from .linalg import spectral_radius

#: Statuses of :func:`robust_tune`.
STATUSES = ("converged", "max_iter", "stalled", "solver_failed", "evaluation_failed", "time_limit")
#: Frequencies of the H-infinity sweep on [0, pi] before the local refinement of the largest peaks.
N_FREQUENCIES = 512
#: The certificate's gamma is this factor above the BRL optimum, so the LMI holds with a margin that
#: eigvalsh can see (the solver's optimum sits on the boundary).
CERT_MARGIN = 1.01
#: Trust-region constants (dimensionless).
_TR_GOOD, _TR_POOR = 0.5, 0.25
_R_D = 0.5  # bound on ||D_X||_F, ||D_W||_F (< 1 keeps I + D > 0)
_LINE_SEARCH = (1.0, 0.5, 0.25)
_R_COLLAPSE = 1e-6
_SOLVERS = {"CLARABEL": cp.CLARABEL, "SCS": cp.SCS}
_SOLVER_OPTIONS = {cp.CLARABEL: {"tol_gap_rel": 1e-7, "tol_gap_abs": 1e-9, "tol_feas": 1e-8},
                   cp.SCS: {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iters": 20000}}


class RobustStartError(ValueError):
    """The start point violates rho(A(xi0)) <= rho_max: tune it first (``bmi_tuner.tune``) or raise rho_max."""


@dataclass(frozen=True)
class RobustModel:
    """A(xi), E(xi) and (optionally) their sensitivities, as returned by the user's ``evaluate``.

    Attributes
    ----------
    A : (n, n) array
    E : (n, m) array
    dA : (p, n, n) array or None
    dE : (p, n, m) array or None
    """

    A: np.ndarray
    E: np.ndarray
    dA: np.ndarray | None = None
    dE: np.ndarray | None = None


# --- exact norms and certificate checks --------------------------------------------------------------


def frequency_response_gain(A, E, C, w) -> np.ndarray:
    """sigma_max(C (e^{jw} I - A)^{-1} E) at the frequencies w (rad per stride), (len(w),)."""
    w = np.atleast_1d(np.asarray(w, dtype=float))
    n = A.shape[0]
    M = np.exp(1j * w)[:, None, None] * np.eye(n)[None] - A[None]
    G = C[None] @ np.linalg.solve(M, np.broadcast_to(E, (w.size,) + E.shape))
    return np.linalg.norm(G, ord=2, axis=(1, 2))


def hinf_norm(A, E, C=None, *, n_grid: int = N_FREQUENCIES) -> float:
    """H-infinity norm of (A, E, C) (discrete time, rho(A) < 1), by a sweep and local refinement.

    A lower bound that is exact to the refinement's tolerance (~1e-9 relative) when the peak is found;
    :func:`brl_certificate` gives the matching upper bound. inf if rho(A) >= 1.
    """
    A, E = np.asarray(A, float), np.asarray(E, float)
    C = np.eye(A.shape[0]) if C is None else np.asarray(C, float)
    if spectral_radius(A) >= 1.0:
        return math.inf
    w = np.linspace(0.0, np.pi, n_grid)
    g = frequency_response_gain(A, E, C, w)
    best = float(g.max())
    step = w[1] - w[0]
    for i in np.argsort(-g)[:3]:
        lo, hi = max(0.0, w[i] - step), min(np.pi, w[i] + step)
        r = minimize_scalar(lambda x: -frequency_response_gain(A, E, C, x)[0], bounds=(lo, hi), method="bounded",
                            options={"xatol": 1e-10})
        best = max(best, -float(r.fun))
    return best


def h2_norm(A, E, C=None) -> float:
    """H2 norm sqrt(trace(E^T Q E)), Q the observability Gramian (A^T Q A - Q + C^T C = 0). inf if rho >= 1.

    Equals the root of the summed squared responses to a unit pulse on each channel (a single ground
    step, say), and the RMS of z under unit white noise d.
    """
    A, E = np.asarray(A, float), np.asarray(E, float)
    C = np.eye(A.shape[0]) if C is None else np.asarray(C, float)
    if spectral_radius(A) >= 1.0:
        return math.inf
    Q = solve_discrete_lyapunov(A.T, C.T @ C)
    return float(np.sqrt(max(np.trace(E.T @ Q @ E), 0.0)))


def dc_gain(A, E, C=None) -> float:
    """sigma_max(C (I - A)^{-1} E): the steady shift of z per unit constant d."""
    A, E = np.asarray(A, float), np.asarray(E, float)
    C = np.eye(A.shape[0]) if C is None else np.asarray(C, float)
    return float(np.linalg.norm(C @ np.linalg.solve(np.eye(A.shape[0]) - A, E), 2))


def brl_matrix(A, E, C, X, gamma) -> np.ndarray:
    """The bounded-real-lemma matrix of the module docstring (symmetric, order 2n + m + n_z)."""
    n, m = E.shape
    nz = C.shape[0]
    Z = np.zeros
    M = np.block([
        [X, A @ X, E, Z((n, nz))],
        [X @ A.T, X, Z((n, m)), X @ C.T],
        [E.T, Z((m, n)), gamma * np.eye(m), Z((m, nz))],
        [Z((nz, n)), C @ X, Z((nz, m)), gamma * np.eye(nz)],
    ])
    return 0.5 * (M + M.T)


def check_brl(A, E, C, X, gamma) -> float:
    """Smallest eigenvalue (eigvalsh) of :func:`brl_matrix`, relative to its largest |eigenvalue|;
    > 0 certifies ||G||_inf < gamma (and X > 0, its leading block)."""
    ev = np.linalg.eigvalsh(brl_matrix(np.asarray(A, float), np.asarray(E, float), np.asarray(C, float), np.asarray(X, float), float(gamma)))
    return float(ev[0] / max(abs(ev[-1]), abs(ev[0])))


def check_decay(A, P, r) -> float:
    """Smallest eigenvalue of ``r^2 P - A^T P A`` relative to ``||r^2 P||``, given P > 0
    (> 0 certifies rho(A) < r); -inf if P is not positive definite."""
    P = 0.5 * (P + P.T)
    if np.linalg.eigvalsh(P)[0] <= 0:
        return -math.inf
    M = r * r * P - A.T @ P @ A
    return float(np.linalg.eigvalsh(0.5 * (M + M.T))[0] / (r * r * np.linalg.eigvalsh(P)[-1]))


def decay_certificate(A, r) -> np.ndarray:
    """P (n, n) with A^T P A - r^2 P = -r^2 I (exists iff rho(A) < r)."""
    return solve_discrete_lyapunov((A / r).T, np.eye(A.shape[0]))


@dataclass(frozen=True)
class BRLCertificate:
    """An H-infinity certificate checked with eigvalsh.

    Attributes
    ----------
    gamma : float
        Certified bound: ||G||_inf < gamma.
    X : (n, n) array
    min_eig : float
        :func:`check_brl` at (X, gamma) (> 0: certified).
    gamma_opt : float
        The SDP's optimum (gamma = CERT_MARGIN * gamma_opt).
    status : str
        Solver status.
    c_scale : float
        The LMI is solved for C / c_scale (c_scale = ||C||_2; G is linear in C, so the bound scales
        with it): X certifies ``check_brl(A, E, C / c_scale, X, gamma / c_scale) > 0``. Interior-point
        solvers fail on the unscaled LMI when gamma * ||C|| is far from the order of E and X (measured:
        Clarabel fails on the biped with ||C|| = 16, solves it after scaling).
    """

    gamma: float
    X: np.ndarray
    min_eig: float
    gamma_opt: float
    status: str
    c_scale: float = 1.0

    def check(self, A, E, C) -> float:
        """:func:`check_brl` of this certificate for (A, E, C) (> 0: ||G||_inf < gamma holds)."""
        return check_brl(A, E, np.asarray(C, float) / self.c_scale, self.X, self.gamma / self.c_scale)

    @property
    def certified(self) -> bool:
        return self.min_eig > 0


class _FixedBRL:
    """The BRL at fixed (A, E, C), built once with parameters: (a) minimize gamma; (b) maximize the
    margin t of the LMI at a given gamma (an interior certificate)."""

    def __init__(self, n, m, nz):
        self.A = cp.Parameter((n, n))
        self.E = cp.Parameter((n, m))
        self.C = cp.Parameter((nz, n))
        self.g_fix = cp.Parameter(nonneg=True)
        X = cp.Variable((n, n), symmetric=True)
        g = cp.Variable()
        t = cp.Variable()
        self.X, self.g, self.t = X, g, t

        def lmi(gamma):
            AX = self.A @ X
            CX = self.C @ X
            return cp.bmat([
                [X, AX, self.E, np.zeros((n, nz))],
                [AX.T, X, np.zeros((n, m)), CX.T],
                [self.E.T, np.zeros((m, n)), gamma * np.eye(m), np.zeros((m, nz))],
                [np.zeros((nz, n)), CX, np.zeros((nz, m)), gamma * np.eye(nz)],
            ])

        k = 2 * n + m + nz
        self.p_min = cp.Problem(cp.Minimize(g), [lmi(g) >> 0, X >> 1e-9 * np.eye(n)])
        self.p_margin = cp.Problem(cp.Maximize(t), [lmi(self.g_fix) >> t * np.eye(k), X >> t * np.eye(n), t <= 1.0,
                                                    cp.trace(X) <= 1e3 * n])

    def solve(self, A, E, C, solver, gamma=None):
        """(gamma_opt, X, status); with ``gamma`` given, skip the minimization and centre X at
        CERT_MARGIN * gamma (gamma_opt is then None)."""
        self.A.value, self.E.value, self.C.value = A, E, C
        g_opt = None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            if gamma is None:
                try:
                    self.p_min.solve(solver=solver, **_SOLVER_OPTIONS[solver])
                except cp.error.SolverError as exc:
                    return None, None, f"error: {exc}"
                if self.p_min.status not in USABLE_STATUSES or self.g.value is None:
                    return None, None, str(self.p_min.status)
                g_opt = float(self.g.value)
            self.g_fix.value = CERT_MARGIN * (g_opt if gamma is None else gamma)
            try:
                self.p_margin.solve(solver=solver, **_SOLVER_OPTIONS[solver])
            except cp.error.SolverError as exc:
                return g_opt, None, f"error: {exc}"
        if self.p_margin.status not in USABLE_STATUSES or self.X.value is None:
            return g_opt, None, str(self.p_margin.status)
        return g_opt, 0.5 * (self.X.value + self.X.value.T), str(self.p_margin.status)


def brl_certificate(A, E, C=None, *, solver: str = "CLARABEL") -> BRLCertificate:
    """Certified H-infinity bound of (A, E, C) at fixed matrices, checked with eigvalsh."""
    A, E = np.asarray(A, float), np.asarray(E, float)
    C = np.eye(A.shape[0]) if C is None else np.asarray(C, float)
    cs = float(np.linalg.norm(C, 2))
    fx = _FixedBRL(A.shape[0], E.shape[1], C.shape[0])
    g_opt, X, status = fx.solve(A, E, C / cs, _solver(solver))
    if X is None:
        return BRLCertificate(math.inf, np.full_like(A, np.nan), -math.inf, math.inf if g_opt is None else g_opt * cs, status, cs)
    gamma = CERT_MARGIN * g_opt
    return BRLCertificate(gamma * cs, X, check_brl(A, E, C / cs, X, gamma), g_opt * cs, status, cs)


# --- the linearized SDP ------------------------------------------------------------------------------


class _StepSDP:
    """Linearized robust subproblem (module docstring, step 3), built once with DPP parameters."""

    def __init__(self, n, m, nz, p):
        I = np.eye(n)
        self.par = {
            "Y0": cp.Parameter((n, n)), "EY": cp.Parameter((n * n, p)),  # X0^-1/2 A X0^1/2 and its sensitivities
            "E0": cp.Parameter((n, m)), "EE": cp.Parameter((n * m, p)),  # X0^-1/2 E and its sensitivities
            "Cx": cp.Parameter((nz, n)),  # C X0^1/2
            "V0": cp.Parameter((n, n)), "EV": cp.Parameter((n * n, p)),  # W0^-1/2 A W0^1/2 and its sensitivities
            "inv_r": cp.Parameter(nonneg=True),
            "r2": cp.Parameter(nonneg=True),
        }
        P = self.par
        D = cp.Variable((n, n), symmetric=True)
        Dw = cp.Variable((n, n), symmetric=True)
        d = cp.Variable(p)
        g = cp.Variable()
        self.D, self.Dw, self.d, self.g = D, Dw, d, g
        Ystep = cp.reshape(P["EY"] @ d, (n, n), order="F")
        Estep = cp.reshape(P["EE"] @ d, (n, m), order="F")
        Vstep = cp.reshape(P["EV"] @ d, (n, n), order="F")
        L12 = P["Y0"] + P["Y0"] @ D + Ystep
        L13 = P["E0"] + Estep
        L24 = (I + D) @ P["Cx"].T
        brl = cp.bmat([
            [I + D, L12, L13, np.zeros((n, nz))],
            [L12.T, I + D, np.zeros((n, m)), L24],
            [L13.T, np.zeros((m, n)), g * np.eye(m), np.zeros((m, nz))],
            [np.zeros((nz, n)), L24.T, np.zeros((nz, m)), g * np.eye(nz)],
        ])
        K12 = P["V0"] + P["V0"] @ Dw + Vstep
        decay = cp.bmat([[I + Dw, K12], [K12.T, P["r2"] * (I + Dw)]])
        cons = [brl >> 0, decay >> 0, cp.norm(P["inv_r"] * d) <= 1, cp.norm(D, "fro") <= _R_D, cp.norm(Dw, "fro") <= _R_D]
        self.problem = cp.Problem(cp.Minimize(g), cons)
        if not self.problem.is_dcp(dpp=True):  # pragma: no cover - construction bug
            raise RuntimeError("internal error: the robust step SDP is not DPP")

    def set(self, M: RobustModel, C, X0, W0, r_xi, r):
        P = self.par
        Xh, Xih = sym_sqrt(X0)
        Wh, Wih = sym_sqrt(W0)
        p = M.dA.shape[0]

        def cols(T):  # (p, a, b) -> (a*b, p), column k = vec(T_k) column-major
            return T.transpose(0, 2, 1).reshape(p, -1).T

        P["Y0"].value = Xih @ M.A @ Xh
        P["EY"].value = cols(Xih @ M.dA @ Xh)
        P["E0"].value = Xih @ M.E
        P["EE"].value = cols(Xih @ M.dE)
        P["Cx"].value = C @ Xh
        P["V0"].value = Wih @ M.A @ Wh
        P["EV"].value = cols(Wih @ M.dA @ Wh)
        P["inv_r"].value = 1.0 / r_xi
        P["r2"].value = r * r

    def solve(self, solver):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            try:
                self.problem.solve(solver=solver, **_SOLVER_OPTIONS[solver])
                status = self.problem.status
            except cp.error.SolverError as exc:
                status = f"error: {exc}"
        ok = status in USABLE_STATUSES and self.d.value is not None
        return (np.array(self.d.value, float) if ok else None, float(self.g.value) if ok else math.nan, str(status),
                time.perf_counter() - t0)


# --- results ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobustIterationRecord:
    """One outer iteration of :func:`robust_tune`.

    Attributes
    ----------
    iteration : int
    gamma_start, gamma : float
        Exact H-infinity norm before and after the step (equal if rejected).
    gamma_predicted : float
        The linearized SDP's gamma.
    rho : float
        rho(A) after the step.
    step_norm : float
        ||dxi|| taken (0 if rejected).
    trust_radius : float
        r_xi used by the SDP.
    accepted : str
        ``"t=1"``, ``"t=0.5"``, ``"t=0.25"`` or ``"rejected (why)"``.
    solver_status : str
    seconds : float
        SDPs and exact checks (the user's evaluate calls included).
    """

    iteration: int
    gamma_start: float
    gamma: float
    gamma_predicted: float
    rho: float
    step_norm: float
    trust_radius: float
    accepted: str
    solver_status: str
    seconds: float


@dataclass(frozen=True)
class RobustResult:
    """Outcome of :func:`robust_tune`.

    Attributes
    ----------
    xi : (p,) array
        Last accepted iterate.
    status : str
        One of :data:`STATUSES`.
    message : str
    iterations : int
        SDP rounds.
    residual : float
        Predicted relative decrease of gamma of the last SDP round ((gamma - gamma_pred) / gamma; small
        at a stationary point of the linearized problem).
    gamma_initial, gamma_final : float
        Exact H-infinity norms at xi0 and xi.
    rho_initial, rho_final : float
    rho_max : float
    certificate : BRLCertificate
        At the returned xi, checked with eigvalsh.
    decay_min_eig : float
        :func:`check_decay` of the Lyapunov certificate of rho(A) < rho_max at xi (> 0: certified).
    history : tuple of RobustIterationRecord
    elapsed : float
    """

    xi: np.ndarray
    status: str
    message: str
    iterations: int
    residual: float
    gamma_initial: float
    gamma_final: float
    rho_initial: float
    rho_final: float
    rho_max: float
    certificate: BRLCertificate
    decay_min_eig: float
    history: tuple = field(default_factory=tuple)
    elapsed: float = 0.0


def format_robust_record(r: RobustIterationRecord) -> str:
    """One progress line per outer iteration."""
    return (f"[robust] iter {r.iteration}: gamma {r.gamma_start:.5g} -> {r.gamma:.5g} (predicted {r.gamma_predicted:.5g}), "
            f"rho {r.rho:.4f}, ||dxi|| {r.step_norm:.3g} (radius {r.trust_radius:.3g}), {r.accepted}, {r.solver_status}, {r.seconds:.2f} s")


def _solver(name):
    key = str(name).upper() if isinstance(name, str) else None
    if key not in _SOLVERS:
        raise BMIOptionError(f"solver must be one of {sorted(_SOLVERS)}, got {name!r}")
    return _SOLVERS[key]


def _check_model(M, where, n=None, m=None, p=None, sens=False) -> RobustModel:
    if not isinstance(M, RobustModel):
        raise BMIShapeError(f"evaluate({where}) must return a bmi_tuner.robust.RobustModel, got {type(M).__name__}")
    A, E = np.asarray(M.A, float), np.asarray(M.E, float)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
        raise BMIShapeError(f"evaluate({where}).A must be square (n, n), got shape {A.shape}")
    n_ = A.shape[0]
    if E.ndim != 2 or E.shape[0] != n_ or E.shape[1] == 0:
        raise BMIShapeError(f"evaluate({where}).E must have shape (n, m) = ({n_}, m), got {E.shape}")
    if (n is not None and n_ != n) or (m is not None and E.shape[1] != m):
        raise BMIShapeError(f"evaluate({where}) changed shape: A {A.shape}, E {E.shape} (first call: ({n}, {n}), ({n}, {m}))")
    dA = dE = None
    if sens:
        dA = np.asarray(M.dA, float) if M.dA is not None else None
        dE = np.asarray(M.dE, float) if M.dE is not None else None
        if dA is None or dA.shape != (p, n_, n_):
            raise BMIShapeError(f"evaluate({where}, sensitivity=True).dA must have shape (p, n, n) = ({p}, {n_}, {n_}), got {None if dA is None else dA.shape}")
        if dE is None or dE.shape != (p, n_, E.shape[1]):
            raise BMIShapeError(f"evaluate({where}, sensitivity=True).dE must have shape (p, n, m) = ({p}, {n_}, {E.shape[1]}), got {None if dE is None else dE.shape}")
    return RobustModel(A, E, dA, dE)


def robust_tune(
    evaluate: Callable[[np.ndarray, bool], RobustModel],
    xi0,
    *,
    C=None,
    rho_max: float = 0.5,
    max_iter: int = 30,
    trust_radius: float = 0.05,
    ftol: float = 1e-3,
    solver: str = "CLARABEL",
    time_limit: float | None = None,
    constraint: Callable[[np.ndarray], str] | None = None,
    progress: Callable[[RobustIterationRecord], None] | None = None,
    verbose: bool = False,
) -> RobustResult:
    """Minimize ||C (zI - A(xi))^{-1} E(xi)||_inf subject to rho(A(xi)) <= rho_max (module docstring).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(xi, sensitivity) -> RobustModel``; with ``sensitivity=True`` it must fill dA (p, n, n)
        and dE (p, n, m).
    xi0 : (p,) array_like
        Start; must satisfy rho(A(xi0)) <= rho_max.
    C : (n_z, n) array, optional
        Performance output z = C x (default identity).
    rho_max : float in (0, 1)
    max_iter : int >= 1
    trust_radius : float > 0
        Initial bound on ||dxi|| (xi units).
    ftol : float > 0
        Stop when the SDP predicts a relative decrease of gamma below ftol.
    solver : {"CLARABEL", "SCS"}
    time_limit : float or None
        s, checked between iterations.
    constraint : callable, optional
        ``constraint(xi) -> str``: an extra exact condition on a candidate that the linear model does not
        see (empty string: satisfied; else the reason it is violated). Checked in the acceptance test
        like rho; xi0 must satisfy it.
    progress : callable, optional
        Called with each :class:`RobustIterationRecord`.
    verbose : bool
        Print one line per iteration.

    Returns
    -------
    RobustResult

    Raises
    ------
    BMICallableError, BMIShapeError, BMINonFiniteError, BMIOptionError
        Bad callable, shapes, values or options.
    RobustStartError
        rho(A(xi0)) > rho_max.
    """
    t_start = time.perf_counter()
    v.check_callable("evaluate", evaluate)
    xi = v.check_xi0(xi0)
    rho_max = v.in_range("rho_max", rho_max, 0.0, 1.0, hi_open=True)
    max_iter = v.positive_int("max_iter", max_iter)
    r_xi = v.positive("trust_radius", trust_radius)
    ftol = v.positive("ftol", ftol)
    slv = _solver(solver)
    if time_limit is not None:
        time_limit = v.positive("time_limit", time_limit)
    if progress is not None:
        v.check_callable("progress", progress)
    p = xi.size
    M = _check_model(evaluate(xi.copy(), True), "xi0", p=p, sens=True)
    for name, arr in (("A", M.A), ("E", M.E), ("dA", M.dA), ("dE", M.dE)):
        v.check_finite(f"evaluate(xi0).{name}", arr)
    n, m = M.E.shape
    C = np.eye(n) if C is None else np.asarray(C, dtype=float)
    if C.ndim != 2 or C.shape[1] != n:
        raise BMIShapeError(f"C must have shape (n_z, n) = (n_z, {n}), got {C.shape}")
    v.check_finite("C", C)
    rho = spectral_radius(M.A)
    if rho > rho_max:
        raise RobustStartError(f"rho(A(xi0)) = {rho:.6g} > rho_max = {rho_max:g}: the robust tuner keeps the nominal "
                               "decay bound, so start from a point that meets it (run bmi_tuner.tune with target "
                               "rho_max first) or raise rho_max")
    if constraint is not None:
        v.check_callable("constraint", constraint)
        why0 = constraint(xi.copy())
        if why0:
            raise RobustStartError(f"xi0 violates the constraint: {why0}")
    gamma = hinf_norm(M.A, M.E, C)
    gamma0, rho0 = gamma, rho
    c_scale = float(np.linalg.norm(C, 2))  # the SDPs see C / c_scale and gamma / c_scale (BRLCertificate.c_scale)
    Cn = C / c_scale
    fixed = _FixedBRL(n, m, C.shape[0])
    step = _StepSDP(n, m, C.shape[0], p)
    r0 = r_xi
    history = []
    status, message, residual = "max_iter", "", math.nan
    for it in range(max_iter):
        t_it = time.perf_counter()
        if time_limit is not None and t_it - t_start > time_limit:
            status, message = "time_limit", f"time limit of {time_limit:g} s reached after {it} iteration(s)"
            break
        _, X0, st_fix = fixed.solve(M.A, M.E, Cn, slv, gamma=gamma / c_scale)
        if X0 is None:
            status, message = "solver_failed", f"the fixed-xi BRL SDP failed at iteration {it} ({st_fix}); xi is the last accepted iterate"
            break
        W0 = np.linalg.inv(decay_certificate(M.A, rho_max))
        W0 = W0 / np.linalg.eigvalsh(W0)[0]
        step.set(M, Cn, X0, W0, r_xi, rho_max)
        dxi, g_pred, st, _ = step.solve(slv)
        g_pred = g_pred * c_scale
        if dxi is None:
            status, message = "solver_failed", f"the linearized SDP failed at iteration {it} ({st}); xi is the last accepted iterate"
            break
        residual = (gamma - g_pred) / gamma
        accepted, why = "", ""
        M_new = None
        for t in _LINE_SEARCH:
            cand = xi + t * dxi
            try:
                Mc = _check_model(evaluate(cand.copy(), False), f"xi at iteration {it}", n, m)
            except (FloatingPointError, ArithmeticError, np.linalg.LinAlgError) as exc:  # pragma: no cover - model-specific
                why = f"evaluate failed: {exc}"
                continue
            if not (np.all(np.isfinite(Mc.A)) and np.all(np.isfinite(Mc.E))):
                why = "non-finite A/E"
                continue
            rho_c = spectral_radius(Mc.A)
            if rho_c > rho_max:
                why = f"rho {rho_c:.4f} > rho_max"
                continue
            if constraint is not None:
                why = constraint(cand.copy())
                if why:
                    continue
            g_c = hinf_norm(Mc.A, Mc.E, C)
            if g_c < gamma:
                accepted, M_new, xi_new, rho_new, g_new, t_acc = f"t={t:g}", Mc, cand, rho_c, g_c, t
                break
            why = f"gamma {g_c:.5g} >= {gamma:.5g}"
        pred = gamma - g_pred
        if accepted:
            ratio = (gamma - g_new) / pred if pred > 0 else 0.0
            rec = RobustIterationRecord(it, gamma, g_new, g_pred, rho_new, t_acc * float(np.linalg.norm(dxi)), r_xi, accepted, st,
                                        time.perf_counter() - t_it)
            if t_acc == 1.0 and ratio > _TR_GOOD:
                r_xi *= 2.0
            elif ratio < _TR_POOR:
                r_xi *= 0.5
            xi, gamma, rho = xi_new, g_new, rho_new
            M = _check_model(evaluate(xi.copy(), True), f"xi at iteration {it + 1}", n, m, p, sens=True)
            if not (np.all(np.isfinite(M.dA)) and np.all(np.isfinite(M.dE))):
                history.append(rec)
                _report(rec, progress, verbose)
                status, message = "evaluation_failed", f"sensitivities non-finite at iteration {it + 1}"
                break
        else:
            rec = RobustIterationRecord(it, gamma, gamma, g_pred, rho, 0.0, r_xi, f"rejected ({why})", st, time.perf_counter() - t_it)
            r_xi *= 0.25
        history.append(rec)
        _report(rec, progress, verbose)
        if 0 <= residual < ftol:
            status, message = "converged", (f"the linearized SDP predicts a relative decrease of {residual:.3g} < ftol = {ftol:g}: "
                                            f"a stationary point of the linearized problem (gamma {gamma:.6g})")
            break
        if r_xi < _R_COLLAPSE * r0:
            status, message = "stalled", f"trust radius collapsed to {r_xi:.3g} (the linear model is not predictive here); gamma {gamma:.6g}"
            break
    else:
        message = f"max_iter = {max_iter} iterations reached; gamma {gamma:.6g}"
    cert = brl_certificate(M.A, M.E, C, solver=solver)
    dec = check_decay(M.A, decay_certificate(M.A, rho_max), rho_max) if rho < rho_max else -math.inf
    return RobustResult(xi.copy(), status, message, len(history), float(residual), gamma0, gamma, rho0, rho, rho_max, cert, dec,
                        tuple(history), time.perf_counter() - t_start)


def _report(rec, progress, verbose):
    if verbose:
        print(format_robust_record(rec), flush=True)
    if progress is not None:
        progress(rec)
