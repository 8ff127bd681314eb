"""Stance-phase dynamics, contact forces and their derivatives (Pinocchio).

During a stance phase the stance foot is pinned (point contact, no slip). Pinocchio's floating
pelvis translation is eliminated by that constraint: given the 9 coordinates q and rates dq, the pelvis
velocity follows from ``J_foot v = 0``, and the pelvis position does not enter the dynamics at all
(uniform gravity and an anchored contact are translation invariant, and the Baumgarte gains are zero).
So the stance dynamics is an ODE on x = (q, dq) in R^18:

    M(q) ddq + h(q, dq) = B u        (reduced Lagrangian form, :func:`reduced_dynamics`)

evaluated fast through ``pinocchio.constraintDynamics`` (:func:`stance_acceleration`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .errors import check_vector
from .layout import NQ, NU, NX, Stance
from .model import BipedModel, Workspace

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_NB = 3  # pelvis translation coordinates in the Pinocchio vectors


def pin_q(q: np.ndarray) -> np.ndarray:
    """Pinocchio configuration for coordinates q, with the pelvis at the origin.

    The pelvis position is irrelevant to the dynamics (see module docstring); kinematic quantities
    that need it are always differences of frame positions.
    """
    return np.concatenate([np.zeros(_NB), q])


def foot_jacobian(model: BipedModel, ws: Workspace, q_pin: np.ndarray, leg: Stance) -> np.ndarray:
    """(3, 12) translational Jacobian of a point foot, world-aligned axes (first 3 columns = I)."""
    return pin.computeFrameJacobian(model.pin_model, ws.data, q_pin, model.foot_frame[leg], _LWA)[:3]


def pin_velocity(model: BipedModel, ws: Workspace, q_pin: np.ndarray, dq: np.ndarray, stance: Stance) -> np.ndarray:
    """Pinocchio velocity (v_pelvis, dq) with the pelvis velocity that keeps the stance foot still."""
    J = foot_jacobian(model, ws, q_pin, stance)
    return np.concatenate([-J[:, _NB:] @ dq, dq])


def foot_velocity_q_derivative(model: BipedModel, data, q_pin: np.ndarray, v: np.ndarray, leg: Stance) -> np.ndarray:
    """d/dq of the world-axis velocity of a point foot at fixed v, (3, 12).

    Built from the LOCAL-frame derivatives, ``v_w = R v_loc`` so
    ``d v_w / dq_j = omega_j x v_w + R d v_loc / dq_j`` (omega_j: world angular Jacobian column).
    (``getFrameVelocityDerivatives`` with LOCAL_WORLD_ALIGNED returns a different quantity in
    Pinocchio 4.1: its pelvis-translation columns are not zero. The LOCAL route matches central
    differences to 1e-10.)
    """
    pm = model.pin_model
    fid = model.foot_frame[leg]
    pin.computeForwardKinematicsDerivatives(pm, data, q_pin, v, np.zeros(pm.nv))
    R = pin.updateFramePlacement(pm, data, fid).rotation
    dv_loc, _ = pin.getFrameVelocityDerivatives(pm, data, fid, pin.ReferenceFrame.LOCAL)
    v_w = R @ pin.getFrameVelocity(pm, data, fid, pin.ReferenceFrame.LOCAL).linear
    J_ang = pin.getFrameJacobian(pm, data, fid, _LWA)[3:]
    return np.cross(J_ang.T, v_w).T + R @ np.asarray(dv_loc)[:3]


def _validate(x, u=None):
    x = check_vector("state x", x, NX)
    if u is not None:
        u = check_vector("input u", u, NU)
    return x, u


def stance_acceleration(
    model: BipedModel, ws: Workspace, x: np.ndarray, u: np.ndarray, stance: Stance, *, validate: bool = True
) -> np.ndarray:
    """Joint accelerations ddq (9,) of the stance phase; the contact force is left in ``ws``.

    Parameters
    ----------
    x : (18,) array
        State (q rad, dq rad/s).
    u : (6,) array
        Joint torques, N m (order of :data:`biped_core.layout.ACTUATED_NAMES`).
    stance : Stance
        Which foot is pinned.
    validate : bool
        Check shapes and finiteness (turn off only on hot paths with trusted inputs).

    Returns
    -------
    (9,) array
        ddq, rad/s^2.
    """
    if validate:
        x, u = _validate(x, u)
    q, dq = x[:NQ], x[NQ:]
    qp = ws.q_pin
    qp[_NB:] = q
    J = pin.computeFrameJacobian(model.pin_model, ws.data, qp, model.foot_frame[stance], _LWA)
    v = ws.v_pin
    # the pelvis velocity that keeps the stance foot still (pin_velocity): -(J_r dq), the same BLAS
    # product as (-J_r) @ dq (negation is exact), without the negated copy of J_r
    v[:_NB] = -(J[:3, _NB:].dot(dq))
    v[_NB:] = dq
    tau = ws.tau
    tau[_NB + 3 :] = u
    a = pin.constraintDynamics(
        model.pin_model, ws.data, qp, v, tau, ws.contact_models[stance], ws.contact_datas[stance], ws.prox
    )
    return a[_NB:].copy()


def stance_rhs(model: BipedModel, ws: Workspace, x: np.ndarray, u: np.ndarray, stance: Stance, *, validate=True):
    """Right-hand side dx/dt = (dq, ddq) (18,) of the stance phase; see :func:`stance_acceleration`."""
    ddq = stance_acceleration(model, ws, x, u, stance, validate=validate)
    return np.concatenate([np.asarray(x)[NQ:], ddq])


def last_contact_force(ws: Workspace) -> np.ndarray:
    """Ground reaction force (3,) on the stance foot, world axes, N, from the last stance evaluation."""
    return np.array(ws.data.lambda_c[:3], dtype=float)


def contact_force(model: BipedModel, ws: Workspace, x: np.ndarray, u: np.ndarray, stance: Stance):
    """Ground reaction on the stance foot at (x, u).

    Returns
    -------
    force : (3,) array
        Force of the ground on the robot, world axes, N (``force[2]`` is the normal force).
    friction_ratio : float
        ||(f_x, f_y)|| / f_z (inf when f_z <= 0): the friction coefficient a no-slip contact needs.
    """
    stance_acceleration(model, ws, x, u, stance)
    f = last_contact_force(ws)
    fz = f[2]
    ratio = float(np.hypot(f[0], f[1]) / fz) if fz > 0 else float("inf")
    return f, ratio


def stance_jacobians(model: BipedModel, ws: Workspace, x: np.ndarray, u: np.ndarray, stance: Stance):
    """Analytic linearization of the stance dynamics: df/dx (18, 18) and df/du (18, 6).

    Uses ``computeConstraintDynamicsDerivatives`` and the chain rule through the elimination of the
    pelvis translation: ``q_pin = (p(q), q)`` with ``dp/dq = -J_r`` and ``v_pelvis = -J_r(q) dq``,
    whose q-derivative comes from ``getFrameVelocityDerivatives``.
    """
    x, u = _validate(x, u)
    pm = model.pin_model
    q, dq = x[:NQ], x[NQ:]
    qp = pin_q(q)
    J = foot_jacobian(model, ws, qp, stance)
    Jr = J[:, _NB:]
    v = np.concatenate([-Jr @ dq, dq])
    tau = np.zeros(_NB + NQ)
    tau[_NB + 3 :] = u
    cms, cds = ws.contact_models[stance], ws.contact_datas[stance]
    pin.constraintDynamics(pm, ws.data, qp, v, tau, cms, cds, ws.prox)
    pin.computeConstraintDynamicsDerivatives(pm, ws.data, cms, cds, ws.prox)
    ddq_dq = np.array(ws.data.ddq_dq)
    ddq_dv = np.array(ws.data.ddq_dv)
    ddq_dtau = np.array(ws.data.ddq_dtau)
    # d v_pelvis / d q from the foot velocity identity J_b v_b + J_r(q) dq = 0 (J_b = I).
    dvb_dq = -foot_velocity_q_derivative(model, ws.impact_data, qp, v, stance)[:, _NB:]
    T = np.vstack([-Jr, np.eye(NQ)])  # d q_pin / d q  (and d v / d dq)
    dqdd_dq = ddq_dq[_NB:] @ T + ddq_dv[_NB:, :_NB] @ dvb_dq
    dqdd_ddq = ddq_dv[_NB:] @ T
    A = np.zeros((NX, NX))
    A[:NQ, NQ:] = np.eye(NQ)
    A[NQ:, :NQ] = dqdd_dq
    A[NQ:, NQ:] = dqdd_ddq
    Bu = np.zeros((NX, NU))
    Bu[NQ:] = ddq_dtau[_NB:, _NB + 3 :]
    return A, Bu


def reduced_dynamics(model: BipedModel, ws: Workspace, q: np.ndarray, dq: np.ndarray, stance: Stance):
    """Mass matrix and bias of the constrained (stance) dynamics in the 9 coordinates.

    With ``a_pin = T ddq + c``, ``T = [-J_r; I]``, ``c = (-dJ v, 0)`` the constraint acceleration is
    zero for every ddq; projecting ``M_pin a + h_pin = tau + J^T lambda`` onto T eliminates lambda:

        M(q) = T^T M_pin T,     h(q, dq) = T^T (M_pin c + h_pin) = T^T rnea(q, v, c).

    Returns
    -------
    M : (9, 9) array
        Symmetric positive definite, kg m^2.
    h : (9,) array
        Coriolis, centrifugal and gravity terms, N m. Then M ddq + h = B u.
    """
    q = check_vector("q", q, NQ)
    dq = check_vector("dq", dq, NQ)
    pm, data = model.pin_model, ws.data
    qp = pin_q(q)
    J = foot_jacobian(model, ws, qp, stance)
    v = np.concatenate([-J[:, _NB:] @ dq, dq])
    pin.forwardKinematics(pm, data, qp, v, np.zeros(_NB + NQ))
    drift = pin.getFrameClassicalAcceleration(pm, data, model.foot_frame[stance], _LWA).linear
    c = np.zeros(_NB + NQ)
    c[:_NB] = -drift  # pelvis acceleration that cancels the foot's velocity-product acceleration
    T = np.vstack([-J[:, _NB:], np.eye(NQ)])
    M_pin = pin.crba(pm, data, qp)
    M_pin = np.triu(M_pin) + np.triu(M_pin, 1).T
    h_pin = pin.rnea(pm, data, qp, v, c)
    return T.T @ M_pin @ T, T.T @ h_pin


def energies(model: BipedModel, ws: Workspace, x: np.ndarray, stance: Stance) -> tuple[float, float]:
    """(kinetic, potential) energy (J) of the robot standing on ``stance`` foot at height 0 (Pinocchio's
    ``computeKineticEnergy`` / ``computePotentialEnergy`` on the floating-base state of x)."""
    x = check_vector("state x", x, NX)
    pm, data = model.pin_model, ws.data
    qp = pin_q(x[:NQ])
    v = pin_velocity(model, ws, qp, x[NQ:], stance)
    pin.framesForwardKinematics(pm, data, qp)
    qp[:3] = -data.oMf[model.foot_frame[stance]].translation  # put the stance foot at the origin
    ke = pin.computeKineticEnergy(pm, data, qp, v)
    pe = pin.computePotentialEnergy(pm, data, qp)
    return float(ke), float(pe)


def total_energy(model: BipedModel, ws: Workspace, x: np.ndarray, stance: Stance) -> float:
    """Kinetic + potential energy (J) of the robot standing on ``stance`` foot at height 0."""
    return float(sum(energies(model, ws, x, stance)))
