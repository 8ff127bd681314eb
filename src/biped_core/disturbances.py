"""Disturbance channels of the stride map: x_{k+1} - x* = A(xi) (x_k - x*) + E(xi) d_k, and dE/dxi.

The two-step Poincaré map of :mod:`biped_core.poincare` is extended by a disturbance vector d (the
stride's "inputs" that the controllers do not see or do not model). The fixed point x* is a fixed point
of the *nominal* map (d = 0) only; E = dP/dd at (x*, d = 0) is the first-order effect of d on the next
section state. Channels (all held constant over the stride unless said otherwise; see :data:`CHANNELS`):

* ``ground_0``, ``ground_1`` (m): height of the landing patch of the stride's first (right-to-left) and
  second (left-to-right) impact relative to the stance foot (``SimOptions.ground_heights``). The guard
  becomes s(x) - h = 0, so the pre-impact state moves by the *guard-offset saltation*
  ``dx^-/dh = f^- / (s_x f^-)`` (s_x f^- < 0: a higher ground ends the step earlier), then passes the
  impact map: column ``D_sigma f^- / (s_x f^-)`` of that step.
* ``prosthesis_mass``, ``human_mass`` (dimensionless): the change of ``BodyParameters.*_mass_scale``
  (mass and inertia of the subsystem's bodies times 1 + d). The plant is linear in the scale:
  ``M = M_rest + s M_sub``, ``h = h_rest + s h_sub``, so, exactly (no finite differences),

      stance:  d a / ds = K(q) (-rnea_sub(q, v, a)),     K = the constrained forward dynamics' tau -> a,
      impact:  d v+ / ds = P(q) M^-1 (-M_sub (v+ - v-)),  P = the impulse projection (J v+ = 0),

  where rnea_sub / M_sub are Pinocchio's RNEA / CRBA of a copy of the model that keeps only that
  subsystem's inertias (gravity included). ``K`` and ``P`` are applied by calling
  ``pin.constraintDynamics`` / ``pin.impulseDynamics`` again (both are affine in tau / v-), so this is
  the exact derivative of the plant; it is checked against central differences of
  ``build_model(BodyParameters(..._mass_scale=1 +- eps))`` in the tests. The controllers keep the
  nominal model (u*, Gamma), which is what a mismatch means.
* ``imu_bias_<angle>`` (rad): a constant bias b on one of the four thigh-IMU angles psi_2 the
  prosthesis controller reads. Its error becomes e_2 + S b (S selects the psi rows), so
  ``du_2/db = -D_2^-1 L_2 k0 S`` on the orbit (e = 0 there, so the derivative of D_2^-1 does not enter);
  forcing ``B_2 du_2/db`` in the variational equation. It depends on xi:
  ``d(B_2 du_2/db)/dL_ab = -B_2 D_2^-1 e_a (k0 S - Gamma D_2^-1 L_2 k0 S)_b`` (rank one, the same form as
  dA_cl/dL of :mod:`biped_core.poincare`).
* ``torque_<joint>`` (N m): a constant torque added to one actuated joint (on top of whatever the local
  controller commands): forcing ``B_f e_j``.

Per stance phase sigma, with Z(t) (18, m) the response of the closed-loop variational equation to the
forcing F(t) (Z' = A_cl Z + F, Z(0) = 0), the step's map is ``dx+ = M_sigma dx0 + N_sigma d`` with
M_sigma = D S Phi (``JacobianResult.step_maps``) and

    N_sigma = D_sigma S_sigma Z_sigma(T) + [guard-offset column] + [impact mass columns],

and for the stride E = M_L N_R + N_L. The sensitivities W_k = dZ/dxi_k obey
W_k' = A_cl W_k + (dA_cl/dxi_k) Z + dF/dxi_k, integrated with Z by the same fixed-step RK4 on the same
grid as Phi (so dE/dxi is the exact derivative of the computed E), and
dE/dxi_k = (dM_L/dxi_k) N_R + M_L dN_R/dxi_k + dN_L/dxi_k.

Section coordinates. A has the one-dimensional kernel f0 = f(x*) (the flow direction at the section:
a shift along the orbit is a change of phase, not a deviation, and the next stride removes it), and its
range is the section's tangent space span(V) (:func:`biped_core.poincare.section_basis`). E d has a
component along f0 (e.g. a higher ground ends the step earlier: a phase shift), so the section model is
the oblique projection onto span(V) along f0: ``a_{k+1} = A_section a_k + E_section d_k`` with
``x - x* = V a + f0 b`` (b is the phase). :func:`stride_disturbances` returns both.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.interpolate import make_interp_spline

from .dynamics import pin_velocity
from .errors import ParameterError
from .gains import DEFAULT_K0, DEFAULT_K1, N_XI
from .gait_design import solve_step
from .impact import guard_gradient
from .layout import ACTUATED_NAMES, IMU_ANGLE_NAMES, NQ, NU, NX, N_PSI, PROSTHESIS, Stance, mirror_u, mirror_x
from .model import BipedModel
from .poincare import SUBSYSTEMS, XI_INDEX, OrbitLinearization, _closed_loop, _gain_dicts, correction_weights, jacobian, section_basis, split_xi

_NB = 3  # pelvis translation coordinates in the Pinocchio vectors


@dataclass(frozen=True)
class Channel:
    """One disturbance channel.

    Attributes
    ----------
    name : str
    unit : str
    level : float
        The size at which it is studied (the robustness issue's levels): the robust objective uses
        d / level, so every channel is "one" at its level.
    doc : str
    """

    name: str
    unit: str
    level: float
    doc: str


#: Torque level of the torque channels, N m (no issue level; about 5 % of the orbit's peak hip torque).
TORQUE_LEVEL = 5.0

CHANNELS: tuple[Channel, ...] = (
    Channel("ground_0", "m", 0.02, "landing-patch height of the first impact of the stride (right stance ends)"),
    Channel("ground_1", "m", 0.02, "landing-patch height of the second impact (left stance ends)"),
    Channel("prosthesis_mass", "1", 0.4, "change of BodyParameters.prosthesis_mass_scale"),
    Channel("human_mass", "1", 0.3, "change of BodyParameters.human_mass_scale"),
    *(Channel(f"imu_bias_{n}", "rad", float(np.radians(2.0)), f"bias of the thigh-IMU angle {n} (prosthesis controller)") for n in IMU_ANGLE_NAMES),
    *(Channel(f"torque_{n}", "N m", TORQUE_LEVEL, f"constant torque added at {n}") for n in ACTUATED_NAMES),
)
CHANNEL_NAMES: tuple[str, ...] = tuple(c.name for c in CHANNELS)
N_CHANNELS = len(CHANNELS)
_I_GROUND = {Stance.RIGHT: 0, Stance.LEFT: 1}
_I_MASS = {"prosthesis": 2, "human": 3}
_I_IMU = np.arange(4, 4 + N_PSI)
_I_TORQUE = np.arange(4 + N_PSI, 4 + N_PSI + NU)
#: Which bodies each mass-scale channel scales (Pinocchio joint names; see biped_core.model.build_model).
MASS_JOINTS = {
    "prosthesis": ("left_hip_pitch", "left_knee"),
    "human": ("torso_pitch", "right_hip_pitch", "right_knee"),
}


def channel_levels() -> np.ndarray:
    """(N_CHANNELS,) the study level of each channel (units of :data:`CHANNELS`)."""
    return np.array([c.level for c in CHANNELS])


def _sub_model(model: BipedModel, which: str) -> pin.Model:
    """A copy of the Pinocchio model with only the inertias of ``which``'s bodies."""
    pm = pin.Model(model.pin_model)
    keep = {pm.getJointId(n) for n in MASS_JOINTS[which]}
    for j in range(pm.njoints):
        if j not in keep:
            pm.inertias[j] = pin.Inertia.Zero()
    return pm


def mass_scale_acceleration(model: BipedModel, ws, x: np.ndarray, u: np.ndarray, stance: Stance, which: str) -> np.ndarray:
    """Exact d ddq / d s (9,) of the stance dynamics for the mass scale s of ``which`` at (x, u).

    See the module docstring: ``K (-rnea_sub(q, v, a))`` with K applied by a second constraint-dynamics
    call.
    """
    pm = model.pin_model
    sub = _sub_model(model, which)
    qp = np.concatenate([np.zeros(_NB), x[:NQ]])
    v = pin_velocity(model, ws, qp, x[NQ:], stance)
    tau = np.zeros(pm.nv)
    tau[_NB + 3:] = u
    cms, cds = ws.contact_models[stance], ws.contact_datas[stance]
    a = np.array(pin.constraintDynamics(pm, ws.data, qp, v, tau, cms, cds, ws.prox))
    extra = np.array(pin.rnea(sub, sub.createData(), qp, v, a))
    a2 = np.array(pin.constraintDynamics(pm, ws.data, qp, v, tau - extra, cms, cds, ws.prox))
    return (a2 - a)[_NB:]


def mass_scale_impact(model: BipedModel, ws, x_minus: np.ndarray, stance: Stance, which: str) -> np.ndarray:
    """Exact d Delta / d s (18,) of the impact map for the mass scale s of ``which`` at ``x_minus``."""
    pm = model.pin_model
    sub = _sub_model(model, which)
    qp = np.concatenate([np.zeros(_NB), x_minus[:NQ]])
    v_minus = pin_velocity(model, ws, qp, x_minus[NQ:], stance)
    new = stance.other
    cms, cds = ws.contact_models[new], ws.contact_datas[new]
    data = pm.createData()
    pin.initConstraintDynamics(pm, data, cms, cds)
    v_plus = np.array(pin.impulseDynamics(pm, data, qp, v_minus, cms, cds, 0.0, ws.prox))
    M = pin.crba(pm, data, qp)
    M = np.triu(M) + np.triu(M, 1).T
    Ms = pin.crba(sub, sub.createData(), qp)
    Ms = np.triu(Ms) + np.triu(Ms, 1).T
    p = -Ms @ (v_plus - v_minus)
    # impulseDynamics projects any pre-impact velocity w onto J v = 0 in the metric M: feeding w = M^-1 p
    # gives the v with M v = p + J^T Lambda, J v = 0 (the response to the generalized impulse p).
    dv = np.array(pin.impulseDynamics(pm, data, qp, np.linalg.solve(M, p), cms, cds, 0.0, ws.prox))
    out = np.zeros(NX)
    out[NQ:] = dv[_NB:]
    return out


@dataclass
class DisturbanceLinearization:
    """The xi-independent part of the disturbance channels (computed once per gait).

    Attributes
    ----------
    lin : OrbitLinearization
    mass_forcing : dict
        ``{stance: (G, 18, 2)}`` d f / d s on the RK4 grid, columns (prosthesis, human).
    ground_column : dict
        ``{stance: (18,)}`` D f^- / (s_x f^-): the post-impact change per metre of landing height.
    mass_impact : dict
        ``{stance: (18, 2)}`` d Delta / d s at x^-.
    f0 : (18,) array
        Closed-loop vector field at x* (start of right stance): the kernel of A.
    basis : (18, 17) array
        Section basis V.
    build_s : float
    """

    lin: OrbitLinearization
    mass_forcing: dict
    ground_column: dict
    mass_impact: dict
    f0: np.ndarray
    basis: np.ndarray
    build_s: float


def linearize_disturbances(model: BipedModel, lin: OrbitLinearization, *, n_coarse: int = 241) -> DisturbanceLinearization:
    """Precompute the xi-independent disturbance data along both stance phases (a few seconds).

    ``model`` must be the nominal model ``lin`` was built from.
    """
    t0 = time.perf_counter()
    ws = model.create_workspace()
    gait = lin.gait
    T = gait.design.period
    st = solve_step(model, ws, gait.design, gait.spec.h_final, n_samples=n_coarse)
    forcing, ground, mimp = {}, {}, {}
    for stance in (Stance.RIGHT, Stance.LEFT):
        ph = lin.phases[stance]
        xs = st.x if stance is Stance.RIGHT else mirror_x(st.x)
        us = st.u if stance is Stance.RIGHT else mirror_u(st.u)
        vals = np.zeros((len(xs), NX, 2))
        for g, (x, u) in enumerate(zip(xs, us)):
            for c, which in enumerate(("prosthesis", "human")):
                vals[g, NQ:, c] = mass_scale_acceleration(model, ws, x, u, stance, which)
        forcing[stance] = make_interp_spline(st.t, vals, k=5)(ph.t)
        s_x = guard_gradient(model, ws, ph.x_minus, stance)
        ground[stance] = ph.reset @ (ph.f_minus / (s_x @ ph.f_minus))
        mimp[stance] = np.column_stack([mass_scale_impact(model, ws, ph.x_minus, stance, w) for w in ("prosthesis", "human")])
        if T != ph.period:  # pragma: no cover - a construction bug
            raise RuntimeError("internal error: the orbit linearization has another period than the gait")
    from .closed_loop import decentralized_controller
    from .dynamics import stance_rhs

    ctrl = decentralized_controller(model, gait)  # on the orbit the feedback vanishes: u = u*(theta)
    f0 = stance_rhs(model, ws, gait.x_star, ctrl(0.0, gait.x_star, Stance.RIGHT), Stance.RIGHT)
    return DisturbanceLinearization(lin, forcing, ground, mimp, f0, section_basis(lin), time.perf_counter() - t0)


def _phase_response(dlin: DisturbanceLinearization, stance: Stance, L: dict, k0: dict, k1: dict, with_sens: bool,
                    impact_correction: float = 0.0):
    """RK4 of Z' = A_cl Z + F(t) (Z(0) = 0) and its xi-sensitivities over one stance phase.

    Returns Z(T) (18, N_CHANNELS) and W (n_par_phase, 18, N_CHANNELS) (None without sensitivities), in
    the parameter order of :func:`biped_core.poincare._flow`.

    With the impact correction (beta > 0) the channels that start at zero state are unchanged except
    the IMU bias: the prosthesis records its error at the start of the step bias included, so the
    correction h carries b with weight b_0(s) and the bias's forcing becomes
    -B D^-1 L (k0 - c_0(t)) S b, c_0 = k0 b_0 + k1 dtheta b_0' / d + dtheta^2 b_0'' / d^2 (the e_0
    coefficient of :func:`biped_core.poincare._impact_drive`). The state-dependent part of the
    correction enters through the step maps (:func:`biped_core.poincare.jacobian`).
    """
    ph = dlin.lin.phases[stance]
    A, fac = _closed_loop(ph, L, k0, k1, True)
    G = ph.t.size
    pro = PROSTHESIS.name
    BD_p = fac[pro][0]  # (G, 18, 3): B_2 D_2^-1
    L_p = L[pro]  # (3, 7)
    n_e = ph.gamma[pro].shape[1]
    S_psi = np.zeros((n_e, N_PSI))
    S_psi[n_e - N_PSI:] = np.eye(N_PSI)
    k0p = k0[pro]
    # the bias's weight in the fed-back error: k0 without the correction, k0 - c_0(t) with it
    w_bias = np.full(G, k0p)
    if impact_correction > 0:
        w_bias = w_bias - correction_weights(ph, k0p, k1[pro], impact_correction)[0]
    F = np.zeros((G, NX, N_CHANNELS))
    F[:, :, _I_TORQUE] = ph.B_f
    F[:, :, _I_IMU] = -w_bias[:, None, None] * np.einsum("gia,ab->gib", BD_p, L_p @ S_psi)
    F[:, :, _I_MASS["prosthesis"]] = dlin.mass_forcing[stance][:, :, 0]
    F[:, :, _I_MASS["human"]] = dlin.mass_forcing[stance][:, :, 1]
    # dF/dL_ab of the IMU columns: -BD[:, a] (k0 S - Gamma D^-1 L k0 S)[b, :] -- R_psi below.
    Dinv_p = np.linalg.inv(np.einsum("an,gnc->gac", L_p, ph.gamma[pro]))
    R_psi = np.zeros((G, n_e, N_CHANNELS))
    R_psi[:, :, _I_IMU] = w_bias[:, None, None] * (S_psi[None] - np.einsum("gnc,gcb->gnb", ph.gamma[pro], Dinv_p @ (L_p @ S_psi)))
    n, h = ph.n_steps, ph.period / ph.n_steps
    Z = np.zeros((NX, N_CHANNELS))
    n_par = sum(3 * fac[s.name][1].shape[1] for s in SUBSYSTEMS)
    Wk = np.zeros((n_par, NX, N_CHANNELS)) if with_sens else None

    def forcing(g, Zs):
        """(dA_cl/dxi_k) Z + dF/dxi_k at grid point g for every parameter k: (n_par, 18, m)."""
        blocks = []
        for sub in SUBSYSTEMS:
            BD, R = fac[sub.name]
            RZ = R[g] @ Zs
            if sub is PROSTHESIS:
                RZ = RZ + R_psi[g]
            blocks.append(-np.einsum("ia,bj->abij", BD[g], RZ).reshape(-1, NX, N_CHANNELS))
        return np.concatenate(blocks)

    for j in range(n):
        g0, g1, g2 = 2 * j, 2 * j + 1, 2 * j + 2
        A0, A1, A2 = A[g0], A[g1], A[g2]
        k1z = A0 @ Z + F[g0]
        Z2 = Z + 0.5 * h * k1z
        k2z = A1 @ Z2 + F[g1]
        Z3 = Z + 0.5 * h * k2z
        k3z = A1 @ Z3 + F[g1]
        Z4 = Z + h * k3z
        k4z = A2 @ Z4 + F[g2]
        if with_sens:
            k1w = A0 @ Wk + forcing(g0, Z)
            k2w = A1 @ (Wk + 0.5 * h * k1w) + forcing(g1, Z2)
            k3w = A1 @ (Wk + 0.5 * h * k2w) + forcing(g1, Z3)
            k4w = A2 @ (Wk + h * k3w) + forcing(g2, Z4)
            Wk = Wk + (h / 6.0) * (k1w + 2 * k2w + 2 * k3w + k4w)
        Z = Z + (h / 6.0) * (k1z + 2 * k2z + 2 * k3z + k4z)
    return Z, Wk


@dataclass(frozen=True)
class StrideDisturbances:
    """A(xi), E(xi) and their sensitivities; full (18-state) and section (17-state) forms.

    Attributes
    ----------
    A : (18, 18) array
    E : (18, N_CHANNELS) array
        dP/dd at (x*, 0), in the units of :data:`CHANNELS` (columns ordered as :data:`CHANNEL_NAMES`).
    dA : (78, 18, 18) array or None
    dE : (78, 18, N_CHANNELS) array or None
    A_section : (17, 17) array
    E_section : (17, N_CHANNELS) array
        Oblique projection of E onto the section along f0 (module docstring).
    dA_section, dE_section : arrays or None
    step_maps, step_inputs : dict
        ``{stance: M_sigma}`` and ``{stance: N_sigma}`` (18, 18) / (18, N_CHANNELS).
    spectral_radius : float
    wall_s : float
    """

    A: np.ndarray
    E: np.ndarray
    dA: np.ndarray | None
    dE: np.ndarray | None
    A_section: np.ndarray
    E_section: np.ndarray
    dA_section: np.ndarray | None
    dE_section: np.ndarray | None
    step_maps: dict
    step_inputs: dict
    spectral_radius: float
    wall_s: float


def stride_disturbances(dlin: DisturbanceLinearization, xi: np.ndarray, *, k0=DEFAULT_K0, k1=DEFAULT_K1, sensitivity: bool = False,
                        impact_correction: float = 0.0) -> StrideDisturbances:
    """A(xi) and E(xi) (and dA/dxi, dE/dxi) of the stride map at the nominal fixed point.

    Parameters
    ----------
    dlin : DisturbanceLinearization
        From :func:`linearize_disturbances`.
    xi : (78,) array
    k0, k1 : float or dict
        PD gains of the output dynamics (as :func:`biped_core.poincare.jacobian`).
    sensitivity : bool
        Also compute dA/dxi and dE/dxi.
    impact_correction : float
        ``LocalGains.impact_correction`` of both controllers (0: the paper's law).
    """
    t0 = time.perf_counter()
    xi = np.asarray(xi, dtype=float)
    if xi.shape != (N_XI,) or not np.all(np.isfinite(xi)):
        raise ParameterError(f"xi must be a finite array of shape ({N_XI},), got shape {xi.shape}")
    lin = dlin.lin
    J = jacobian(lin, xi, k0=k0, k1=k1, sensitivity=sensitivity, impact_correction=impact_correction)
    k0d, k1d = _gain_dicts(k0, k1)
    Ls = split_xi(xi)
    N, dN = {}, {}
    for stance in (Stance.RIGHT, Stance.LEFT):
        ph = lin.phases[stance]
        L = {s.name: Ls[(s.name, stance)] for s in SUBSYSTEMS}
        Z, Wk = _phase_response(dlin, stance, L, k0d, k1d, sensitivity, impact_correction)
        DS = ph.reset @ ph.saltation
        Nst = DS @ Z
        Nst[:, _I_GROUND[stance]] += dlin.ground_column[stance]
        Nst[:, [_I_MASS["prosthesis"], _I_MASS["human"]]] += dlin.mass_impact[stance]
        N[stance] = Nst
        if sensitivity:
            full = np.zeros((N_XI, NX, N_CHANNELS))
            idx = np.concatenate([XI_INDEX[(s.name, stance)].ravel() for s in SUBSYSTEMS])
            full[idx] = np.einsum("ij,kjl->kil", DS, Wk)
            dN[stance] = full
    ML = J.step_maps[Stance.LEFT]
    E = ML @ N[Stance.RIGHT] + N[Stance.LEFT]
    dE = None
    if sensitivity:
        dML = J.step_sensitivities[Stance.LEFT]
        dE = np.einsum("kij,jl->kil", dML, N[Stance.RIGHT]) + np.einsum("ij,kjl->kil", ML, dN[Stance.RIGHT]) + dN[Stance.LEFT]
    V = dlin.basis
    P = np.column_stack([V, dlin.f0])  # x = V a + f0 b
    Pinv = np.linalg.inv(P)[: NX - 1]  # a = rows 0..16 of P^-1 x
    A_sec = V.T @ J.A @ V
    E_sec = Pinv @ E
    dA_sec = None if not sensitivity else np.einsum("ia,kij,jb->kab", V, J.dA, V)
    dE_sec = None if not sensitivity else np.einsum("ai,kij->kaj", Pinv, dE)
    return StrideDisturbances(J.A, E, J.dA, dE, A_sec, E_sec, dA_sec, dE_sec, dict(J.step_maps), N,
                              J.spectral_radius, time.perf_counter() - t0)


# --- the full nonlinear disturbed map (reference for the finite-difference checks) ----------------------


class DisturbedController:
    """``u = f(t, x, stance)`` of a decentralized controller with a constant thigh-IMU bias on the
    prosthesis's psi measurement and constant torques added to the commands.

    Parameters
    ----------
    controller : DecentralizedController
    imu_bias : (4,) array
        rad, added to psi (order :data:`biped_core.layout.IMU_ANGLE_NAMES`).
    torque : (6,) array
        N m, added to u (order :data:`biped_core.layout.ACTUATED_NAMES`).
    """

    def __init__(self, controller, imu_bias, torque):
        from .measurements import ProsthesisMeasurement

        self._PM = ProsthesisMeasurement
        self.controller = controller
        self.imu_bias = np.asarray(imu_bias, dtype=float).reshape(N_PSI)
        self.torque = np.asarray(torque, dtype=float).reshape(NU)
        self._ws = controller.model.create_workspace()

    def reset(self) -> None:
        """Reset the wrapped controllers' memory (the simulator calls it at its start)."""
        self.controller.reset()

    def __call__(self, t, x, stance):
        from .measurements import measure_human, measure_prosthesis

        c, ws = self.controller, self._ws
        u = np.empty(NU)
        u[:3] = c.human.command(measure_human(c.model, ws, x, stance))
        m = measure_prosthesis(c.model, ws, x, stance)
        u[3:] = c.prosthesis.command(self._PM(m.q, m.dq, m.psi + self.imu_bias, m.dpsi, m.phase))
        return u + self.torque


def disturbed_map(model: BipedModel, gait, xi: np.ndarray, d: np.ndarray, *, k0=DEFAULT_K0, k1=DEFAULT_K1, rtol: float = 1e-13,
                  x0: np.ndarray | None = None, impact_correction: float = 0.0) -> np.ndarray:
    """P(x0, d): two steps of the full nonlinear hybrid model from the section under disturbance d.

    The plant is ``build_model`` with the mass scales 1 + d[mass]; the controllers are built on the
    nominal ``model`` (nominal gait, nominal decoupling); the ground heights are d[ground_0/1].
    """
    from .closed_loop import decentralized_controller
    from .model import BodyParameters, build_model
    from .simulate import SimOptions, simulate

    d = np.asarray(d, dtype=float).reshape(N_CHANNELS)
    p = model.params
    plant = build_model(BodyParameters(
        **{**p.__dict__, "prosthesis_mass_scale": p.prosthesis_mass_scale + d[_I_MASS["prosthesis"]],
           "human_mass_scale": p.human_mass_scale + d[_I_MASS["human"]]}))
    ctrl = DisturbedController(decentralized_controller(model, gait, xi=xi, k0=k0, k1=k1, impact_correction=impact_correction),
                               d[_I_IMU], d[_I_TORQUE])
    opts = SimOptions(rtol=rtol, atol=rtol, ground_heights=(float(d[0]), float(d[1])))
    res = simulate(plant, gait.x_star if x0 is None else x0, ctrl, 2, options=opts)
    return res.steps[-1].x_plus


#: Central-difference steps per channel (units of CHANNELS): the integration error ~1e-13 divided by
#: 2 step leaves < 1e-7 noise; third-derivative truncation ~ step^2 stays below that.
FD_STEPS = np.array([1e-6, 1e-6, 1e-5, 1e-5] + [1e-6] * N_PSI + [1e-4] * NU)


def fd_disturbance_columns(model: BipedModel, gait, xi: np.ndarray, channels=None, *, k0=DEFAULT_K0, k1=DEFAULT_K1,
                           impact_correction: float = 0.0, rtol: float = 1e-13) -> np.ndarray:
    """Central differences (18, len(channels)) of the nonlinear map in d at (x*, 0) (2 runs per channel)."""
    channels = range(N_CHANNELS) if channels is None else channels
    kw = {"k0": k0, "k1": k1, "impact_correction": impact_correction, "rtol": rtol}
    cols = []
    for c in channels:
        e = np.zeros(N_CHANNELS)
        e[c] = FD_STEPS[c]
        cols.append((disturbed_map(model, gait, xi, e, **kw) - disturbed_map(model, gait, xi, -e, **kw)) / (2 * FD_STEPS[c]))
    return np.column_stack(cols)
