"""Poincaré map of the decentralized closed loop, its Jacobian A(xi) and the sensitivity dA/dxi.

P(x, xi) is the two-step return map on the right-stance section (start of right stance, just after the
left-to-right impact). Its Jacobian at the invariant fixed point x* is, with one factor per step,

    A(xi) = D_L S_L Phi_L(xi) D_R S_R Phi_R(xi),

where for each stance phase sigma: Phi_sigma is the state-transition matrix of the closed-loop
variational equation dPhi/dt = A_cl(t, xi) Phi along the orbit, S_sigma = I - f^- s_x / (s_x f^-) the
saltation (time-to-impact) projection and D_sigma the Jacobian of the impact map. Because the orbit
does not move with xi (Assumption 4), everything but A_cl is computed once per gait
(:class:`OrbitLinearization`), and

    A_cl(t, xi) = A_f(t) + sum_i B_f,i(t) du_i/dx(t),
    du_i/dx = u_i*'(theta) theta_x - D_i^-1 L_i K_i(t),    D_i = L_i Gamma_i(theta),

with K_i = k0 de_i/dx + k1 d(de_i)/dx the derivative of the PD error terms (e = 0 on O kills every
derivative of D_i^-1). The dependence on the output matrices L_i = [H_i Hhat_i] is explicit, and

    d(du_i/dx)/dL_ab = -D_i^-1 e_a (K_i - Gamma_i D_i^-1 L_i K_i)_b      (rank one),

so the forward sensitivities dPhi/dxi_k = S_k obey dS_k/dt = A_cl S_k + (dA_cl/dxi_k) Phi, integrated
together with Phi by the same fixed-step RK4 scheme on a uniform grid; dA/dxi is therefore the exact
derivative of the computed A (checked against central differences in xi). The orbit quantities
(A_f, B_f, the error Jacobians, Gamma) are smooth in t and are evaluated on a coarser grid and
interpolated with quintic splines to the RK4 grid.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import make_interp_spline

from .controllers import OrbitDecoupling, error_jacobian_q, orbit_decoupling
from .dynamics import stance_acceleration, stance_jacobians
from .gains import N_XI, N_XI_PER_STANCE, LocalGains, xi_from_gains
from .gait import Gait
from .impact import guard_gradient, impact_jacobian
from .kinematics import phase, phase_hessian_term, thigh_angle_jacobian
from .layout import HUMAN, NQ, NX, PROSTHESIS, Stance
from .model import BipedModel

SUBSYSTEMS = (HUMAN, PROSTHESIS)


def _xi_index_map() -> dict:
    """Where each entry of L_i = [H_i Hhat_i] (row-major) sits in xi, per (subsystem, stance)."""
    n1 = HUMAN.nu * HUMAN.nq
    n2 = PROSTHESIS.nu * PROSTHESIS.nq
    out = {}
    for j, stance in enumerate((Stance.RIGHT, Stance.LEFT)):
        base = j * N_XI_PER_STANCE
        out[(HUMAN.name, stance)] = base + np.arange(n1).reshape(3, HUMAN.nq)
        H2 = base + n1 + np.arange(n2).reshape(3, 3)
        Hh = base + n1 + n2 + np.arange(12).reshape(3, 4)
        out[(PROSTHESIS.name, stance)] = np.hstack([H2, Hh])
    return out


XI_INDEX = _xi_index_map()


def split_xi(xi: np.ndarray) -> dict:
    """L_i = [H_i Hhat_i] for both subsystems and stances from xi (78,)."""
    xi = np.asarray(xi, dtype=float)
    return {key: xi[idx] for key, idx in XI_INDEX.items()}


@dataclass
class PhaseLinearization:
    """Orbit data of one stance phase on the RK4 grid (constant in xi).

    Attributes (arrays over the grid of 2N + 1 points, spacing h/2)
    ----------------------------------------------------------------
    t : (G,) array
    A_f : (G, 18, 18), B_f : (G, 18, 6)
        Open-loop linearization at (x*(t), u*(t)).
    utheta : dict of (G, 3, 18)
        u_i*'(theta) theta_x for each subsystem.
    C_e, C_de : dict of (G, n_e, 18)
        d e_i / dx and d(de_i)/dx on the orbit.
    gamma : dict of (G, n_e, 3)
        Gamma_i(theta(t)).
    saltation : (18, 18)
        I - f^- s_x / (s_x f^-).
    reset : (18, 18)
        Jacobian of the impact map at the pre-impact state.
    """

    stance: Stance
    period: float
    n_steps: int
    t: np.ndarray
    A_f: np.ndarray
    B_f: np.ndarray
    utheta: dict
    C_e: dict
    C_de: dict
    gamma: dict
    saltation: np.ndarray
    reset: np.ndarray
    x_minus: np.ndarray
    f_minus: np.ndarray


def _orbit_point_data(model, ws, gait, dec: OrbitDecoupling, stance, x, u):
    """All xi-independent linearization data at one orbit state."""
    pf = gait.phases[stance]
    A_f, B_f = stance_jacobians(model, ws, x, u, stance)
    th, dth, th_q = phase(model, ws, x, stance)
    dth_q = phase_hessian_term(model, ws, x, stance)
    th_x = np.concatenate([th_q, np.zeros(NQ)])
    out = {"A_f": A_f, "B_f": B_f, "utheta": {}, "C_e": {}, "C_de": {}, "gamma": {}}
    dq = x[NQ:]
    psi_q = thigh_angle_jacobian(model, ws, x[:NQ])
    # d(dpsi)/dq at fixed dq: central differences of the analytic Jacobian (error ~1e-12, see phase_hessian_term)
    eps = 1e-7
    dpsi_q = np.zeros((4, NQ))
    for j in range(NQ):
        e = np.zeros(NQ)
        e[j] = eps
        dpsi_q[:, j] = (thigh_angle_jacobian(model, ws, x[:NQ] + e) - thigh_angle_jacobian(model, ws, x[:NQ] - e)) @ dq / (2 * eps)
    for sub in SUBSYSTEMS:
        idx = list(sub.q_idx)
        out["utheta"][sub.name] = np.outer(pf.u_d(th, 1)[list(sub.u_idx)], th_x)
        de_dq = error_jacobian_q(model, ws, gait, sub, stance, x)
        # d(de)/dq: de = [dq_i - q_d'(theta) dtheta ; dpsi - psi_d'(theta) dtheta]
        qd1, qd2 = pf.q_d(th, 1)[idx], pf.q_d(th, 2)[idx]
        rows = [-np.outer(qd2 * dth, th_q) - np.outer(qd1, dth_q)]
        if sub is PROSTHESIS:
            pd1, pd2 = pf.psi_d(th, 1), pf.psi_d(th, 2)
            rows.append(dpsi_q - np.outer(pd2 * dth, th_q) - np.outer(pd1, dth_q))
        dde_dq = np.vstack(rows)
        out["C_e"][sub.name] = np.hstack([de_dq, np.zeros_like(de_dq)])
        out["C_de"][sub.name] = np.hstack([dde_dq, de_dq])
        out["gamma"][sub.name] = dec.gamma(sub, stance, th)
    return out


@dataclass
class OrbitLinearization:
    """Everything about the orbit the Jacobian needs, computed once per gait (xi-independent).

    Build with :func:`linearize_orbit`.
    """

    gait: Gait
    phases: dict
    n_steps: int
    build_s: float
    decoupling: OrbitDecoupling = field(repr=False)


def linearize_orbit(model: BipedModel, gait: Gait, *, n_steps: int = 1000, n_coarse: int = 241) -> OrbitLinearization:
    """Precompute the xi-independent data of :func:`jacobian` along both stance phases.

    Parameters
    ----------
    n_steps : int
        RK4 steps per stance phase (grid spacing T / n_steps). 1000 gives A to ~1e-8 relative
        (checked by halving in the tests).
    n_coarse : int
        Orbit points per phase at which the linearization is computed exactly; quintic splines in t
        carry it to the RK4 grid.
    """
    t0 = time.perf_counter()
    ws = model.create_workspace()
    dec = orbit_decoupling(model, gait)
    phases = {}
    for k, stance in enumerate((Stance.RIGHT, Stance.LEFT)):
        # The left step is the mirror of the right one for a symmetric gait, its own design otherwise.
        t_c, xs, us = gait.step_solution(model, ws, stance, n_coarse)
        T = float(gait.periods[k])
        grid = np.linspace(0.0, T, 2 * n_steps + 1)
        pts = [_orbit_point_data(model, ws, gait, dec, stance, x, u) for x, u in zip(xs, us)]

        def interp(values):
            return make_interp_spline(t_c, np.array(values), k=5)(grid)

        def per_sub(key):
            return {s.name: interp([p[key][s.name] for p in pts]) for s in SUBSYSTEMS}

        x_minus, u_minus = xs[-1], us[-1]
        f_minus = np.concatenate([x_minus[NQ:], stance_acceleration(model, ws, x_minus, u_minus, stance)])
        s_x = guard_gradient(model, ws, x_minus, stance)
        salt = np.eye(NX) - np.outer(f_minus, s_x) / (s_x @ f_minus)
        phases[stance] = PhaseLinearization(
            stance=stance,
            period=T,
            n_steps=n_steps,
            t=grid,
            A_f=interp([p["A_f"] for p in pts]),
            B_f=interp([p["B_f"] for p in pts]),
            utheta=per_sub("utheta"),
            C_e=per_sub("C_e"),
            C_de=per_sub("C_de"),
            gamma=per_sub("gamma"),
            saltation=salt,
            reset=impact_jacobian(model, ws, x_minus, stance),
            x_minus=x_minus,
            f_minus=f_minus,
        )
    return OrbitLinearization(gait, phases, n_steps, time.perf_counter() - t0, dec)


def _closed_loop(ph: PhaseLinearization, L: dict, k0: dict, k1: dict, with_sens: bool):
    """A_cl on the grid, and (optionally) the rank-one factors of dA_cl/dL_ab per subsystem."""
    A = ph.A_f.copy()
    factors = {}
    for sub in SUBSYSTEMS:
        Li = L[sub.name]  # (3, n_e)
        K = k0[sub.name] * ph.C_e[sub.name] + k1[sub.name] * ph.C_de[sub.name]  # (G, n_e, 18)
        G = ph.gamma[sub.name]  # (G, n_e, 3)
        D = np.einsum("an,gnc->gac", Li, G)
        Dinv = np.linalg.inv(D)
        LK = np.einsum("an,gnj->gaj", Li, K)
        W = np.einsum("gab,gbj->gaj", Dinv, LK)  # D^-1 L K (G, 3, 18)
        du_dx = ph.utheta[sub.name] - W
        Bi = ph.B_f[:, :, list(sub.u_idx)]  # (G, 18, 3)
        A += np.einsum("gia,gaj->gij", Bi, du_dx)
        if with_sens:
            BD = np.einsum("gia,gab->gib", Bi, Dinv)  # (G, 18, 3): column a = B_i D^-1 e_a
            R = K - np.einsum("gnc,gcj->gnj", G, W)  # (G, n_e, 18)
            factors[sub.name] = (BD, R)
    return A, factors


def _flow(ph: PhaseLinearization, L, k0, k1, with_sens: bool):
    """RK4 on dPhi/dt = A_cl Phi (and the forward sensitivities) over one stance phase.

    Returns Phi (18, 18) and, with sensitivities, S (n_params_phase, 18, 18) ordered as
    [(HUMAN, a, b) row-major..., (PROSTHESIS, a, b) row-major...].
    """
    A, fac = _closed_loop(ph, L, k0, k1, with_sens)
    n = ph.n_steps
    h = ph.period / n
    Phi = np.eye(NX)
    if not with_sens:
        for j in range(n):
            A0, A1, A2 = A[2 * j], A[2 * j + 1], A[2 * j + 2]
            k1_ = A0 @ Phi
            k2_ = A1 @ (Phi + 0.5 * h * k1_)
            k3_ = A1 @ (Phi + 0.5 * h * k2_)
            k4_ = A2 @ (Phi + h * k3_)
            Phi = Phi + (h / 6.0) * (k1_ + 2 * k2_ + 2 * k3_ + k4_)
        return Phi, None
    n_e = {s.name: fac[s.name][1].shape[1] for s in SUBSYSTEMS}
    n_par = sum(3 * n_e[s.name] for s in SUBSYSTEMS)
    S = np.zeros((n_par, NX, NX))

    def forcing(g, P):
        """(dA_cl/dxi_k) P for every parameter k at grid point g: (n_par, 18, 18)."""
        blocks = []
        for sub in SUBSYSTEMS:
            BD, R = fac[sub.name]
            RP = R[g] @ P  # (n_e, 18)
            blocks.append(-np.einsum("ia,bj->abij", BD[g], RP).reshape(-1, NX, NX))
        return np.concatenate(blocks)

    for j in range(n):
        g0, g1, g2 = 2 * j, 2 * j + 1, 2 * j + 2
        A0, A1, A2 = A[g0], A[g1], A[g2]
        k1p = A0 @ Phi
        k1s = A0 @ S + forcing(g0, Phi)
        P2, S2 = Phi + 0.5 * h * k1p, S + 0.5 * h * k1s
        k2p = A1 @ P2
        k2s = A1 @ S2 + forcing(g1, P2)
        P3, S3 = Phi + 0.5 * h * k2p, S + 0.5 * h * k2s
        k3p = A1 @ P3
        k3s = A1 @ S3 + forcing(g1, P3)
        P4, S4 = Phi + h * k3p, S + h * k3s
        k4p = A2 @ P4
        k4s = A2 @ S4 + forcing(g2, P4)
        Phi = Phi + (h / 6.0) * (k1p + 2 * k2p + 2 * k3p + k4p)
        S = S + (h / 6.0) * (k1s + 2 * k2s + 2 * k3s + k4s)
    return Phi, S


def _gain_dicts(k0, k1):
    k0 = {s.name: float(k0) for s in SUBSYSTEMS} if np.isscalar(k0) else k0
    k1 = {s.name: float(k1) for s in SUBSYSTEMS} if np.isscalar(k1) else k1
    return k0, k1


@dataclass(frozen=True)
class JacobianResult:
    """A(xi) and its parts.

    Attributes
    ----------
    A : (18, 18) array
        Jacobian of the two-step Poincaré map at x*.
    A_section : (17, 17) array
        Its restriction to the Poincaré section (orthonormal basis ``basis`` of the post-impact tangent
        space): the 18x18 map has one structural zero eigenvalue, the other 17 are those of A_section.
    basis : (18, 17) array
    step_maps : dict
        ``{Stance.RIGHT: D_R S_R Phi_R, Stance.LEFT: D_L S_L Phi_L}``: A = step_maps[LEFT] @ step_maps[RIGHT].
    dA : (78, 18, 18) array or None
        dA/dxi_k (with ``sensitivity=True``).
    step_sensitivities : dict or None
        ``{stance: (78, 18, 18)}``: d step_maps[stance] / dxi_k (zero for the other stance's entries).
    wall_s : float
    """

    A: np.ndarray
    A_section: np.ndarray
    basis: np.ndarray
    step_maps: dict
    dA: np.ndarray | None
    wall_s: float
    step_sensitivities: dict | None = None

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of the 17x17 section map, sorted by decreasing modulus."""
        ev = np.linalg.eigvals(self.A_section)
        return ev[np.argsort(-np.abs(ev))]

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))


def section_basis(lin: OrbitLinearization, stance: Stance = Stance.RIGHT) -> np.ndarray:
    """Orthonormal basis (18, 17) of the tangent space of the ``stance`` section (start of that stance
    phase) on the orbit: the range of the impact into it."""
    ph = lin.phases[Stance.LEFT if stance is Stance.RIGHT else Stance.RIGHT]
    M = ph.reset @ ph.saltation
    U, s, _ = np.linalg.svd(M)
    return U[:, :NX - 1]


def jacobian(lin: OrbitLinearization, xi: np.ndarray, *, k0=900.0, k1=60.0, sensitivity: bool = False) -> JacobianResult:
    """A(xi) (and dA/dxi) of the two-step Poincaré map at the invariant fixed point.

    Parameters
    ----------
    lin : OrbitLinearization
    xi : (78,) array
        Output-matrix parameters (:func:`biped_core.gains.xi_from_gains` order).
    k0, k1 : float or dict
        PD gains of the output dynamics (per subsystem name if a dict).
    sensitivity : bool
        Also compute dA/dxi (78, 18, 18).
    """
    t0 = time.perf_counter()
    xi = np.asarray(xi, dtype=float)
    if xi.shape != (N_XI,):
        raise ValueError(f"xi must have shape ({N_XI},), got {xi.shape}")
    k0d, k1d = _gain_dicts(k0, k1)
    Ls = split_xi(xi)
    maps, sens = {}, {}
    for stance in (Stance.RIGHT, Stance.LEFT):
        ph = lin.phases[stance]
        L = {s.name: Ls[(s.name, stance)] for s in SUBSYSTEMS}
        Phi, S = _flow(ph, L, k0d, k1d, sensitivity)
        DS = ph.reset @ ph.saltation
        maps[stance] = DS @ Phi
        if sensitivity:
            sens[stance] = np.einsum("ij,kjl->kil", DS, S)
    A = maps[Stance.LEFT] @ maps[Stance.RIGHT]
    dA = None
    step_sens = None
    if sensitivity:
        dA = np.zeros((N_XI, NX, NX))
        step_sens = {st: np.zeros((N_XI, NX, NX)) for st in (Stance.RIGHT, Stance.LEFT)}
        for stance in (Stance.RIGHT, Stance.LEFT):
            # order of S: human L (3 x n_e1) row-major, then prosthesis L (3 x n_e2) row-major
            idx = np.concatenate([XI_INDEX[(s.name, stance)].ravel() for s in SUBSYSTEMS])
            step_sens[stance][idx] = sens[stance]
            if stance is Stance.RIGHT:
                dA[idx] = np.einsum("ij,kjl->kil", maps[Stance.LEFT], sens[stance])
            else:
                dA[idx] = np.einsum("kij,jl->kil", sens[stance], maps[Stance.RIGHT])
    V = section_basis(lin)
    return JacobianResult(A, V.T @ A @ V, V, maps, dA, time.perf_counter() - t0, step_sens)


def xi_of(human: LocalGains, prosthesis: LocalGains) -> np.ndarray:
    """Convenience: xi (78,) from the two controllers' gains."""
    return xi_from_gains(human, prosthesis)
