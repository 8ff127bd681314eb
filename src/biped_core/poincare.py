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

Phase-scheduled outputs (output degree D > 0, :mod:`biped_core.gains`): L_i(s) = sum_j B_j(s) L_i^(j)
with s = (theta - theta_0) / Delta the normalized phase. On O, e_i = de_i = 0 kills every derivative
of L_i(theta(x)), and the product-rule term of dy_i = L_i de_i + L_i' theta_dot e_i contributes
k1 L_i'(theta) theta_dot C_e, so with M_i = L_i K_i + c L_s,i C_e (c = k1 theta_dot / Delta, L_s = dL/ds)

    du_i/dx = u_i*'(theta) theta_x - D_i^-1 M_i,   D_i = L_i(theta) Gamma_i,
    d(du_i/dx)/dL^(j)_ab = -D_i^-1 e_a (B_j (K_i - Gamma_i D_i^-1 M_i) + c B_j' C_e)_b,

again rank one; D = 0 (B_0 = 1, B_0' = 0) is the formula above, and is computed by the same code as
before the extension (bit for bit).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import make_interp_spline

from .controllers import OrbitDecoupling, error_jacobian_q, orbit_decoupling
from .dynamics import stance_acceleration, stance_jacobians
from .gains import DEFAULT_K0, DEFAULT_K1, N_XI, N_XI_PER_STANCE, LocalGains, bernstein, degree_of_xi, xi_from_gains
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
    """L_i = [H_i Hhat_i] for both subsystems and stances from xi (78,): ``{(name, stance): (3, n_e)}``.

    For xi of output degree D > 0 ((D + 1) * 78,), the Bezier coefficients ``(D + 1, 3, n_e)``.
    """
    xi = np.asarray(xi, dtype=float)
    degree = degree_of_xi(xi)
    if degree == 0:
        return {key: xi[idx] for key, idx in XI_INDEX.items()}
    coeff = xi.reshape(degree + 1, N_XI)
    return {key: coeff[:, idx] for key, idx in XI_INDEX.items()}


def xi_index(degree: int, subsystem_name: str, stance) -> np.ndarray:
    """Positions in xi of degree D of the (D + 1, 3, n_e) coefficients of L_i for one stance."""
    base = XI_INDEX[(subsystem_name, Stance(stance))]
    return np.arange(degree + 1)[:, None, None] * N_XI + base[None]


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
    theta, dtheta : (G,) arrays
        Phase variable (rad) and its rate (rad/s) along the orbit (for phase-scheduled outputs).
    theta_range : (float, float)
        (theta_start, theta_end) of the stance phase, rad: the normalization s = (theta - theta_start) /
        (theta_end - theta_start) of the Bezier output matrices.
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
    theta: np.ndarray | None = None
    dtheta: np.ndarray | None = None
    theta_range: tuple = (0.0, 1.0)


def _orbit_point_data(model, ws, gait, dec: OrbitDecoupling, stance, x, u):
    """All xi-independent linearization data at one orbit state."""
    pf = gait.phases[stance]
    A_f, B_f = stance_jacobians(model, ws, x, u, stance)
    th, dth, th_q = phase(model, ws, x, stance)
    dth_q = phase_hessian_term(model, ws, x, stance)
    th_x = np.concatenate([th_q, np.zeros(NQ)])
    out = {"A_f": A_f, "B_f": B_f, "utheta": {}, "C_e": {}, "C_de": {}, "gamma": {}, "theta": th, "dtheta": dth}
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
            theta=interp([p["theta"] for p in pts]),
            dtheta=interp([p["dtheta"] for p in pts]),
            theta_range=(gait.phases[stance].theta_start, gait.phases[stance].theta_end),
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


def _integrate(ph: PhaseLinearization, A: np.ndarray, n_par: int, forcing, drive=None, drive_sens=None):
    """RK4 on dPhi/dt = A_cl Phi (+ F) and, if ``forcing`` is given, dS_k/dt = A_cl S_k + (dA_cl/dxi_k) Phi
    (+ dF/dxi_k) over one stance phase; ``forcing(g, P) -> (n_par, 18, 18)`` is (dA_cl/dxi_k) P at grid
    point g. ``drive`` (G, 18, 18): the term F(t) delta x_0 of a law that depends on the state at the start
    of the phase (the impact correction, :func:`_impact_drive`); ``drive_sens(g) -> (n_par, 18, 18)``: its
    xi-derivatives."""
    n = ph.n_steps
    h = ph.period / n
    Phi = np.eye(NX)
    if drive is None:
        def F(g):
            return 0.0
    else:
        def F(g):
            return drive[g]
    if forcing is None:
        for j in range(n):
            g0, g1, g2 = 2 * j, 2 * j + 1, 2 * j + 2
            A0, A1, A2 = A[g0], A[g1], A[g2]
            k1_ = A0 @ Phi + F(g0)
            k2_ = A1 @ (Phi + 0.5 * h * k1_) + F(g1)
            k3_ = A1 @ (Phi + 0.5 * h * k2_) + F(g1)
            k4_ = A2 @ (Phi + h * k3_) + F(g2)
            Phi = Phi + (h / 6.0) * (k1_ + 2 * k2_ + 2 * k3_ + k4_)
        return Phi, None
    if drive_sens is None:
        def dF(g):
            return 0.0
    else:
        dF = drive_sens
    S = np.zeros((n_par, NX, NX))
    for j in range(n):
        g0, g1, g2 = 2 * j, 2 * j + 1, 2 * j + 2
        A0, A1, A2 = A[g0], A[g1], A[g2]
        dF0, dF1, dF2 = dF(g0), dF(g1), dF(g2)
        k1p = A0 @ Phi + F(g0)
        k1s = A0 @ S + forcing(g0, Phi) + dF0
        P2, S2 = Phi + 0.5 * h * k1p, S + 0.5 * h * k1s
        k2p = A1 @ P2 + F(g1)
        k2s = A1 @ S2 + forcing(g1, P2) + dF1
        P3, S3 = Phi + 0.5 * h * k2p, S + 0.5 * h * k2s
        k3p = A1 @ P3 + F(g1)
        k3s = A1 @ S3 + forcing(g1, P3) + dF1
        P4, S4 = Phi + h * k3p, S + h * k3s
        k4p = A2 @ P4 + F(g2)
        k4s = A2 @ S4 + forcing(g2, P4) + dF2
        Phi = Phi + (h / 6.0) * (k1p + 2 * k2p + 2 * k3p + k4p)
        S = S + (h / 6.0) * (k1s + 2 * k2s + 2 * k3s + k4s)
    return Phi, S


def correction_weights(ph: PhaseLinearization, k0: float, k1: float, beta: float):
    """(c_0, c_1), (G,) each: the weights of e_0 and v_0 in k0 h + k1 h' dtheta + h'' dtheta^2 along the
    orbit of one phase (the impact correction's feedback term, :func:`_impact_drive`):

        c_0 = k0 b_0 + k1 dtheta b_0' / d + dtheta^2 b_0'' / d^2,   c_1 = k0 d b_1 + k1 dtheta b_1' + dtheta^2 b_1'' / d

    with b at s = (theta(t) - theta(0)) / d, d = beta (theta_end - theta_start).
    """
    from .controllers import correction_basis

    th0, th1 = ph.theta_range
    d = beta * (th1 - th0)
    b = np.array([correction_basis(v) for v in (ph.theta - ph.theta[0]) / d])  # (G, 6)
    dth = ph.dtheta
    c0 = k0 * b[:, 0] + k1 * dth * b[:, 2] / d + dth**2 * b[:, 4] / d**2
    c1 = k0 * d * b[:, 1] + k1 * dth * b[:, 3] + dth**2 * b[:, 5] / d
    return c0, c1


def _impact_drive(ph: PhaseLinearization, L: dict, k0: dict, k1: dict, beta: float, with_sens: bool):
    """The impact correction's term of the variational equation (degree-0 outputs).

    Linearized on the orbit (where e_0 = v_0 = 0, so the correction and every derivative through
    theta^+, d or s vanish), the law of :class:`~biped_core.controllers.OutputZeroingController` adds

        delta u_i(t) = D_i^-1 L_i N_i(t) delta x_0,
        N_i(t) = (k0 b_0 + k1 dtheta b_0' / d + dtheta^2 b_0'' / d^2) C_e(0)
                 + (k0 d b_1 + k1 dtheta b_1' + dtheta^2 b_1'' / d) C_de(0) / dtheta(0),

    (b at s = (theta(t) - theta(0)) / d, d = beta (theta_end - theta_start)), so dPhi/dt = A_cl Phi + F
    with F = sum_i B_i D_i^-1 L_i N_i. Returns F (G, 18, 18) and, with sensitivities, per subsystem
    (BD, R_N) with dF/dL_ab = BD[:, :, a] R_N[:, b, :] (the derivative of D^-1 L with D = L Gamma:
    D^-1 E_ab (N - Gamma D^-1 L N)).
    """
    dth = ph.dtheta
    F = np.zeros((ph.t.size, NX, NX))
    factors = {}
    for sub in SUBSYSTEMS:
        name = sub.name
        c0, c1 = correction_weights(ph, k0[name], k1[name], beta)
        N = c0[:, None, None] * ph.C_e[name][0][None] + c1[:, None, None] * (ph.C_de[name][0] / dth[0])[None]
        Li, G = L[name], ph.gamma[name]
        Dinv = np.linalg.inv(np.einsum("an,gnc->gac", Li, G))
        W = np.einsum("gab,bn,gnj->gaj", Dinv, Li, N)
        Bi = ph.B_f[:, :, list(sub.u_idx)]
        F += np.einsum("gia,gaj->gij", Bi, W)
        if with_sens:
            factors[name] = (np.einsum("gia,gab->gib", Bi, Dinv), N - np.einsum("gnc,gcj->gnj", G, W))
    return F, factors


def _flow(ph: PhaseLinearization, L, k0, k1, with_sens: bool, impact_correction: float = 0.0):
    """RK4 on dPhi/dt = A_cl Phi (+ the impact correction's drive) and the forward sensitivities over
    one stance phase.

    Returns Phi (18, 18) and, with sensitivities, S (n_params_phase, 18, 18) ordered as
    [(HUMAN, a, b) row-major..., (PROSTHESIS, a, b) row-major...].
    """
    A, fac = _closed_loop(ph, L, k0, k1, with_sens)
    drive, dfac = (None, None) if impact_correction <= 0 else _impact_drive(ph, L, k0, k1, impact_correction, with_sens)
    if not with_sens:
        return _integrate(ph, A, 0, None, drive)
    n_par = sum(3 * fac[s.name][1].shape[1] for s in SUBSYSTEMS)

    def drive_sens(g):
        """dF/dxi_k at grid point g for every parameter k: (n_par, 18, 18)."""
        return np.concatenate([np.einsum("ia,bj->abij", dfac[sub.name][0][g], dfac[sub.name][1][g]).reshape(-1, NX, NX)
                               for sub in SUBSYSTEMS])

    def forcing(g, P):
        """(dA_cl/dxi_k) P for every parameter k at grid point g: (n_par, 18, 18)."""
        blocks = []
        for sub in SUBSYSTEMS:
            BD, R = fac[sub.name]
            RP = R[g] @ P  # (n_e, 18)
            blocks.append(-np.einsum("ia,bj->abij", BD[g], RP).reshape(-1, NX, NX))
        return np.concatenate(blocks)

    return _integrate(ph, A, n_par, forcing, drive, None if drive is None else drive_sens)


def _closed_loop_scheduled(ph: PhaseLinearization, C: dict, k0: dict, k1: dict, with_sens: bool):
    """:func:`_closed_loop` for Bezier output matrices, coefficients ``C[name]`` (D + 1, 3, n_e).

    Returns A_cl (G, 18, 18) and per subsystem (BD, R0, R1, w, dw): the factor of parameter (j, a, b) is
    -BD[:, :, a] (w_j R0 + dw_j R1)[:, b, :] (see the module docstring).
    """
    A = ph.A_f.copy()
    th0, th1 = ph.theta_range
    span = th1 - th0
    factors = {}
    for sub in SUBSYSTEMS:
        Ci = C[sub.name]
        degree = Ci.shape[0] - 1
        w, dw = bernstein(degree, (ph.theta - th0) / span)  # (G, D + 1)
        Lg = np.einsum("gj,jan->gan", w, Ci)
        Ls = np.einsum("gj,jan->gan", dw, Ci)
        c = k1[sub.name] * ph.dtheta / span  # (G,): k1 theta_dot ds/dtheta
        Ce = ph.C_e[sub.name]
        K = k0[sub.name] * Ce + k1[sub.name] * ph.C_de[sub.name]
        G = ph.gamma[sub.name]
        Dinv = np.linalg.inv(np.einsum("gan,gnc->gac", Lg, G))
        M = np.einsum("gan,gnj->gaj", Lg, K) + c[:, None, None] * np.einsum("gan,gnj->gaj", Ls, Ce)
        W = np.einsum("gab,gbj->gaj", Dinv, M)
        Bi = ph.B_f[:, :, list(sub.u_idx)]
        A += np.einsum("gia,gaj->gij", Bi, ph.utheta[sub.name] - W)
        if with_sens:
            BD = np.einsum("gia,gab->gib", Bi, Dinv)
            R0 = K - np.einsum("gnc,gcj->gnj", G, W)
            R1 = c[:, None, None] * Ce
            factors[sub.name] = (BD, R0, R1, w, dw)
    return A, factors


def _flow_scheduled(ph: PhaseLinearization, C: dict, k0, k1, with_sens: bool):
    """:func:`_flow` for Bezier output matrices; S is ordered per subsystem (HUMAN, PROSTHESIS) as
    (j, a, b) row-major: coefficient j, entry (a, b) of L^(j)."""
    A, fac = _closed_loop_scheduled(ph, C, k0, k1, with_sens)
    if not with_sens:
        return _integrate(ph, A, 0, None)
    n_par = sum(C[s.name].size for s in SUBSYSTEMS)

    def forcing(g, P):
        """(dA_cl/dxi_k) P for every parameter k at grid point g: (n_par, 18, 18)."""
        blocks = []
        for sub in SUBSYSTEMS:
            BD, R0, R1, w, dw = fac[sub.name]
            RP = w[g][:, None, None] * (R0[g] @ P)[None] + dw[g][:, None, None] * (R1[g] @ P)[None]  # (D+1, n_e, 18)
            # [j, a, b, i, k] = -BD[i, a] RP[j, b, k] (an outer product, by broadcasting)
            blocks.append(-(BD[g].T[None, :, None, :, None] * RP[:, None, :, None, :]).reshape(-1, NX, NX))
        return np.concatenate(blocks)

    return _integrate(ph, A, n_par, forcing)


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
    dA : (p, 18, 18) array or None
        dA/dxi_k (with ``sensitivity=True``); p = len(xi) = (D + 1) * 78.
    step_sensitivities : dict or None
        ``{stance: (p, 18, 18)}``: d step_maps[stance] / dxi_k (zero for the other stance's entries).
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


def jacobian(lin: OrbitLinearization, xi: np.ndarray, *, k0=DEFAULT_K0, k1=DEFAULT_K1, sensitivity: bool = False,
             impact_correction: float = 0.0) -> JacobianResult:
    """A(xi) (and dA/dxi) of the two-step Poincaré map at the invariant fixed point.

    Parameters
    ----------
    lin : OrbitLinearization
    xi : (78,) or ((D + 1) * 78,) array
        Output-matrix parameters (:func:`biped_core.gains.xi_from_gains` order); the length gives the
        output degree D (Bezier output matrices in the phase for D > 0).
    k0, k1 : float or dict
        PD gains of the output dynamics (per subsystem name if a dict).
    sensitivity : bool
        Also compute dA/dxi (len(xi), 18, 18).
    impact_correction : float
        ``LocalGains.impact_correction`` beta in [0, 1] of both controllers (0: the paper's law); the
        correction's term enters each phase's variational equation (:func:`_impact_drive`). Constant
        output matrices (D = 0) only.
    """
    t0 = time.perf_counter()
    xi = np.asarray(xi, dtype=float)
    if xi.ndim != 1 or xi.size == 0 or xi.size % N_XI:
        raise ValueError(f"xi must have shape ((D + 1) * {N_XI},) for an output degree D >= 0, got {xi.shape}")
    degree = degree_of_xi(xi)
    beta = float(impact_correction)
    if not (np.isfinite(beta) and 0.0 <= beta <= 1.0):
        raise ValueError(f"impact_correction must be in [0, 1], got {impact_correction!r}")
    if beta > 0 and degree > 0:
        raise NotImplementedError("the impact correction's linearization is for constant output matrices (D = 0) only; "
                                  "tune phase-scheduled outputs with impact_correction = 0")
    if degree > 0 and lin.phases[Stance.RIGHT].theta is None:
        raise ValueError("this OrbitLinearization has no theta(t) along the orbit; rebuild it with linearize_orbit")
    k0d, k1d = _gain_dicts(k0, k1)
    Ls = split_xi(xi)
    flow = _flow if degree == 0 else _flow_scheduled
    maps, sens = {}, {}
    for stance in (Stance.RIGHT, Stance.LEFT):
        ph = lin.phases[stance]
        L = {s.name: Ls[(s.name, stance)] for s in SUBSYSTEMS}
        Phi, S = flow(ph, L, k0d, k1d, sensitivity) if beta == 0 else _flow(ph, L, k0d, k1d, sensitivity, beta)
        DS = ph.reset @ ph.saltation
        maps[stance] = DS @ Phi
        if sensitivity:
            sens[stance] = np.einsum("ij,kjl->kil", DS, S)
    A = maps[Stance.LEFT] @ maps[Stance.RIGHT]
    dA = None
    step_sens = None
    if sensitivity:
        dA = np.zeros((xi.size, NX, NX))
        step_sens = {st: np.zeros((xi.size, NX, NX)) for st in (Stance.RIGHT, Stance.LEFT)}
        for stance in (Stance.RIGHT, Stance.LEFT):
            # order of S: human L ((D + 1) x 3 x n_e1) row-major, then prosthesis L ((D + 1) x 3 x n_e2)
            idx = np.concatenate([xi_index(degree, s.name, stance).ravel() for s in SUBSYSTEMS])
            step_sens[stance][idx] = sens[stance]
            if stance is Stance.RIGHT:
                dA[idx] = np.einsum("ij,kjl->kil", maps[Stance.LEFT], sens[stance])
            else:
                dA[idx] = np.einsum("kij,jl->kil", sens[stance], maps[Stance.RIGHT])
    V = section_basis(lin)
    return JacobianResult(A, V.T @ A @ V, V, maps, dA, time.perf_counter() - t0, step_sens)


def xi_of(human: LocalGains, prosthesis: LocalGains) -> np.ndarray:
    """Convenience: xi ((D + 1) * 78,) from the two controllers' gains."""
    return xi_from_gains(human, prosthesis)
