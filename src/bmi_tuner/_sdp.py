"""The convex subproblem of one inner round, built once and re-solved with new data.

See the module docstring of :mod:`bmi_tuner.algorithm` for the mathematics. Two statements of the same
subproblem: :class:`LinearizedSDP`, what the tuner solves, writes the data of SCS's / Clarabel's
standard conic form ``min q.x s.t. A x + s = b, s in K`` directly (numpy/scipy; the sparsity pattern is
built once per shape, each solve writes only values); :class:`CvxpyLinearizedSDP`, the reference, states
it in cvxpy with DPP parameters. ``tests/bmi_tuner/test_sdp_direct.py`` solves random instances both ways.

The subproblem is written in coordinates normalized by the current Lyapunov matrix W0:
``W = W0^{1/2} (I + D) W0^{1/2}`` and ``Y(dxi) = W0^{-1/2} A_hat(dxi) W0^{1/2}``. The congruence
``blkdiag(W0^{-1/2}, W0^{-1/2})`` turns LMI (13) into
``[[I + D, Y (I + D)], [*, (1 - mu) (I + D)]] >= 0``, whose bilinear terms ``E D`` and
``(mu - mu0) D`` (E the step of Y) are dropped inside a trust region. Normalizing keeps the data of
order one whatever the scale of W, and makes the trust region on D a relative one on W.

Sizes for the target problem (n = 18, p = 78, m = 1 factor): one PSD cone of order 2n = 36 (one per
factor of a product-structured Jacobian), two second-order cones (||dxi||^2 <= eta and the trust
region) and n(n+1)/2 + p + 2 = 251 scalar unknowns. The bounds
I <= W <= kappa I are NOT cones of the SDP: W >= I is restored by rescaling (LMI (13) is homogeneous
in W) and cond(W) <= kappa is checked on each candidate, which is rejected (and the trust region
shrunk) if it fails. Two extra n x n cones for these bounds tripled the solve time (1.3 s against
0.4 s measured at n = 18, Clarabel/faer, 15 against 11 interior-point iterations).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import cvxpy as cp
import numpy as np
import scipy.sparse as sp

#: Statuses of cvxpy that carry a usable point. The inaccurate one is used only after the point has
#: been checked against the true BMI by the caller (never taken as optimal on trust).
USABLE_STATUSES = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)

#: Solver options. Measured at n = 18, p = 78 on the 2-core machine (load ~3 from other jobs):
#: SCS (default) with warm start from the previous inner round: 0.05-0.1 s per solve at
#: eps = 1e-4 (1e-5 took as long per solve and needed more outer iterations on the harder
#: benchmark); Clarabel (fallback): 0.5-1 s per solve, even with the supernodal ``faer``
#: factorization, which is itself 3-6x faster than the default QDLDL on the dense 666 x 666 block
#: that the 36 x 36 PSD cone puts in the KKT matrix (interior-point cost grows like the cube of
#: that block). Low accuracy is safe here: every candidate is re-checked against the exact BMI
#: (exact mu, exact objective) before it is accepted, so an inaccurate solve can only cost a
#: rejected round, never an infeasible iterate. Clarabel's gap tolerance 1e-6 (instead of 1e-8)
#: saves 4 of 15 interior-point iterations for the same reason.
CLARABEL_OPTIONS = {"direct_solve_method": "faer", "tol_gap_rel": 1e-6, "tol_gap_abs": 1e-6, "tol_feas": 1e-7}
#: SCS's iteration cap: an unconverged answer comes back as "optimal_inaccurate" and is checked like any
#: other; without the cap a hard round took up to 20000 iterations (~2 s) for no better step.
SCS_OPTIONS = {"eps_abs": 1e-4, "eps_rel": 1e-4, "max_iters": 2500}


@dataclass(frozen=True)
class SDPSolution:
    """What one convex solve returned (in original coordinates).

    Attributes
    ----------
    W : tuple of m (n, n) arrays, or None
        ``W0_j^{1/2} (I + D_j) W0_j^{1/2}``, one per factor of the Jacobian (m = 1: one matrix).
    dxi : (p,) array or None
    mu : float
        mu of the linearized LMI (an estimate; the caller recomputes the exact one for W, dxi).
    objective : float
        Optimal value of the convex subproblem.
    status : str
        cvxpy status string (``"optimal"``, ``"optimal_inaccurate"``, ``"infeasible"``, ...), or
        ``"error: <text>"`` when the solver raised.
    solver : str
    seconds : float
        Wall time of ``problem.solve`` (parameter update + solver).
    note : str
        E.g. ``"CLARABEL fallback after SCS: <status>"`` when this answer came from the fallback.
    iterations : int
        The solver's iterations (SCS: ADMM, Clarabel: interior point; 0 if unknown).
    """

    W: np.ndarray | None
    dxi: np.ndarray | None
    mu: float
    objective: float
    status: str
    solver: str
    seconds: float
    note: str = ""
    iterations: int = 0

    @property
    def usable(self) -> bool:
        return self.status in USABLE_STATUSES and self.W is not None


def sym_sqrt(W: np.ndarray):
    """``(W^{1/2}, W^{-1/2})`` of a symmetric positive definite (n, n) matrix."""
    w, V = np.linalg.eigh(0.5 * (W + W.T))
    s = np.sqrt(w)
    return (V * s) @ V.T, (V / s) @ V.T


class CvxpyLinearizedSDP:
    """Linearization of the BMI (12)-(15) around (dxi0, W0, mu0) with a trust region.

    Built once for given (n, p, eps, m); :meth:`set_outer` stores the factors of A(xi_l) and their
    sensitivities, :meth:`set_point` the linearization point, trust radius and weights, :meth:`solve`
    re-solves. The problem is DPP (checked at construction), so a re-solve only re-evaluates the
    affine map from parameter values to solver data; the expensive sum over the p sensitivities is
    one (n^2, p) parameter per factor, ``E_j[:, k] = vec(W0_{j+1}^{-1/2} dA_j/dxi_k W0_j^{1/2})``.

    With ``m > 1`` the Jacobian is the product ``A = A_m ... A_1`` of m factors (e.g. the two steps of
    a period-two gait) and the certificate has one Lyapunov matrix per factor, ``W_1, ..., W_m``
    (cyclically, ``W_{m+1} = W_1``): one LMI ``[[W_{j+1}, A_j W_j], [*, (1 - mu) W_j]] > 0`` per
    factor, which gives ``rho(A) <= (1 - mu)^{m/2}``. ``m = 1`` is the paper's LMI (13).

    Parameters
    ----------
    n : int
        State dimension (order of the Jacobian).
    p : int
        Number of parameters.
    eps : float
        Margin of the strict LMI (13), imposed as ``>= eps * I`` in normalized coordinates (which
        implies ``>= eps * I`` in the original ones since W0 >= I).
    m : int
        Number of factors of the Jacobian (1: plain).
    """

    def __init__(self, n: int, p: int, eps: float, m: int = 1):
        self.n, self.p, self.m = n, p, m
        I = np.eye(n)
        Ds = [cp.Variable((n, n), symmetric=True, name=f"D{j}") for j in range(m)]
        d = cp.Variable(p, name="dxi")
        mu = cp.Variable(name="mu")
        eta = cp.Variable(name="eta")
        self._vars = (Ds, d, mu, eta)
        par = {
            "one_minus_mu0": cp.Parameter(name="one_minus_mu0"),
            "inv_rd": cp.Parameter(nonneg=True, name="inv_rd"),  # 1 / trust radius of dxi
            "inv_rD_": cp.Parameter(nonneg=True, name="inv_rD"),  # 1 / trust radius of D
            "inv_rd_d0": cp.Parameter(p, name="inv_rd_d0"),
            "w_mu": cp.Parameter(nonneg=True, name="w_mu"),
            "w_eta": cp.Parameter(nonneg=True, name="w_eta"),
            "mu_lb": cp.Parameter(name="mu_lb"),
        }
        for j in range(m):
            par[f"Y0_{j}"] = cp.Parameter((n, n), name=f"Y0_{j}")  # W0_{j+1}^{-1/2} A_hat_j(dxi0) W0_j^{1/2}
            par[f"E_{j}"] = cp.Parameter((n * n, p), name=f"E_{j}")  # columns vec(W0_{j+1}^{-1/2} A_jk W0_j^{1/2})
            par[f"E_d0_{j}"] = cp.Parameter(n * n, name=f"E_d0_{j}")  # E_j @ dxi0
        self._par = par
        constraints = []
        for j in range(m):
            Dj, Dnext = Ds[j], Ds[(j + 1) % m]
            Estep = cp.reshape(par[f"E_{j}"] @ d - par[f"E_d0_{j}"], (n, n), order="F")
            Y0 = par[f"Y0_{j}"]
            L12 = Y0 + Y0 @ Dj + Estep
            L22 = par["one_minus_mu0"] * Dj + (1 - mu) * I
            constraints.append(cp.bmat([[I + Dnext, L12], [L12.T, L22]]) >> eps * np.eye(2 * n))
        constraints += [
            cp.sum_squares(d) <= eta,
            # One trust region for the step: ||dxi - dxi0||^2 / rd^2 + sum_j ||D_j||_F^2 / rD^2 <= 1.
            cp.sum_squares(par["inv_rd"] * d - par["inv_rd_d0"]) + sum(cp.sum_squares(par["inv_rD_"] * Dj) for Dj in Ds) <= 1,
            mu >= par["mu_lb"],
        ]
        self.problem = cp.Problem(cp.Minimize(-par["w_mu"] * mu + par["w_eta"] * eta), constraints)
        if not self.problem.is_dcp(dpp=True):  # pragma: no cover - a construction bug, not a user error
            raise RuntimeError("internal error: the linearized SDP is not DPP; re-solves would re-canonicalize")
        self._W0h = None
        self.setup_seconds = 0.0

    def compile(self, solver: str) -> float:
        """Canonicalize once for ``solver`` (cached by cvxpy for later solves); returns the seconds spent.

        Needs parameter values (call :meth:`set_point` first). This one-time cost (about 1-2 s at
        n = 18, p = 78) would otherwise be paid inside the first convex solve.
        """
        t0 = time.perf_counter()
        self.problem.get_problem_data(solver)
        self.setup_seconds += time.perf_counter() - t0
        return self.setup_seconds

    def set_outer(self, factors, sens) -> None:
        """Store the m factors A_j(xi_l) (each (n, n)) and their sensitivities (each (p, n, n))."""
        self._F = list(factors)
        self._S = list(sens)

    def set_point(self, dxi0, W0, mu0, *, r_dxi, r_W, w_mu, w_eta, mu_lb) -> None:
        """Set the linearization point, the trust radii and the objective weights.

        ``W0`` is a sequence of m matrices; ``r_dxi`` bounds ``||dxi - dxi0||`` and ``r_W`` bounds
        ``sqrt(sum_j ||D_j||_F^2)`` (a relative change of the W_j).
        """
        par, m = self._par, self.m
        roots = [sym_sqrt(Wj) for Wj in W0]
        self._W0h = [h for h, _ in roots]
        for j in range(m):
            Wh_j = roots[j][0]
            Wih_next = roots[(j + 1) % m][1]
            Ahat0 = self._F[j] + np.tensordot(dxi0, self._S[j], axes=1)
            par[f"Y0_{j}"].value = Wih_next @ Ahat0 @ Wh_j
            Ek = Wih_next @ self._S[j] @ Wh_j  # (p, n, n)
            E = Ek.transpose(0, 2, 1).reshape(self.p, -1).T  # column k = vec(E_k), column-major
            par[f"E_{j}"].value = E
            par[f"E_d0_{j}"].value = E @ dxi0
        par["one_minus_mu0"].value = 1.0 - mu0
        par["inv_rd"].value = 1.0 / r_dxi
        par["inv_rD_"].value = 1.0 / r_W
        par["inv_rd_d0"].value = dxi0 / r_dxi
        par["w_mu"].value = w_mu
        par["w_eta"].value = w_eta
        par["mu_lb"].value = mu_lb

    def solve(self, solver: str, warm_start: bool = True) -> SDPSolution:
        """Solve with ``solver`` (``"SCS"`` or ``"CLARABEL"``); never raises on solver failure.

        ``warm_start`` makes cvxpy pass SCS its previous primal-dual point (cvxpy keeps it only after
        an optimal solve); Clarabel ignores it.
        """
        opts = dict(CLARABEL_OPTIONS) if solver == cp.CLARABEL else dict(SCS_OPTIONS)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # "Solution may be inaccurate": the caller checks every candidate exactly.
                warnings.simplefilter("ignore", UserWarning)
                self.problem.solve(solver=solver, warm_start=warm_start, **opts)
            status = self.problem.status
        except cp.error.SolverError as exc:
            status = f"error: {exc}"
        seconds = time.perf_counter() - t0
        Ds, d, mu, _eta = self._vars
        if status in USABLE_STATUSES and all(Dj.value is not None for Dj in Ds):
            Ws = []
            for Dj, Wh in zip(Ds, self._W0h):
                Dv = 0.5 * (Dj.value + Dj.value.T)
                Wj = Wh @ (np.eye(self.n) + Dv) @ Wh
                Ws.append(0.5 * (Wj + Wj.T))
            return SDPSolution(tuple(Ws), np.array(d.value, dtype=float), float(mu.value), float(self.problem.value), status, solver, seconds)
        return SDPSolution(None, None, float("nan"), float("nan"), status, solver, seconds)


# ------------------------------------------------------------------------------------------------------
# The same subproblem assembled directly in the solvers' standard conic form (no cvxpy canonicalization)
# ------------------------------------------------------------------------------------------------------

#: SCS's ``status_val`` -> cvxpy's status string (the same map cvxpy applies, so both formulations report
#: alike). 0 ("unfinished") and the failures are solver errors.
_SCS_STATUS = {1: cp.OPTIMAL, 2: cp.OPTIMAL_INACCURATE, -1: cp.UNBOUNDED, -6: cp.UNBOUNDED_INACCURATE,
               -2: cp.INFEASIBLE, -7: cp.INFEASIBLE_INACCURATE}
#: Clarabel's ``str(solution.status)`` -> cvxpy's status string (cvxpy's own map).
_CLARABEL_STATUS = {"Solved": cp.OPTIMAL, "AlmostSolved": cp.OPTIMAL_INACCURATE, "PrimalInfeasible": cp.INFEASIBLE,
                    "AlmostPrimalInfeasible": cp.INFEASIBLE_INACCURATE, "DualInfeasible": cp.UNBOUNDED,
                    "AlmostDualInfeasible": cp.UNBOUNDED_INACCURATE, "MaxIterations": cp.USER_LIMIT,
                    "MaxTime": cp.USER_LIMIT}
_SQRT2 = float(np.sqrt(2.0))
#: Solve for the step in trust-region units: ``dxi = dxi0 + r_dxi u_d``, ``D_j = r_W u_D`` (a change of
#: variables; the solution maps back exactly). Without it the trust-region cone mixes its bound 1 with
#: coefficients 1/r ~ 1e3-1e4 at small radii; replayed on the 26 SDPs of the first degree-3 biped BMI
#: (n = 17, p = 312), SCS needed 8275 iterations with it and 22850 without (CPU 8.7 s against 21.8 s).
SCALED = True


def svec_positions(N: int, triangle: str) -> np.ndarray:
    """Position of entry (r, c) of a symmetric N x N matrix in a solver's scaled triangle vector.

    Both SCS and Clarabel store a PSD cone of order N as the N(N+1)/2 entries of one triangle, column
    by column, the off-diagonal ones multiplied by sqrt(2) (so that the vector inner product is the
    trace inner product): SCS the lower triangle (``triangle="lower"``), Clarabel the upper one
    (``"upper"``). Returns the symmetric (N, N) int array ``pos`` with ``svec[pos[r, c]]`` the entry of
    the pair {r, c}.
    """
    if triangle == "lower":
        rows, cols = np.triu_indices(N)  # (r <= c) row by row = the lower triangle (c, r) column by column
        rows, cols = cols, rows
    elif triangle == "upper":
        rows, cols = np.tril_indices(N)  # (r >= c) row by row = the upper triangle (c, r) column by column
        rows, cols = cols, rows
    else:  # pragma: no cover - internal
        raise ValueError(f"triangle must be 'lower' or 'upper', got {triangle!r}")
    pos = np.empty((N, N), dtype=np.int64)
    k = np.arange(rows.size)
    pos[rows, cols] = k
    pos[cols, rows] = k
    return pos


class _Layout:
    """Rows and columns of the conic form ``min q.x s.t. A x + s = b, s in K`` of the linearized SDP.

    Unknowns x = (D_1, ..., D_m, dxi, mu, eta): D_j by its upper triangle (``np.triu_indices(n)``
    order, unscaled entries), then the p entries of dxi, mu and eta. Rows, in the cone order both
    solvers accept: one nonnegative row (``mu >= mu_lb``), the second-order cone
    ``||((eta - 1)/2, dxi)|| <= (eta + 1)/2`` (that is ``||dxi||^2 <= eta``), the trust region
    ``||(inv_rd (dxi - dxi0), inv_rD vec D_1, ...)|| <= 1`` (vec in the trace-norm scaling: the Frobenius
    norm of the symmetric D_j), and m PSD cones of order 2n, ``svec(LMI_j - eps I)``.

    The sparsity pattern depends only on (n, p, m) and the solver's triangle; :meth:`values` fills
    the entries of A for a linearization point, in the order of the stored (sorted) pattern.
    """

    def __init__(self, n: int, p: int, m: int, triangle: str):
        self.n, self.p, self.m, self.triangle = n, p, m, triangle
        nt = n * (n + 1) // 2
        self.nt = nt
        self.ti, self.tk = np.triu_indices(n)
        self.off = self.ti != self.tk
        self.scale = np.where(self.off, _SQRT2, 1.0)  # trace-norm scaling of the entries of D
        self.oD = [j * nt for j in range(m)]
        self.od = m * nt
        self.omu = self.od + p
        self.oeta = self.omu + 1
        self.nx = self.oeta + 1
        self.r_soc1 = 1
        self.r_soc2 = self.r_soc1 + p + 2
        self.ns = (2 * n) * (2 * n + 1) // 2
        self.r_psd = [self.r_soc2 + 1 + p + m * nt + j * self.ns for j in range(m)]
        self.nrows = self.r_psd[-1] + self.ns
        self.pos = svec_positions(2 * n, triangle)
        pos = self.pos
        ar_n, ar_p = np.arange(n), np.arange(p)
        rows, cols = [], []

        def add(r, c):
            r, c = np.broadcast_arrays(np.asarray(r, dtype=np.int64), np.asarray(c, dtype=np.int64))
            rows.append(r.ravel())
            cols.append(c.ravel())

        add(0, self.omu)                                            # mu >= mu_lb
        add([self.r_soc1, self.r_soc1 + 1], self.oeta)              # (eta +- 1) / 2
        add(self.r_soc1 + 2 + ar_p, self.od + ar_p)                 # dxi
        add(self.r_soc2 + 1 + ar_p, self.od + ar_p)                 # inv_rd dxi
        for j in range(m):
            add(self.r_soc2 + 1 + p + j * nt + np.arange(nt), self.oD[j] + np.arange(nt))  # inv_rD D_j
        # Per factor j: the entries of the PSD cone (positions of the lower triangle of the 2n x 2n LMI).
        self._seg = []
        for j in range(m):
            R, jn = self.r_psd[j], (j + 1) % m
            start = sum(r.size for r in rows)
            add(R + pos[self.tk, self.ti], self.oD[jn] + np.arange(nt))           # I + D_{j+1} (upper left)
            add(R + pos[n + self.tk, n + self.ti], self.oD[j] + np.arange(nt))    # (1 - mu0) D_j (lower right)
            add(R + pos[n + ar_n, n + ar_n], self.omu)                            # -mu I (lower right)
            # Y0 D_j in L12 = Y0 + Y0 D_j + E (dxi - dxi0); the lower-left block holds L12^T, entry (n + a, b)
            # = L12[b, a]. D_j's entry (i, k) adds Y0[b, i] at a = k and (i != k) Y0[b, k] at a = i.
            add(R + pos[n + self.tk[:, None], ar_n[None, :]], (self.oD[j] + np.arange(nt))[:, None])
            offk = np.flatnonzero(self.off)
            add(R + pos[n + self.ti[offk][:, None], ar_n[None, :]], (self.oD[j] + offk)[:, None])
            # E: column k of dxi adds E_k[b, a] at (n + a, b); ordered (k, a, b)
            add(R + pos[n + ar_n[None, :, None], ar_n[None, None, :]], (self.od + ar_p)[:, None, None])
            self._seg.append(start)
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        self.nnz = rows.size
        order = np.lexsort((rows, cols))
        rs, cs = rows[order], cols[order]
        dup = (np.diff(rs) == 0) & (np.diff(cs) == 0)
        if dup.any():  # pragma: no cover - a construction bug
            raise RuntimeError("internal error: the conic form of the linearized SDP has duplicate entries")
        self.order = order
        self.indices = rs.astype(np.int32)
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(cs, minlength=self.nx))]).astype(np.int32)
        self.col_of_entry = cs
        self._offk = np.flatnonzero(self.off)

    def values(self, Y0s, Es, one_minus_mu0, inv_rd, inv_rD) -> np.ndarray:
        """Entries of A (in the stored CSC order) for the normalized factors Y0_j (each (n, n)) and
        sensitivity blocks E_j (each (p, n, n), ``E_j[k] = W0_{j+1}^{-1/2} dA_j/dxi_k W0_j^{1/2}``)."""
        n, p, m = self.n, self.p, self.m
        parts = [np.array([-1.0, -0.5, -0.5]), np.full(p, -1.0), np.full(p, -inv_rd)]
        parts += [-inv_rD * self.scale] * m
        for j in range(m):
            Y0, E = Y0s[j], Es[j]
            parts.append(-self.scale)                                  # +D_{j+1}, scaled, moved to the left side
            parts.append(-one_minus_mu0 * self.scale)
            parts.append(np.ones(n))                                   # -(-mu)
            parts.append((-_SQRT2 * Y0.T[self.ti]).ravel())
            parts.append((-_SQRT2 * Y0.T[self.tk[self._offk]]).ravel())
            parts.append((-_SQRT2 * E.transpose(0, 2, 1)).ravel())
        vals = np.concatenate(parts)
        return vals[self.order]

    def matrix(self, vals):
        return sp.csc_matrix((vals, self.indices, self.indptr), shape=(self.nrows, self.nx))

    def rhs(self, L12c, eps, mu_lb, inv_rd_d0) -> np.ndarray:
        """b for the constant parts ``L12c_j = Y0_j - mat(E_j dxi0)`` of the off-diagonal blocks."""
        n, p = self.n, self.p
        b = np.zeros(self.nrows)
        b[0] = -mu_lb
        b[self.r_soc1], b[self.r_soc1 + 1] = 0.5, -0.5
        b[self.r_soc2] = 1.0
        b[self.r_soc2 + 1:self.r_soc2 + 1 + p] = -inv_rd_d0
        diag = self.pos[np.arange(2 * n), np.arange(2 * n)]
        ll = self.pos[n + np.arange(n)[:, None], np.arange(n)[None, :]]  # (a, b) -> entry (n + a, b)
        for j, L in enumerate(L12c):
            R = self.r_psd[j]
            b[R + diag] = 1.0 - eps
            b[R + ll] = _SQRT2 * L.T
        return b

    def unpack(self, x):
        """(D_1, ..., D_m) symmetric (n, n), dxi (p,), mu, eta from the solver's x."""
        n = self.n
        Ds = []
        for j in range(self.m):
            D = np.zeros((n, n))
            v = x[self.oD[j]:self.oD[j] + self.nt]
            D[self.ti, self.tk] = v
            D[self.tk, self.ti] = v
            Ds.append(D)
        return Ds, np.array(x[self.od:self.omu], dtype=float), float(x[self.omu]), float(x[self.oeta])


class LinearizedSDP:
    """The linearized BMI of :class:`CvxpyLinearizedSDP`, assembled directly in SCS's / Clarabel's conic form.

    Same mathematics, same interface (:meth:`set_outer`, :meth:`set_point`, :meth:`solve`) and same
    statuses as the cvxpy formulation, which stays the reference (``tests/bmi_tuner/test_sdp_direct.py``
    solves random instances both ways). cvxpy's DPP canonicalization of that formulation builds a
    parameter-to-data tensor with one slice per entry of the (n^2, p) parameter E; its one-off cost grew
    to minutes at the follow-ups' sizes (n = 28..36, p = 275..325). Here the sparsity pattern of A is
    computed once per (n, p, m) and solver triangle (index arithmetic, milliseconds), and each solve only
    writes the entries of A, b and q: O(p n^2 + n^3) numbers, from which the solver is set up afresh
    (A changes with W0 every round, and SCS's workspace can only update b and c).

    Parameters
    ----------
    n, p, eps, m : see :class:`CvxpyLinearizedSDP`.
    """

    def __init__(self, n: int, p: int, eps: float, m: int = 1):
        t0 = time.perf_counter()
        self.n, self.p, self.m, self.eps = n, p, m, eps
        self._layouts = {}
        self._layout("lower")  # SCS's, the default solver's (Clarabel's is built when first used)
        self._W0h = None
        self._warm = None
        self.setup_seconds = time.perf_counter() - t0

    def _layout(self, triangle):
        if triangle not in self._layouts:
            t0 = time.perf_counter()
            self._layouts[triangle] = _Layout(self.n, self.p, self.m, triangle)
            if hasattr(self, "setup_seconds"):
                self.setup_seconds += time.perf_counter() - t0
        return self._layouts[triangle]

    def compile(self, solver: str) -> float:
        """Build the pattern for ``solver`` if not yet built (milliseconds); returns the setup seconds so far."""
        self._layout("upper" if solver == cp.CLARABEL else "lower")
        return self.setup_seconds

    def set_outer(self, factors, sens) -> None:
        """Store the m factors A_j(xi_l) (each (n, n)) and their sensitivities (each (p, n, n))."""
        self._F = [np.asarray(F, dtype=float) for F in factors]
        self._S = [np.asarray(S, dtype=float) for S in sens]

    def set_point(self, dxi0, W0, mu0, *, r_dxi, r_W, w_mu, w_eta, mu_lb) -> None:
        """As :meth:`CvxpyLinearizedSDP.set_point`."""
        m = self.m
        dxi0 = np.asarray(dxi0, dtype=float)
        roots = [sym_sqrt(Wj) for Wj in W0]
        self._W0h = [h for h, _ in roots]
        Y0s, Es, L12c = [], [], []
        for j in range(m):
            Wh_j, Wih_next = roots[j][0], roots[(j + 1) % m][1]
            Ahat0 = self._F[j] + np.tensordot(dxi0, self._S[j], axes=1)
            Y0 = Wih_next @ Ahat0 @ Wh_j
            E = np.matmul(np.matmul(Wih_next, self._S[j]), Wh_j)  # (p, n, n)
            Y0s.append(Y0)
            Es.append(E)
            L12c.append(Y0 - np.tensordot(dxi0, E, axes=1))
        self._point = dict(Y0s=Y0s, Es=Es, L12c=L12c, dxi0=dxi0, one_minus_mu0=1.0 - mu0, inv_rd=1.0 / r_dxi, inv_rD=1.0 / r_W,
                           inv_rd_d0=dxi0 / r_dxi, w_mu=w_mu, w_eta=w_eta, mu_lb=mu_lb)

    def data(self, solver: str):
        """``(A, b, q, layout, x0, c)`` of the current point for ``solver`` (scipy CSC A), in the unknowns
        ``u`` of ``x = x0 + c * u`` (see :data:`SCALED`; x0 = 0 and c = 1 without it)."""
        lay = self._layout("upper" if solver == cp.CLARABEL else "lower")
        pt = self._point
        vals = lay.values(pt["Y0s"], pt["Es"], pt["one_minus_mu0"], pt["inv_rd"], pt["inv_rD"])
        b = lay.rhs(pt["L12c"], self.eps, pt["mu_lb"], pt["inv_rd_d0"])
        q = np.zeros(lay.nx)
        q[lay.omu], q[lay.oeta] = -pt["w_mu"], pt["w_eta"]
        x0, c = np.zeros(lay.nx), np.ones(lay.nx)
        if SCALED:
            x0[lay.od:lay.omu] = pt["dxi0"]
            c[:lay.od] = 1.0 / pt["inv_rD"]
            c[lay.od:lay.omu] = 1.0 / pt["inv_rd"]
            A0 = lay.matrix(vals)
            b = b - A0 @ x0
            vals = vals * c[lay.col_of_entry]
            q = q * c
        return lay.matrix(vals), b, q, lay, x0, c

    def solve(self, solver: str, warm_start: bool = True) -> SDPSolution:
        """Solve with ``solver`` (``"SCS"`` or ``"CLARABEL"``); never raises on solver failure.

        ``warm_start``: SCS starts from the previous optimal primal-dual point (as cvxpy does: kept only
        after an ``"optimal"`` solve); Clarabel (interior point) has no warm start.
        """
        t0 = time.perf_counter()
        x, iters = None, 0
        try:
            A, b, q, lay, x0, c = self.data(solver)
            if solver == cp.CLARABEL:
                status, u, iters = self._clarabel(A, b, q, lay)
            else:
                status, u, iters = self._scs(A, b, q, lay, warm_start)
            x = None if u is None else x0 + c * u
            q = q / c
        except Exception as exc:  # the solvers raise plain exceptions (e.g. a failed factorization)
            status = f"error: {type(exc).__name__}: {exc}"
        seconds = time.perf_counter() - t0
        if status in USABLE_STATUSES and x is not None and np.all(np.isfinite(x)):
            Ds, d, mu, _eta = lay.unpack(x)
            Ws = []
            for Dv, Wh in zip(Ds, self._W0h):
                Wj = Wh @ (np.eye(self.n) + Dv) @ Wh
                Ws.append(0.5 * (Wj + Wj.T))
            return SDPSolution(tuple(Ws), d, mu, float(q @ x), status, solver, seconds, iterations=iters)
        return SDPSolution(None, None, float("nan"), float("nan"), status, solver, seconds, iterations=iters)

    def _scs(self, A, b, q, lay, warm_start):
        import scs

        cone = {"l": 1, "q": [lay.p + 2, 1 + lay.p + lay.m * lay.nt], "s": [2 * lay.n] * lay.m}
        solver = scs.SCS({"A": A, "b": b, "c": q}, cone, verbose=False, **SCS_OPTIONS)
        if warm_start and self._warm is not None:
            res = solver.solve(warm_start=True, **self._warm)
        else:
            res = solver.solve(warm_start=False)
        status = _SCS_STATUS.get(res["info"]["status_val"], cp.SOLVER_ERROR)
        if status == cp.OPTIMAL:
            self._warm = {"x": res["x"], "y": res["y"], "s": res["s"]}
        return status, res["x"], int(res["info"]["iter"])

    def _clarabel(self, A, b, q, lay):
        import clarabel

        settings = clarabel.DefaultSettings()
        settings.verbose = False
        for k, val in CLARABEL_OPTIONS.items():
            setattr(settings, k, val)
        cones = [clarabel.NonnegativeConeT(1), clarabel.SecondOrderConeT(lay.p + 2),
                 clarabel.SecondOrderConeT(1 + lay.p + lay.m * lay.nt)] + [clarabel.PSDTriangleConeT(2 * lay.n)] * lay.m
        P = sp.csc_matrix((lay.nx, lay.nx))
        sol = clarabel.DefaultSolver(P, q, A, b, cones, settings).solve()
        status = _CLARABEL_STATUS.get(str(sol.status), cp.SOLVER_ERROR)
        return status, np.asarray(sol.x, dtype=float), int(sol.iterations)
